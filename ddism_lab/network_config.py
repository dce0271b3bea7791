"""The network of a composed config: one class, or the classes of a ``classes`` list.

Each class has its own true plant (states ``n_c``, inputs ``m_c``), dictionary ``Z_c``,
members and, optionally, its own ``data``/``design``/``ism`` settings (a 3-state class needs
another ``T``, a 2-input class ``ism.c_rule=pseudo_inverse``); see :mod:`ddism_lab.network`
for the model and ``conf/experiment/mixed_ring.yaml`` for an example.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from ddism_lab.config import ConfigError, RunSettings, validate_config
from ddism_lab.network import (
    Network,
    SubsystemClass,
    build_network,
    plant_and_dictionary,
    topology_from_config,
)
from ddism_lab.util import to_plain

__all__ = ["network_from_config", "root_settings", "OVERRIDABLE"]

#: groups a class may override (a 3-state class needs another ``T``, a 2-input one another C)
OVERRIDABLE = ("data", "design", "ism")


def network_from_config(plain: Mapping, settings: RunSettings | None = None) -> Network:
    """The network of a composed config: one class, or the classes of a ``classes`` list.

    Parameters
    ----------
    plain : mapping
        The composed config as plain data.
    settings : RunSettings, optional
        The run's validated settings (:func:`root_settings`; computed when not given); each
        class gets its own copy
        merged with its overrides and, with several classes, an independent seed stream
        ``SeedSequence([seed, k])`` (the data of class ``k`` never repeat class 0's).

    Raises
    ------
    ConfigError
        Naming the class and key: bad members, overlaps or gaps, a bad plant/dictionary, a
        coupling pattern of the wrong shape.
    """
    plain = to_plain(plain)
    if settings is None:
        settings = root_settings(plain)
    specs = plain.get("classes")
    if not specs:
        network = build_network(settings.plant, settings.dictionary, settings.topology)
        network.classes[0].settings = settings
        return network
    if not isinstance(specs, list):
        raise ConfigError("classes must be a non-empty list of subsystem classes")
    if (plain.get("design") or {}).get("tune_kappa"):
        raise ConfigError("design.tune_kappa is not supported with classes (tune per class)")
    net = topology_from_config(dict(plain.get("topology") or {}))
    N = net.n_subsystems
    classes: list[SubsystemClass] = []
    for k, spec in enumerate(specs):
        if not isinstance(spec, Mapping):
            raise ConfigError(f"classes[{k}] must be a mapping, got {spec!r}")
        name = str(spec.get("name", f"class{k}"))
        if name in (c.name for c in classes):
            raise ConfigError(f"classes: the name {name!r} is used twice")
        s = _class_settings(plain, spec, k, name)
        plant, dictionary = plant_and_dictionary(s.plant, s.dictionary, f"classes[{name}].")
        members = _members(spec.get("members"), N, name)
        classes.append(SubsystemClass(name, plant, dictionary, members, s))
    names = [c.name for c in classes]
    patterns: dict[tuple[int, int], np.ndarray] = {}
    for key, mat in (plain.get("coupling_patterns") or {}).items():
        try:
            recv, send = (names.index(p.strip()) for p in str(key).split("<-"))
        except ValueError:
            raise ConfigError(
                f"coupling_patterns key {key!r}: write 'receiver<-sender' with class names "
                f"from {names}"
            ) from None
        M = np.asarray(mat, dtype=float)
        want = (classes[recv].n_states, classes[send].n_states)
        if M.shape != want:
            raise ConfigError(
                f"coupling_patterns[{key!r}] has shape {M.shape}; it must be n_recv x n_send "
                f"= {want[0]} x {want[1]}"
            )
        patterns[(recv, send)] = M
    try:
        return Network(interconnection=net, classes=classes, patterns=patterns)
    except ValueError as exc:  # members that overlap or leave a gap
        raise ConfigError(str(exc)) from None


def root_settings(plain: Mapping) -> RunSettings:
    """The run's own validated settings: the config without ``classes`` (each class
    validates its merged copy itself, with the class's own ``n``)."""
    plain = to_plain(plain)
    if not plain.get("classes"):
        return validate_config(plain)
    rest = {k: v for k, v in plain.items() if k not in ("classes", "coupling_patterns")}
    rest["topology"] = {**(plain.get("topology") or {}), "pattern": None}
    return validate_config(rest)


def _members(spec: Any, N: int, name: str) -> np.ndarray:
    where = f"classes[{name}].members"
    if not isinstance(spec, Mapping) or len(spec) == 0:
        raise ConfigError(
            f"{where} must be a mapping: {{stride: s, offset: o}}, {{indices: [...]}} or "
            f"{{range: [lo, hi]}}, got {spec!r}"
        )
    if "indices" in spec:
        idx = np.asarray(spec["indices"], dtype=np.int64)
    elif "range" in spec:
        lo, hi = (int(v) for v in spec["range"])
        idx = np.arange(lo, hi, dtype=np.int64)
    elif "stride" in spec:
        s, o = int(spec["stride"]), int(spec.get("offset", 0))
        if s < 1 or o < 0:
            raise ConfigError(f"{where}: stride must be >= 1 and offset >= 0, got {s}, {o}")
        idx = np.arange(o, N, s, dtype=np.int64)
    else:
        raise ConfigError(f"{where}: give one of stride/offset, indices or range, got {spec!r}")
    if idx.size == 0 or idx.min() < 0 or idx.max() >= N or np.unique(idx).size != idx.size:
        raise ConfigError(
            f"{where}: the indices must be distinct, within 0..{N - 1} and not empty "
            f"(got {idx.size} entries)"
        )
    return np.sort(idx)


def _class_settings(plain: Mapping, spec: Mapping, k: int, name: str) -> RunSettings:
    """Validate the run's config merged with class ``k``'s plant, dictionary and overrides."""
    for key in ("plant", "dictionary"):
        if not isinstance(spec.get(key), Mapping):
            raise ConfigError(f"classes[{name}].{key} must be given (a mapping, as in conf/{key})")
    unknown = set(spec) - {"name", "plant", "dictionary", "members", *OVERRIDABLE}
    if unknown:
        raise ConfigError(
            f"classes[{name}]: unknown key(s) {sorted(unknown)}; allowed: name, plant, "
            f"dictionary, members, data, design, ism"
        )
    cfg = copy.deepcopy(dict(plain))
    cfg.pop("classes", None)
    cfg.pop("coupling_patterns", None)
    cfg["plant"] = dict(spec["plant"])
    cfg["dictionary"] = dict(spec["dictionary"])
    # the per-class view of the topology: the class's own n (patterns are per class pair)
    cfg["topology"] = dict(cfg.get("topology") or {})
    cfg["topology"]["pattern"] = None
    for group in OVERRIDABLE:
        extra = spec.get(group)
        if extra is None:
            continue
        if not isinstance(extra, Mapping):
            raise ConfigError(f"classes[{name}].{group} must be a mapping of {group}.* overrides")
        merged = dict(cfg.get(group) or {})
        merged.update(extra)
        cfg[group] = merged
    try:
        s = validate_config(cfg)
    except ConfigError as exc:
        raise ConfigError(f"classes[{name}]: {exc}") from None
    seed = int(np.random.SeedSequence([s.seed, k]).generate_state(1)[0])
    return dataclasses.replace(s, seed=seed)
