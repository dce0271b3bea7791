"""Structured config schemas and validation of the composed Hydra config.

Two layers, both run before any design work starts:

1. **Schemas** (dataclasses registered in Hydra's ConfigStore as the optional group
   ``schema@_global_: ddism``, first in ``conf/config.yaml``'s defaults list). Hydra merges every
   YAML file and every command-line override into them, so a value of the wrong type fails at
   composition with the key named (``ddism-lab design.kappa=abc`` -> ``Value 'abc' of type 'str'
   could not be converted to Float ... full_key: design.kappa``) and a misspelt key in a YAML
   file is refused (``Key 'kapa' not in 'DesignConf'``). Importing this module registers them.
2. :func:`validate_config`: ranges and cross-field rules, each message naming the key and the
   fix (``design.kappa must be > 0, got -1``): ``data.T`` against the dictionary size ``z_i``
   (Lemma 1 needs ``T > z_i`` for full row rank), ``kappa_i, mu_i > 0``, a known topology
   (:data:`ddism_lab.topology.TOPOLOGIES`), known excitation / derivative / formulation /
   objective, ``ism.C`` of shape ``m x n``, ``sim.dt <= sim.control_period`` when the simulator
   is enabled and ``parallel.n_jobs != 0``.

Examples
--------
>>> base = {"plant": {"f": ["x1 + x2", "x1**2"], "B": [[0.0], [1.0]], "gamma": ["0"],
...                   "gamma_bound": 0.0},
...         "dictionary": {"kind": "paper_extended"},
...         "topology": {"name": "ring", "n_subsystems": 4, "weight": 0.01},
...         "data": {"T": 10, "tau": 0.01}, "design": {"kappa": 1.0, "mu": 1.0}}
>>> validate_config(base).n_features
9
>>> validate_config({**base, "topology": {**base["topology"], "name": "hypercube"}})
Traceback (most recent call last):
    ...
ddism_lab.config.ConfigError: topology.name='hypercube' is not a known topology; known: \
fully_connected, ring, line, star, binary_tree, grid, torus, erdos_renyi, small_world, edge_list
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddism_lab.data import CollectionSettings, DataError
from ddism_lab.design.algorithm import DesignSettings
from ddism_lab.design.ism import ISMSettings, ISMSettingsError
from ddism_lab.design.iss import (
    FORMULATIONS,
    OBJECTIVES,
    ISSSettings,
    ISSSettingsError,
    design_step,
)
from ddism_lab.design.verify import VerifySettings
from ddism_lab.util import to_plain

__all__ = [
    "ConfigError",
    "RunSettings",
    "ParallelSettings",
    "validate_config",
    "to_plain",
    "register_configs",
    "RootConf",
    "TopologyConf",
    "DataConf",
    "compose",
    "DesignConf",
    "ISMConf",
    "ParallelConf",
    "PathsConf",
    "CONFIG_ERRORS",
]

log = logging.getLogger("ddism_lab")


class ConfigError(ValueError):
    """A config value is wrong; the message names the key and how to fix it."""


BACKENDS = ("loky", "threading", "sequential", "dask")


# ---------------------------------------------------------------------------------- schemas
@dataclass
class TopologyConf:
    """Schema of the ``topology`` group (see :func:`ddism_lab.topology.build_topology`)."""

    name: str = "ring"
    n_subsystems: int | None = None
    weight: float | None = None
    pattern: Any = None  # n x n matrix (list of rows); shape checked by validate_config
    params: dict[str, Any] = field(default_factory=dict)


def _schema_of(name: str, settings: type, doc: str) -> type:
    """A Hydra schema dataclass with the fields and defaults of a settings dataclass.

    One source of truth: a field or default added to the settings class appears in the schema
    (types other than int/float/str/bool become ``Any``; the settings class validates them).
    """
    import typing
    from dataclasses import fields, make_dataclass

    hints = typing.get_type_hints(settings)
    spec = []
    for f in fields(settings):
        tp = hints[f.name] if hints[f.name] in (int, float, str, bool) else Any
        spec.append((f.name, tp, field(default=f.default)))
    cls = make_dataclass(name, spec)
    cls.__doc__ = doc
    cls.__module__ = __name__
    return cls


DataConf = _schema_of(
    "DataConf",
    CollectionSettings,
    "Schema of the ``data`` group (the fields of :class:`ddism_lab.data.CollectionSettings`).",
)
_DATA_DEFAULTS = dict(vars(DataConf()))


@dataclass
class DesignConf:
    """Schema of the ``design`` group (Theorem 2 SDP and Algorithm 1)."""

    kappa: float = 1.0
    mu: float = 1.0
    formulation: str = "eliminated"
    objective: str = "max_alpha1"
    lmi_margin: float = 1e-6
    cond_cap: float = 100.0
    rank_tol: float = 1e-13
    residual_tol: float = 1e-6
    eq_tol: float = 1e-8
    b_tol: float = 1e-6
    max_iter: int = 200
    max_rounds: int = 5
    T_growth: float = 2.0
    interface: str = "direct"
    tune_kappa: bool = False
    robust: bool = False
    gain_weight: float = 0.0
    tune_samples: int = 8
    step: Any = None  # s; null = max(sim.dt, sim.control_period) (ddism_lab.design.iss.design_step)
    step_fraction: float = 0.2
    spectral_rule: str = "auto"
    T_min: Any = None  # null = z_i + m_i (Lemma 1: [Delta; U] of full row rank)


@dataclass
class ISMConf:
    """Schema of the ``ism`` group (Lemmas 1 and 3)."""

    c_rule: str = "auto"
    C: Any = None  # m x n matrix (list of rows); shape checked by validate_config
    theta_margin: float = 0.005
    boundary_layer: float = 0.0
    b_estimator: str = "lemma"
    region: float = 0.0
    region_safety: float = 5.0
    theta_rule: str = "paper"


@dataclass
class ParallelConf:
    """Schema of the ``parallel`` group."""

    backend: str = "loky"
    n_jobs: int = 2
    shard_size: int | None = None
    address: str | None = None
    progress: bool = True


@dataclass
class PathsConf:
    """Schema of the ``paths`` group."""

    root_dir: str = "."
    output_dir: str = "outputs"


@dataclass
class RootConf:
    """Schema of the whole composed config.

    ``plant``, ``dictionary``, ``sim`` and ``logger`` are open (their keys depend on the chosen
    option and are checked by their own builders); ``resume=true`` makes a relaunched sweep
    skip jobs whose artefacts are complete. ``classes`` (with ``coupling_patterns``) makes
    the network heterogeneous (:mod:`ddism_lab.mixed`).
    """

    seed: int = 0
    experiment_name: str = "custom"
    resume: bool = False
    paper: dict[str, Any] = field(default_factory=dict)
    plant: Any = None
    dictionary: Any = None
    topology: TopologyConf = field(default_factory=TopologyConf)
    data: DataConf = field(default_factory=DataConf)
    design: DesignConf = field(default_factory=DesignConf)
    ism: ISMConf = field(default_factory=ISMConf)
    sim: Any = None
    logger: Any = None
    checks: Any = None  # a-posteriori guarantee checks (ddism_lab.checks validates the keys)
    parallel: ParallelConf = field(default_factory=ParallelConf)
    paths: PathsConf = field(default_factory=PathsConf)
    # heterogeneous networks (beyond the paper, ddism_lab.mixed): a list of subsystem classes,
    # each with its own plant, dictionary, members and data/design/ism overrides
    classes: Any = None
    coupling_patterns: Any = None


def register_configs() -> None:
    """Register :class:`RootConf` as ``schema/ddism`` (package ``_global_``) in the ConfigStore.

    Idempotent; called when this module is imported. ``conf/config.yaml`` lists
    ``optional schema@_global_: ddism`` first, so composing without this module imported still
    works (without the type checks at composition; :func:`validate_config` still runs).
    """
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # pragma: no cover - hydra is a dependency
        return
    ConfigStore.instance().store(group="schema", name="ddism", node=RootConf, package="_global_")


register_configs()


# ---------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class ParallelSettings:
    """How shards are executed (the ``parallel`` config group)."""

    backend: str = "loky"
    n_jobs: int = 2
    shard_size: int | None = None
    address: str | None = None
    progress: bool = True


@dataclass(frozen=True)
class RunSettings:
    """Everything a run needs, validated."""

    seed: int
    plant: dict
    dictionary: dict
    topology: dict
    data: CollectionSettings
    design: DesignSettings
    kappa: float
    mu: float
    parallel: ParallelSettings
    sim: dict = field(default_factory=dict)
    logger: dict = field(default_factory=dict)
    experiment: str = "custom"
    paper: dict = field(default_factory=dict)
    resume: bool = False
    n_features: int = 0


def _num(
    section: Mapping,
    key: str,
    where: str,
    *,
    positive: bool = False,
    integer: bool = False,
    minimum: float | None = None,
    default: Any = None,
) -> Any:
    if key not in section or section[key] is None or section[key] == "???":
        if default is not None:
            return default
        raise ConfigError(f"{where}.{key} is missing")
    v = section[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{where}.{key} must be a number, got {v!r}")
    if integer and (not float(v).is_integer()):
        raise ConfigError(f"{where}.{key} must be an integer, got {v!r}")
    if not np.isfinite(v):
        raise ConfigError(f"{where}.{key} must be finite, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{where}.{key} must be > 0, got {v!r}")
    if minimum is not None and v < minimum:
        raise ConfigError(f"{where}.{key} must be >= {minimum}, got {v!r}")
    return int(v) if integer else float(v)


def _section(cfg: Mapping, key: str) -> dict:
    sec = cfg.get(key)
    if sec is None:
        return {}
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{key} must be a mapping, got {sec!r}")
    return dict(sec)


def _check_topology(topo: dict, n_states: int) -> None:
    """Name, size, weight, pattern shape and parameters of the ``topology`` group."""
    from ddism_lab.topology import TOPOLOGIES, TopologyError, build_topology

    if "name" not in topo or topo["name"] is None:
        raise ConfigError("topology.name is missing; choose a topology, e.g. topology=ring")
    name = topo["name"]
    key = str(name).strip().lower().replace("-", "_").replace(" ", "_")
    if key not in TOPOLOGIES:
        raise ConfigError(
            f"topology.name={name!r} is not a known topology; known: {', '.join(TOPOLOGIES)}"
        )
    _num(topo, "n_subsystems", "topology", integer=True, minimum=1)
    if key != "edge_list" or topo.get("weight") is not None:
        _num(topo, "weight", "topology")
    pattern = topo.get("pattern")
    if pattern is not None:
        try:
            p = np.asarray(pattern, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                f"topology.pattern must be an n x n matrix, got {pattern!r}"
            ) from None
        if p.shape != (n_states, n_states):
            raise ConfigError(
                f"topology.pattern has shape {p.shape}; it must be (n, n) = "
                f"({n_states}, {n_states}) for plant.f with {n_states} states"
            )
    params = topo.get("params") or {}
    if not isinstance(params, Mapping):
        raise ConfigError(f"topology.params must be a mapping, got {params!r}")
    missing = sorted(k for k, v in params.items() if v == "???")
    if missing:
        raise ConfigError(
            f"topology.params.{missing[0]} is missing for topology {key!r}; set it, e.g. "
            f"topology.params.{missing[0]}=..."
        )
    try:
        n = topo.get("n_subsystems")
        w = topo.get("weight")
        build_topology(
            key, None if n is None else int(n), None if w is None else float(w), **dict(params)
        )
    except TopologyError as exc:
        raise ConfigError(str(exc)) from None


def _check_sim(sim: dict) -> None:
    """``sim.dt <= sim.control_period`` (both > 0) when the simulator is enabled."""
    if not sim or not sim.get("enabled", False):
        return
    dt = _num(sim, "dt", "sim", positive=True) if sim.get("dt") is not None else None
    period = sim.get("control_period")
    if period is not None:
        period = _num(sim, "control_period", "sim", positive=True)
    if dt is not None and period is not None and dt > period:
        raise ConfigError(
            f"sim.dt={dt:g} must be <= sim.control_period={period:g} (the integrator cannot "
            "step over a control update); lower sim.dt or raise sim.control_period"
        )
    try:  # the simulator's own checks of the whole group, when it is importable
        from ddism_lab.simulate import SimConfigError, SimSettings
    except ImportError:  # pragma: no cover - the simulator is optional here
        return
    try:
        SimSettings.from_config(sim)
    except SimConfigError as exc:
        raise ConfigError(str(exc)) from None


def _check_rank_condition(T: int, z: int, dictionary: dict, design: DesignSettings) -> None:
    """Lemma 1 needs ``T > z_i`` for the data matrices to have full row rank.

    Algorithm 1 re-collects with ``ceil(T * T_growth**r)`` samples in round ``r``, so a short
    ``T`` is an error only when even the last round cannot exceed ``z_i``; otherwise a warning.
    """
    if T > z:
        return
    rounds = max(1, design.max_rounds)
    T_last = int(math.ceil(T * design.T_growth ** (rounds - 1)))
    what = f"data.T={T} must exceed z_i={z}, the size of the dictionary ({dictionary.get('kind')})"
    if T_last <= z:
        raise ConfigError(
            f"{what}, so that the data matrices of Lemma 1 can have full row rank; use "
            f"data.T >= {z + 1} (Algorithm 1's last round, design.max_rounds={rounds}, would "
            f"only reach T={T_last})"
        )
    log.warning(
        "%s: round 0 cannot have full row rank; Algorithm 1 will collect again with longer "
        "trajectories (up to T=%d in design.max_rounds=%d rounds)",
        what,
        T_last,
        rounds,
    )


def _portable_region(data_s: CollectionSettings, ism_s: ISMSettings) -> ISMSettings:
    """``data.precision=auto`` where ``np.longdouble`` is only float64: no 5e5-style screen.

    The precision screen of ``ism.region`` is calibrated for extended-precision data; with float64
    data from the paper's ``[-5e5, 5e5]`` it rejects a fifth of the subsystems round after round
    (README, "Known limits"). ``auto`` means "the best this machine can do", so there the screen
    is switched off with a warning (an explicit ``data.precision=float64`` keeps it).
    """
    from ddism_lab import data as data_mod

    if (
        data_s.precision == "auto"
        and not data_mod.HAS_EXTENDED
        and ism_s.region > 0
        and ism_s.theta_rule == "paper"
        and data_s.derivative == "exact"
        and data_s.noise_std == 0
    ):
        log.warning(
            "ism.region=%g needs extended-precision data, but np.longdouble is float64 on this "
            "platform: designing without the precision screen (ism.region=0); ISM runs from "
            "boxes as large as ism.region may leave the sliding band (README, Known limits)",
            ism_s.region,
        )
        import dataclasses

        return dataclasses.replace(ism_s, region=0.0)
    return ism_s


def validate_config(cfg: Any) -> RunSettings:
    """Check the composed config and build the settings objects.

    Parameters
    ----------
    cfg : DictConfig or dict
        The composed config.

    Returns
    -------
    RunSettings

    Raises
    ------
    ConfigError
        Naming the key, the bad value and the fix.
    """
    from ddism_lab.dictionary import Dictionary, DictionaryError
    from ddism_lab.expressions import ExpressionError
    from ddism_lab.plant import PlantError, PlantSpec

    cfg = to_plain(cfg)
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the config must be a mapping, got {type(cfg).__name__}")
    seed = _num(cfg, "seed", "<root>", integer=True, minimum=0, default=0)
    resume = cfg.get("resume", False)
    if not isinstance(resume, bool):
        raise ConfigError(f"resume must be true or false, got {resume!r}")
    data = _section(cfg, "data")
    design = _section(cfg, "design")
    ism = _section(cfg, "ism")
    par = _section(cfg, "parallel")
    topo = _section(cfg, "topology")
    for name, sec in (("plant", cfg.get("plant")), ("dictionary", cfg.get("dictionary"))):
        if not isinstance(sec, Mapping):
            raise ConfigError(f"{name} must be a config group (e.g. {name}=paper_...), got {sec!r}")
    try:
        plant = PlantSpec.from_config(cfg["plant"], key="plant")
        dcfg = dict(cfg["dictionary"])
        dcfg.setdefault("n_states", plant.n_states)
        n_features = Dictionary.from_config(dcfg, key="dictionary").n_features
    except (PlantError, DictionaryError, ExpressionError) as exc:
        raise ConfigError(str(exc)) from None
    _check_topology(topo, plant.n_states)
    try:  # the a-posteriori checks (ddism_lab.checks), validated before any work
        from ddism_lab.checks import CheckSettings

        CheckSettings.from_config(cfg.get("checks"))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    try:
        dd = _DATA_DEFAULTS  # the defaults of CollectionSettings (one source)
        data_s = CollectionSettings(
            T=_num(data, "T", "data", integer=True, minimum=2),
            tau=_num(data, "tau", "data", positive=True),
            excitation=str(data.get("excitation", dd["excitation"])),
            amplitude=_num(data, "amplitude", "data", minimum=0, default=dd["amplitude"]),
            x0_amplitude=_num(data, "x0_amplitude", "data", minimum=0, default=dd["x0_amplitude"]),
            internal_input=str(data.get("internal_input", dd["internal_input"])),
            internal_amplitude=_num(
                data, "internal_amplitude", "data", minimum=0, default=dd["internal_amplitude"]
            ),
            derivative=str(data.get("derivative", dd["derivative"])),
            substeps=_num(
                data, "substeps", "data", integer=True, minimum=1, default=dd["substeps"]
            ),
            prbs_hold=_num(
                data, "prbs_hold", "data", integer=True, minimum=1, default=dd["prbs_hold"]
            ),
            noise_std=_num(data, "noise_std", "data", minimum=0, default=dd["noise_std"]),
            savgol_window=_num(
                data, "savgol_window", "data", integer=True, minimum=3, default=dd["savgol_window"]
            ),
            savgol_order=_num(
                data, "savgol_order", "data", integer=True, minimum=1, default=dd["savgol_order"]
            ),
            precision=str(data.get("precision", dd["precision"])),
            experiments=_num(
                data, "experiments", "data", integer=True, minimum=1, default=dd["experiments"]
            ),
            tv_weight=data.get("tv_weight", dd["tv_weight"]),
            tv_noise=data.get("tv_noise", dd["tv_noise"]),
            source=str(data.get("source", dd["source"])),
            path=data.get("path", dd["path"]),
            x0_tol=_num(data, "x0_tol", "data", minimum=0, default=dd["x0_tol"]),
            export=bool(data.get("export", dd["export"])),
            mcap=data.get("mcap", dd["mcap"]),
        )
        for key, known in (("formulation", FORMULATIONS), ("objective", OBJECTIVES)):
            if key in design and design[key] not in known:
                raise ConfigError(f"design.{key}={design[key]!r}; choose one of {known}")
        iss = ISSSettings(
            formulation=str(design.get("formulation", "eliminated")),
            objective=str(design.get("objective", "max_alpha1")),
            lmi_margin=_num(design, "lmi_margin", "design", positive=True, default=1e-6),
            cond_cap=_num(design, "cond_cap", "design", positive=True, default=100.0),
            rank_tol=_num(design, "rank_tol", "design", positive=True, default=1e-13),
            residual_tol=_num(design, "residual_tol", "design", positive=True, default=1e-6),
            max_iter=_num(design, "max_iter", "design", integer=True, minimum=1, default=200),
            interface=str(design.get("interface", "cvxpy")),
            robust=bool(design.get("robust", False)),
            gain_weight=_num(design, "gain_weight", "design", minimum=0, default=0.0),
            step=design_step(design, _section(cfg, "sim")),
            step_fraction=_num(design, "step_fraction", "design", positive=True, default=0.2),
            spectral_rule=str(design.get("spectral_rule", "auto")),
        )
        C = ism.get("C")
        ism_kw: dict[str, Any] = {}
        if "C" in ism:  # absent: ISMSettings' default (the paper's [1 1])
            ism_kw["C"] = None if C is None else tuple(tuple(float(v) for v in row) for row in C)
        ism_s = ISMSettings(
            c_rule=str(ism.get("c_rule", "auto")),
            theta_margin=_num(ism, "theta_margin", "ism", positive=True, default=0.005),
            boundary_layer=_num(ism, "boundary_layer", "ism", minimum=0, default=0.0),
            b_estimator=str(ism.get("b_estimator", "lemma")),
            region=_num(ism, "region", "ism", minimum=0, default=0.0),
            region_safety=_num(ism, "region_safety", "ism", minimum=1, default=5.0),
            theta_rule=str(ism.get("theta_rule", "paper")),
            **ism_kw,
        )
    except ConfigError:
        raise
    except (DataError, ISSSettingsError, ISMSettingsError) as exc:
        raise ConfigError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad value in the config: {exc}") from None
    ism_s = _portable_region(data_s, ism_s)
    if ism_s.c_rule in ("fixed", "auto") and ism_s.C is not None:
        shape = (len(ism_s.C), *{len(row) for row in ism_s.C})
        if shape != (plant.n_inputs, plant.n_states):
            raise ConfigError(
                f"ism.C has shape {shape}; it must be (m, n) = ({plant.n_inputs}, "
                f"{plant.n_states}) for plant.B, or leave ism.C=null with ism.c_rule=auto "
                f"(ism.c_rule: auto, fixed, pseudo_inverse or transpose)"
            )
    design_s = DesignSettings(
        iss=iss,
        ism=ism_s,
        verify=VerifySettings(
            eq_tol=_num(design, "eq_tol", "design", positive=True, default=1e-8),
            b_tol=_num(design, "b_tol", "design", positive=True, default=1e-6),
        ),
        max_rounds=_num(design, "max_rounds", "design", integer=True, minimum=1, default=5),
        T_growth=_num(design, "T_growth", "design", minimum=1.0, default=2.0),
        T_min=(
            n_features + plant.n_inputs  # Lemma 1: [Delta; U] of full row rank needs T >= z + m
            if design.get("T_min") is None
            else _num(design, "T_min", "design", integer=True, minimum=2)
        ),
    )
    if data_s.T < design_s.T_min:
        log.info(
            "data.T=%d < design.T_min=%d (z_i + m_i: Lemma 1 needs [Delta; U] of full row "
            "rank): round 0 takes T=%d samples from experiment pairs of at most %d samples",
            data_s.T,
            design_s.T_min,
            design_s.T_min,
            data_s.T,
        )
    if data_s.source == "plant":  # recorded data: T comes from the file (checked per subsystem)
        _check_rank_condition(
            max(data_s.T, design_s.T_min), n_features, dict(cfg["dictionary"]), design_s
        )
    kappa = _num(design, "kappa", "design", positive=True)
    mu = _num(design, "mu", "design", positive=True)
    backend = str(par.get("backend", "loky"))
    if backend not in BACKENDS:
        raise ConfigError(f"parallel.backend={backend!r}; choose one of {BACKENDS}")
    shard = par.get("shard_size")
    if shard is not None:
        shard = _num(par, "shard_size", "parallel", integer=True, minimum=1)
    par_s = ParallelSettings(
        backend=backend,
        n_jobs=_num(par, "n_jobs", "parallel", integer=True, default=2),
        shard_size=shard,
        address=par.get("address"),
        progress=bool(par.get("progress", True)),
    )
    if par_s.n_jobs == 0:
        raise ConfigError("parallel.n_jobs must be a positive integer or -1 (all cores), got 0")
    sim = _section(cfg, "sim")
    _check_sim(sim)
    return RunSettings(
        seed=seed,
        plant=dict(cfg["plant"]),
        dictionary=dict(cfg["dictionary"]),
        topology=topo,
        data=data_s,
        design=design_s,
        kappa=kappa,
        mu=mu,
        parallel=par_s,
        sim=sim,
        logger=_section(cfg, "logger"),
        experiment=str(cfg.get("experiment_name", "custom")),
        paper=_section(cfg, "paper"),
        resume=resume,
        n_features=n_features,
    )


def _config_errors() -> tuple[type[Exception], ...]:
    from ddism_lab.dictionary import DictionaryError
    from ddism_lab.expressions import ExpressionError
    from ddism_lab.plant import PlantError
    from ddism_lab.topology import TopologyError

    return (
        ConfigError,
        DataError,
        ISSSettingsError,
        ISMSettingsError,
        TopologyError,
        DictionaryError,
        PlantError,
        ExpressionError,
    )


#: Exceptions whose message names a config key (reported as config errors, not tracebacks).
CONFIG_ERRORS: tuple[type[Exception], ...] = _config_errors()


def compose(overrides: list[str] | None = None, conf_dir: str | None = None):
    """Compose the project's Hydra config tree with overrides, outside a Hydra run.

    For scripts, notebooks and tests: ``run(compose(["experiment=paper_ring"]))`` is the
    ``ddism-lab experiment=paper_ring`` job without its run directory (no files unless
    ``run(..., out_dir=...)``).

    Parameters
    ----------
    overrides : list of str, optional
        Hydra overrides, e.g. ``["experiment=paper_star", "topology.n_subsystems=500"]``.
    conf_dir : str, optional
        Another config tree (default: the repository's ``conf/``).
    """
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    from ddism_lab.cli import CONF_DIR

    with initialize_config_dir(config_dir=conf_dir or CONF_DIR, version_base="1.3"):
        return _compose("config", overrides=list(overrides or []))
