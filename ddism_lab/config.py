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

from ddism_lab.config_schema import (  # noqa: F401 - re-exported
    BACKENDS,
    CONF_DIR,
    CONF_SOURCE,
    IN_CHECKOUT,
    DataConf,
    DesignConf,
    ISMConf,
    ParallelConf,
    ParallelSettings,
    PathsConf,
    RootConf,
    TopologyConf,
    register_configs,
    register_resolvers,
)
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
from ddism_lab.errors import ConfigError, TooLargeError
from ddism_lab.util import to_plain, unknown_key_message

__all__ = [
    "ConfigError",
    "TooLargeError",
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
    "CONF_DIR",
    "CONF_SOURCE",
]

log = logging.getLogger("ddism_lab")



# ---------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class RunSettings:
    """Everything a run needs, validated once (:func:`validate_config`).

    The plain sections (``plant``, ``dictionary``, ``topology``, ``sim``, ``logger``) are kept
    as they were configured; the built objects beside them are what the stages use, so no stage
    parses the config again: ``plant_spec`` (:class:`~ddism_lab.plant.PlantSpec`),
    ``dictionary_spec`` (:class:`~ddism_lab.dictionary.Dictionary`), ``interconnection``
    (:class:`~ddism_lab.topology.Interconnection`), ``sim_settings``
    (:class:`~ddism_lab.simulate.SimSettings`, ``None`` without a ``sim`` section) and
    ``logger_spec`` (the checked ``logger`` options). ``sim["enabled"]`` is always filled in
    (from ``sim_settings``), so ``settings.sim.get("enabled")`` and the simulator agree.
    """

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
    tune_kappa: bool = False
    tune_samples: int = 8
    kappa_fallback: bool = False
    plant_spec: Any = None
    dictionary_spec: Any = None
    interconnection: Any = None
    sim_settings: Any = None
    logger_spec: Any = None
    memory: Any = None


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


def _check_topology(topo: dict, n_states: int):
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
        if not np.all(np.isfinite(p)):
            raise ConfigError("topology.pattern contains NaN or inf; every entry must be finite")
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
        return build_topology(
            key, None if n is None else int(n), None if w is None else float(w), **dict(params)
        )
    except TopologyError as exc:
        raise ConfigError(str(exc)) from None


def _check_sim(sim: dict) -> Any:
    """The simulator's settings of the ``sim`` group (``None`` when there is no group).

    Enabled or not, the group is checked by :meth:`ddism_lab.simulate.SimSettings.from_config`;
    when enabled, ``sim.dt <= sim.control_period`` and both no larger than the shortest
    scenario horizon (one step over the whole horizon is no simulation).
    """
    if not sim:
        return None
    if sim.get("kind") == "none":  # `sim=none`: nothing else is read
        sim = {k: v for k, v in sim.items() if k not in ("kind", "decimate")}
    enabled = sim.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ConfigError(f"sim.enabled must be true or false, got {enabled!r}")
    for key in ("dt", "control_period"):
        if sim.get(key) is not None:
            _num(sim, key, "sim", positive=True)
    dt, period = sim.get("dt"), sim.get("control_period")
    if enabled and dt is not None and period is not None and dt > period:
        raise ConfigError(
            f"sim.dt={dt:g} must be <= sim.control_period={period:g} (the integrator cannot "
            "step over a control update); lower sim.dt or raise sim.control_period"
        )
    try:  # the simulator's own checks of the whole group, when it is importable
        from ddism_lab.simulate import SimConfigError, SimSettings
    except ImportError:  # pragma: no cover - the simulator is optional here
        return None
    try:
        settings = SimSettings.from_config(sim)
    except SimConfigError as exc:
        if not enabled:  # a disabled group is not the simulator's business yet
            return None
        raise ConfigError(str(exc)) from None
    if enabled and settings.scenarios:
        short = min(settings.scenarios, key=lambda sc: sc.horizon)
        step = max(settings.dt, settings.control_period or settings.dt)
        if step > short.horizon:
            which = "sim.control_period" if step != settings.dt else "sim.dt"
            raise ConfigError(
                f"{which}={step:g} must be <= the shortest horizon (scenario {short.name!r}: "
                f"{short.horizon:g} s); lower {which} (e.g. {which}={short.horizon / 1000:g})"
            )
    return settings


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


#: Range rules of the numeric fields read by :func:`_fields` (defaults come from the schemas).
_RULES: dict[str, dict[str, Any]] = {
    "data.T": {"integer": True, "minimum": 2},
    "data.tau": {"positive": True},
    "data.amplitude": {"minimum": 0},
    "data.x0_amplitude": {"minimum": 0},
    "data.internal_amplitude": {"minimum": 0},
    "data.substeps": {"integer": True, "minimum": 1},
    "data.prbs_hold": {"integer": True, "minimum": 1},
    "data.noise_std": {"minimum": 0},
    "data.savgol_window": {"integer": True, "minimum": 3},
    "data.savgol_order": {"integer": True, "minimum": 1},
    "data.experiments": {"integer": True, "minimum": 1},
    "data.x0_tol": {"minimum": 0},
    "design.kappa": {"positive": True},
    "design.mu": {"positive": True},
    "design.lmi_margin": {"positive": True},
    "design.cond_cap": {"positive": True},
    "design.rank_tol": {"positive": True},
    "design.residual_tol": {"positive": True},
    "design.eq_tol": {"positive": True},
    "design.b_tol": {"positive": True},
    "design.max_iter": {"integer": True, "minimum": 1},
    "design.max_rounds": {"integer": True, "minimum": 1},
    "design.T_growth": {"minimum": 1.0},
    "design.gain_weight": {"minimum": 0},
    "design.tune_samples": {"integer": True, "minimum": 1},
    "design.step_fraction": {"positive": True},
    "design.step": {"positive": True},
    "design.T_min": {"integer": True, "minimum": 2},
    "ism.theta_margin": {"positive": True},
    "ism.boundary_layer": {"minimum": 0},
    "ism.region": {"minimum": 0},
    "ism.region_safety": {"minimum": 1},
    "parallel.n_jobs": {"integer": True},
    "parallel.shard_size": {"integer": True, "minimum": 1},
}
_PLANT_KEYS = ("f", "B", "gamma", "gamma_bound", "name")


def _fields(section: dict, where: str, schema: type) -> dict[str, Any]:
    """Every field of ``schema`` read from ``section`` with the schema's default (one source).

    Unknown keys are refused (closed schema, also against ``+key=value``); numbers follow
    :data:`_RULES`; strings and booleans are type-checked.
    """
    from dataclasses import MISSING, fields

    names = [f.name for f in fields(schema)]
    for key in section:
        if key not in names:
            raise ConfigError(unknown_key_message(where, str(key), names))
    out: dict[str, Any] = {}
    for f in fields(schema):
        default = f.default if f.default is not MISSING else None
        v = section.get(f.name, default)
        if v == "???":
            raise ConfigError(f"{where}.{f.name} is missing; set it, e.g. {where}.{f.name}=...")
        if v is None:
            if default is not None and "None" not in str(f.type):
                raise ConfigError(f"{where}.{f.name} must not be null (default: {default!r})")
            out[f.name] = None
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                raise ConfigError(f"{where}.{f.name} must be true or false, got {v!r}")
            out[f.name] = v
        elif isinstance(default, str):
            if not isinstance(v, str):
                raise ConfigError(f"{where}.{f.name} must be a string, got {v!r}")
            out[f.name] = v
        elif f"{where}.{f.name}" in _RULES or isinstance(default, int | float):
            out[f.name] = _num({f.name: v}, f.name, where, **_RULES.get(f"{where}.{f.name}", {}))
        else:
            out[f.name] = v
    return out


def _matrix(value: Any, key: str, shape: tuple[int, int], hint: str = "") -> tuple:
    """A finite ``shape`` matrix from a list of rows, or a one-line error naming ``key``."""
    rows = value if isinstance(value, list | tuple) else None
    if rows is None or not rows or not all(isinstance(r, list | tuple) for r in rows):
        raise ConfigError(
            f"{key} must be a matrix written as a list of rows, e.g. {key}="
            f"[{', '.join(['[' + ', '.join(['1.0'] * shape[1]) + ']'] * shape[0])}], got "
            f"{value!r}{hint}"
        )
    try:
        a = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must hold numbers in rows of equal length, got {value!r}{hint}") from None
    if a.shape != shape:
        raise ConfigError(f"{key} has shape {a.shape}; it must be {shape}{hint}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{key} contains NaN or inf; every entry must be finite")
    return tuple(tuple(float(v) for v in row) for row in a)


def _check_memory(N: int, n: int, m: int, z: int, data_s: CollectionSettings,
                  par_s: ParallelSettings) -> Any:
    """Refuse sizes whose up-front estimate exceeds the available memory (:class:`TooLargeError`)."""
    from ddism_lab.metrics import available_memory, estimate_design_memory

    est = estimate_design_memory(N, n, m, z, data_s.T, n_jobs=par_s.n_jobs,
                                 shard_size=par_s.shard_size, extended=True)
    avail = available_memory()
    if est.total > avail or est.largest > avail:
        raise TooLargeError(
            f"topology.n_subsystems={N}, data.T={data_s.T}, z={z}: the design needs "
            f"{est.describe()} but {avail / 1e9:.3g} GB are available; lower "
            "topology.n_subsystems, data.T or the dictionary size (or parallel.shard_size)"
        )
    return est


def validate_config(cfg: Any) -> RunSettings:
    """Check the composed config and build the settings objects (once, for every stage).

    Parameters
    ----------
    cfg : DictConfig or dict
        The composed config (or a plain dict: missing keys take the schemas' defaults, the
        same as ``conf/``'s).

    Returns
    -------
    RunSettings

    Raises
    ------
    ConfigError
        Naming the key, the bad value and the fix; :class:`~ddism_lab.errors.TooLargeError`
        when the size cannot fit in memory.
    """
    from dataclasses import fields as dc_fields

    from ddism_lab.dictionary import Dictionary, DictionaryError
    from ddism_lab.expressions import ExpressionError
    from ddism_lab.plant import Plant, PlantError, PlantSpec

    cfg = to_plain(cfg)
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the config must be a mapping, got {type(cfg).__name__}")
    known_root = [f.name for f in dc_fields(RootConf)] + ["hydra"]
    for key in cfg:
        if key not in known_root:
            raise ConfigError(unknown_key_message("", str(key), known_root))
    seed = _num(cfg, "seed", "<root>", integer=True, minimum=0, default=0)
    resume = cfg.get("resume", False)
    if not isinstance(resume, bool):
        raise ConfigError(f"resume must be true or false, got {resume!r}")
    data = _fields(_section(cfg, "data"), "data", DataConf)
    design = _fields(_section(cfg, "design"), "design", DesignConf)
    ism = _fields(_section(cfg, "ism"), "ism", ISMConf)
    par = _fields(_section(cfg, "parallel"), "parallel", ParallelConf)
    _fields(_section(cfg, "paths"), "paths", PathsConf)
    topo = _section(cfg, "topology")
    for key in topo:
        if key not in ("name", "n_subsystems", "weight", "pattern", "params"):
            raise ConfigError(unknown_key_message(
                "topology", str(key), ("name", "n_subsystems", "weight", "pattern", "params")))
    for name in ("plant", "dictionary"):
        sec = cfg.get(name)
        if not isinstance(sec, Mapping):
            raise ConfigError(
                f"{name} must be a config group (e.g. {name}=paper_...) or a mapping, got {sec!r}"
            )
    for key in cfg["plant"]:
        if key not in _PLANT_KEYS:
            raise ConfigError(unknown_key_message("plant", str(key), _PLANT_KEYS))
    try:
        B = cfg["plant"].get("B")
        if B is not None and not isinstance(B, list | tuple):
            raise PlantError(
                f"plant.B must be an n x m matrix written as a list of rows (e.g. "
                f"plant.B=[[0.0],[1.0]]), got {B!r}"
            )
        plant = PlantSpec.from_config(cfg["plant"], key="plant")
        Plant(plant)  # compiles f and gamma: a bad expression fails here, naming its key
        dcfg = dict(cfg["dictionary"])
        dcfg.setdefault("n_states", plant.n_states)
        dictionary = Dictionary.from_config(dcfg, key="dictionary")
        n_features = dictionary.n_features
    except (PlantError, DictionaryError, ExpressionError) as exc:
        raise ConfigError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"plant: {exc}") from None
    try:  # the a-posteriori checks (ddism_lab.checks), validated before any work
        from ddism_lab.checks import CheckSettings

        CheckSettings.from_config(cfg.get("checks"))
    except ImportError:  # pragma: no cover
        pass
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    try:
        data_s = CollectionSettings(**data)
        for key, known in (("formulation", FORMULATIONS), ("objective", OBJECTIVES)):
            if design[key] not in known:
                raise ConfigError(f"design.{key}={design[key]!r}; choose one of {known}")
        iss_names = [f.name for f in dc_fields(ISSSettings)]
        iss_kw = {k: design[k] for k in iss_names if k in design}
        iss_kw["step"] = design_step(design, _section(cfg, "sim"))
        iss = ISSSettings(**iss_kw)
        C = ism["C"]
        c_hint = (f" for plant.B (ism.c_rule={ism['c_rule']!r}; leave ism.C=null with "
                  "ism.c_rule=auto, or choose ism.c_rule: auto, fixed, pseudo_inverse or transpose)")
        if C is not None and ism["c_rule"] in ("fixed", "auto"):
            C = _matrix(C, "ism.C", (plant.n_inputs, plant.n_states), c_hint)
        elif C is not None:
            C = tuple(tuple(float(v) for v in row) for row in C)
        ism_s = ISMSettings(**{**ism, "C": C})
    except ConfigError:
        raise
    except (DataError, ISSSettingsError, ISMSettingsError) as exc:
        raise ConfigError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad value in the config: {exc}") from None
    ism_s = _portable_region(data_s, ism_s)
    design_s = DesignSettings(
        iss=iss,
        ism=ism_s,
        verify=VerifySettings(eq_tol=design["eq_tol"], b_tol=design["b_tol"]),
        max_rounds=design["max_rounds"],
        T_growth=design["T_growth"],
        # Lemma 1: [Delta; U] of full row rank needs T >= z + m
        T_min=n_features + plant.n_inputs if design["T_min"] is None else design["T_min"],
        # exact data fix the SDP's optimum: more data cannot mend Theorem 3, kappa_fallback does
        recollect_binding=not (
            design["kappa_fallback"]
            and data_s.source == "plant"
            and data_s.derivative == "exact"
            and data_s.noise_std == 0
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
    for key in ("kappa", "mu"):
        if design[key] is None:
            raise ConfigError(f"design.{key} is missing")
    if par["backend"] not in BACKENDS:
        raise ConfigError(f"parallel.backend={par['backend']!r}; choose one of {BACKENDS}")
    n_jobs = par["n_jobs"]
    if n_jobs == 0 or n_jobs < -1:
        raise ConfigError(
            f"parallel.n_jobs must be a positive integer or -1 (all cores), got {n_jobs}"
        )
    from ddism_lab.metrics import available_cpus

    cpus = available_cpus()
    if n_jobs > cpus:
        log.warning("parallel.n_jobs=%d exceeds the %d CPU core(s) available: using %d",
                    n_jobs, cpus, cpus)
        par["n_jobs"] = cpus
    par_s = ParallelSettings(**par)
    n_sub = topo.get("n_subsystems")
    if isinstance(n_sub, int) and not isinstance(n_sub, bool) and n_sub >= 1:
        memory = _check_memory(n_sub, plant.n_states, plant.n_inputs, n_features, data_s, par_s)
    else:
        memory = None
    net = _check_topology(topo, plant.n_states)
    if memory is None and net is not None:
        memory = _check_memory(net.n_subsystems, plant.n_states, plant.n_inputs, n_features,
                               data_s, par_s)
    sim = _section(cfg, "sim")
    sim_settings = _check_sim(sim)
    if sim:
        sim["enabled"] = bool(sim_settings.enabled) if sim_settings is not None else bool(
            sim.get("enabled", False))
    logger = _section(cfg, "logger")
    try:
        from ddism_lab.recorders.factory import validate_logger_config

        logger_spec = validate_logger_config(logger) if logger else None
    except ImportError:  # pragma: no cover
        logger_spec = None
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc).strip().splitlines()[0]) from None
    return RunSettings(
        seed=seed,
        plant=dict(cfg["plant"]),
        dictionary=dict(cfg["dictionary"]),
        topology=topo,
        data=data_s,
        design=design_s,
        kappa=float(design["kappa"]),
        mu=float(design["mu"]),
        parallel=par_s,
        sim=sim,
        logger=logger,
        experiment=str(cfg.get("experiment_name", "custom")),
        paper=_section(cfg, "paper"),
        resume=resume,
        n_features=n_features,
        tune_kappa=bool(design["tune_kappa"]),
        tune_samples=int(design["tune_samples"]),
        kappa_fallback=bool(design["kappa_fallback"]),
        plant_spec=plant,
        dictionary_spec=dictionary,
        interconnection=net,
        sim_settings=sim_settings,
        logger_spec=logger_spec,
        memory=memory,
    )


def _config_errors() -> tuple[type[Exception], ...]:
    """:class:`~ddism_lab.errors.ConfigurationError` plus the classes not yet moved there."""
    from ddism_lab.errors import ConfigurationError
    from ddism_lab.topology import TopologyError

    extra: list[type[Exception]] = [TopologyError]
    try:
        from ddism_lab.simulate import SimConfigError

        extra.append(SimConfigError)
    except ImportError:  # pragma: no cover
        pass
    return (ConfigurationError, *(e for e in extra if not issubclass(e, ConfigurationError)))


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

    with initialize_config_dir(config_dir=conf_dir or CONF_DIR, version_base="1.3"):
        return _compose("config", overrides=list(overrides or []))
