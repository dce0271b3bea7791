"""Validated simulation settings: the ``sim`` config group, scenarios, perturbations."""

from __future__ import annotations

import logging
import math
import numbers
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

# Defined in ddism_lab.errors (one exception module), shown as ddism_lab.simulate.*
from ddism_lab.errors import SimConfigError, SimulationError  # noqa: F401 - re-exported
from ddism_lab.util import to_plain as _plain

log = logging.getLogger("ddism_lab")

CONTROLLERS = ("ism", "iss_only")
ENGINES = ("numba", "numpy")
INTEGRATORS = ("euler", "rk4")
PERTURBATIONS = ("none", "plant", "sine", "random", "step")
_PERT_CODE = {name: code for code, name in enumerate(PERTURBATIONS)}
_AGGREGATES = ("V", "norm_x", "max_abs_x", "max_abs_sigma", "u_rms")


def _number(
    value: object,
    key: str,
    *,
    positive: bool = False,
    minimum: float | None = None,
    integer: bool = False,
) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SimConfigError(f"{key} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise SimConfigError(f"{key} must be finite, got {value!r}")
    if integer and not v.is_integer():
        raise SimConfigError(f"{key} must be an integer, got {value!r}")
    if positive and not v > 0:
        raise SimConfigError(f"{key} must be > 0, got {value!r}")
    if minimum is not None and v < minimum:
        raise SimConfigError(f"{key} must be >= {minimum:g}, got {value!r}")
    return v


def _integer(value: object, key: str, *, minimum: int | None = None) -> int:
    v = _number(value, key, integer=True, minimum=minimum)
    return int(v)


def _choice(value: object, key: str, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise SimConfigError(f"{key}={value!r}; choose one of {', '.join(choices)}")
    return value


def _boolean(value: object, key: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise SimConfigError(f"{key} must be true or false, got {value!r}")
    return bool(value)


def _check_keys(cfg: Mapping, allowed: Sequence[str], key: str) -> None:
    unknown = sorted(str(k) for k in cfg if k not in allowed)
    if unknown:
        raise SimConfigError(
            f"{key}.{unknown[0]} is not a simulation setting; allowed keys of {key} are "
            f"{', '.join(allowed)}"
        )


def _box(value: object, key: str) -> tuple[float, float]:
    """``a`` -> ``(-a, a)``; ``[lo, hi]`` -> ``(lo, hi)``."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        a = _number(value, key, positive=True)
        return (-a, a)
    if isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 2:
        lo = _number(value[0], f"{key}[0]")
        hi = _number(value[1], f"{key}[1]")
        if not lo < hi:
            raise SimConfigError(f"{key} must be [lo, hi] with lo < hi, got {list(value)!r}")
        return (lo, hi)
    raise SimConfigError(
        f"{key} must be a half-width a > 0 (box [-a, a]) or a pair [lo, hi], got {value!r}"
    )


def _steps_of(period: float, dt: float, key: str, dt_key: str) -> int:
    """``period / dt`` as an integer, or a clear error naming ``key``."""
    if period < dt * (1 - 1e-9):
        raise SimConfigError(f"{key}={period:g} must be >= {dt_key}={dt:g}")
    ratio = period / dt
    steps = round(ratio)
    if abs(ratio - steps) > 1e-6 * max(1.0, ratio):
        raise SimConfigError(
            f"{key}={period:g} must be an integer multiple of {dt_key}={dt:g} "
            f"(ratio {ratio:.6g}); e.g. {key}={max(1, math.ceil(ratio - 1e-9)) * dt:g}"
        )
    return int(steps)


@dataclass(frozen=True)
class PerturbationSettings:
    """The matched perturbation ``gamma_i(x_i, t)`` applied in the simulation.

    Parameters
    ----------
    kind : {"plant", "sine", "random", "step", "none"}
        ``plant``: the plant's own ``gamma`` expressions (the paper's ``20 sin(100 t)``);
        ``sine``: ``a sin(frequency t + phi_ic)`` per input with phases ``phi_ic`` uniform in
        ``[0, phase_spread)`` drawn from the seed; ``random``: uniform in ``[-a, a]`` per input,
        held for ``hold`` seconds, drawn from the seed; ``step``: ``a`` from ``time`` on;
        ``none``: zero. For ``m > 1`` inputs each component uses ``a / sqrt(m)``, so
        ``|gamma_i| <= a`` always.
    amplitude : float or None
        ``a``; None means the plant's ``gamma_bound`` (the design bound ``Gamma``).
    frequency : float
        Angular frequency in rad/s of ``sine`` (the paper's 100).
    phase_spread : float
        Width of the phase distribution of ``sine`` (rad); 0 puts every subsystem in phase.
    hold : float
        Hold time (s) of ``random``; must be an integer multiple of ``dt``.
    time : float
        Switch-on time (s) of ``step``.
    seed : int
        Stream of the phases / random values (combined with the run seed).
    allow_exceed : bool
        Allow ``amplitude > gamma_bound`` (with a warning) to probe robustness beyond the
        design bound of eq. ``Theta``; otherwise that is an error.
    """

    kind: str = "plant"
    amplitude: float | None = None
    frequency: float = 100.0
    phase_spread: float = 0.0
    hold: float = 0.01
    time: float = 0.0
    seed: int = 0
    allow_exceed: bool = False

    KEYS = (
        "kind",
        "amplitude",
        "frequency",
        "phase_spread",
        "hold",
        "time",
        "seed",
        "allow_exceed",
    )

    @classmethod
    def from_config(
        cls, cfg: Mapping | None, *, key: str = "sim.perturbation", base: PerturbationSettings
    ) -> PerturbationSettings:
        """Validate a (possibly partial) mapping over ``base``.

        Examples
        --------
        >>> PerturbationSettings.from_config({"kind": "sine"}, base=PerturbationSettings()).kind
        'sine'
        >>> PerturbationSettings.from_config({"kind": "chirp"}, base=PerturbationSettings())
        Traceback (most recent call last):
        ...
        ddism_lab.simulate.SimConfigError: sim.perturbation.kind='chirp'; choose one of none, \
plant, sine, random, step
        """
        if cfg is None:
            return base
        if isinstance(cfg, str):
            cfg = {"kind": cfg}
        if not isinstance(cfg, Mapping):
            raise SimConfigError(f"{key} must be a mapping (e.g. {{kind: sine}}), got {cfg!r}")
        _check_keys(cfg, cls.KEYS, key)
        out: dict[str, Any] = {}
        if "kind" in cfg:
            out["kind"] = _choice(cfg["kind"], f"{key}.kind", PERTURBATIONS)
        if cfg.get("amplitude") is not None:
            out["amplitude"] = _number(cfg["amplitude"], f"{key}.amplitude", minimum=0.0)
        elif "amplitude" in cfg:
            out["amplitude"] = None
        for name in ("frequency", "hold"):
            if name in cfg:
                out[name] = _number(cfg[name], f"{key}.{name}", positive=True)
        if "phase_spread" in cfg:
            out["phase_spread"] = _number(cfg["phase_spread"], f"{key}.phase_spread", minimum=0.0)
        if "time" in cfg:
            out["time"] = _number(cfg["time"], f"{key}.time", minimum=0.0)
        if "seed" in cfg:
            out["seed"] = _integer(cfg["seed"], f"{key}.seed", minimum=0)
        if "allow_exceed" in cfg:
            out["allow_exceed"] = _boolean(cfg["allow_exceed"], f"{key}.allow_exceed")
        return replace(base, **out)

    def resolved_amplitude(self, gamma_bound: float, *, key: str = "sim.perturbation") -> float:
        """The amplitude, checked against the design bound ``Gamma`` (eq. ``Gamma``)."""
        a = gamma_bound if self.amplitude is None else float(self.amplitude)
        if self.kind in ("sine", "random", "step") and a > gamma_bound * (1 + 1e-12):
            msg = (
                f"{key}.amplitude={a:g} exceeds the design bound plant.gamma_bound="
                f"{gamma_bound:g} used for Theta (eq. Theta): the sliding mode is not guaranteed"
            )
            if not self.allow_exceed:
                raise SimConfigError(msg + f"; lower it or set {key}.allow_exceed=true")
            warnings.warn(msg, stacklevel=3)
        return a

    def to_dict(self) -> dict:
        """Plain JSON-able form."""
        return {k: getattr(self, k) for k in self.KEYS}


@dataclass(frozen=True)
class ScenarioSettings:
    """One simulated scenario (a row of ``sim.scenarios``).

    Parameters
    ----------
    name : str
        Label (used in chunks, metrics and figure names).
    controller : {"ism", "iss_only"}
        ``u* + u^ISM`` or ``u*`` alone.
    x0_box : (float, float)
        Initial states uniform in ``[lo, hi]`` per state component.
    horizon : float
        Simulated time (s).
    draw : int
        Index of the initial-state draw (scenarios with equal box and draw start equal).
    perturbation : PerturbationSettings
        The perturbation of this scenario.
    """

    name: str
    controller: str
    x0_box: tuple[float, float]
    horizon: float
    draw: int = 0
    perturbation: PerturbationSettings = field(default_factory=PerturbationSettings)

    KEYS = ("name", "controller", "x0_box", "horizon", "draw", "perturbation")

    def to_dict(self) -> dict:
        """Plain JSON-able form."""
        return {
            "name": self.name,
            "controller": self.controller,
            "x0_box": list(self.x0_box),
            "horizon": self.horizon,
            "draw": self.draw,
            "perturbation": self.perturbation.to_dict(),
        }


@dataclass(frozen=True)
class SimSettings:
    """Validated ``sim`` config group (see ``conf/sim/default.yaml``).

    Every invalid value raises :class:`SimConfigError` naming the key, e.g.
    ``sim.control_period=0.00015 must be an integer multiple of sim.dt=0.0001``.

    Examples
    --------
    >>> s = SimSettings.from_config({"dt": 1e-4, "control_period": 2e-4, "horizon": 1.0})
    >>> s.control_every, [sc.name for sc in s.scenarios]
    (2, ['iss_only', 'ism'])
    >>> SimSettings.from_config({"dt": 1e-4, "control_period": 1.5e-4})
    Traceback (most recent call last):
    ...
    ddism_lab.simulate.SimConfigError: sim.control_period=0.00015 must be an integer multiple \
of sim.dt=0.0001 (ratio 1.5); e.g. sim.control_period=0.0002
    """

    enabled: bool = True
    engine: str = "numba"
    integrator: str = "euler"
    dt: float = 1e-4
    control_period: float | None = None
    horizon: float = 3.0
    x0_box: tuple[float, float] = (-1.0, 1.0)
    boundary_layer: float = 0.0
    representatives: int | tuple[int, ...] = 10
    decimate: int = 10
    block_steps: int = 2000
    n_jobs: int = 1
    threads: int = 1
    converge_tol: float = 0.05
    clf_floor_factor: float = 2.0
    divergence_threshold: float = 1e100
    figures: bool = True
    progress: bool = True
    figure_formats: tuple[str, ...] = ("png", "pdf")
    perturbation: PerturbationSettings = field(default_factory=PerturbationSettings)
    scenarios: tuple[ScenarioSettings, ...] = ()

    KEYS = (
        "enabled",
        "engine",
        "integrator",
        "dt",
        "control_period",
        "horizon",
        "x0_box",
        "boundary_layer",
        "representatives",
        "decimate",
        "block_steps",
        "n_jobs",
        "threads",
        "converge_tol",
        "clf_floor_factor",
        "divergence_threshold",
        "figures",
        "progress",
        "figure_formats",
        "perturbation",
        "scenarios",
    )

    @property
    def control_every(self) -> int:
        """Integration steps per controller sample."""
        return _steps_of(self.control_period or self.dt, self.dt, "sim.control_period", "sim.dt")

    @classmethod
    def from_config(cls, cfg: Mapping | None, *, key: str = "sim") -> SimSettings:
        """Validate the ``sim`` mapping (plain dict or OmegaConf node).

        Missing keys take the defaults of this class; ``scenarios`` defaults to the paper's two
        main scenarios (``iss_only`` and ``ism`` from ``x0_box``).
        """
        cfg = _plain(cfg) or {}
        if not isinstance(cfg, Mapping):
            raise SimConfigError(f"{key} must be a mapping, got {cfg!r}")
        _check_keys(cfg, cls.KEYS, key)
        d = cls()
        kw: dict[str, Any] = {}
        if "enabled" in cfg:
            kw["enabled"] = _boolean(cfg["enabled"], f"{key}.enabled")
        if "engine" in cfg:
            kw["engine"] = _choice(cfg["engine"], f"{key}.engine", ENGINES)
        if "integrator" in cfg:
            kw["integrator"] = _choice(cfg["integrator"], f"{key}.integrator", INTEGRATORS)
        dt = _number(cfg.get("dt", d.dt), f"{key}.dt", positive=True)
        kw["dt"] = dt
        cp = cfg.get("control_period")
        if cp is not None:
            cp = _number(cp, f"{key}.control_period", positive=True)
            _steps_of(cp, dt, f"{key}.control_period", f"{key}.dt")
        kw["control_period"] = cp
        horizon = _number(cfg.get("horizon", d.horizon), f"{key}.horizon", positive=True)
        kw["horizon"] = horizon
        box = _box(cfg.get("x0_box", d.x0_box[1]), f"{key}.x0_box")
        kw["x0_box"] = box
        if "boundary_layer" in cfg:
            kw["boundary_layer"] = _number(
                cfg["boundary_layer"], f"{key}.boundary_layer", minimum=0.0
            )
        if "representatives" in cfg:
            kw["representatives"] = _representatives_value(
                cfg["representatives"], f"{key}.representatives"
            )
        for name, minimum in (("decimate", 1), ("block_steps", 1), ("threads", 1)):
            if name in cfg:
                kw[name] = _integer(cfg[name], f"{key}.{name}", minimum=minimum)
        if "n_jobs" in cfg:
            nj = _integer(cfg["n_jobs"], f"{key}.n_jobs", minimum=-1)
            if nj == 0:
                raise SimConfigError(f"{key}.n_jobs must be a positive integer or -1, got 0")
            kw["n_jobs"] = nj
        for name in ("converge_tol", "clf_floor_factor", "divergence_threshold"):
            if name in cfg:
                kw[name] = _number(cfg[name], f"{key}.{name}", positive=True)
        for name in ("figures", "progress"):
            if name in cfg:
                kw[name] = _boolean(cfg[name], f"{key}.{name}")
        if "figure_formats" in cfg:
            fmts = cfg["figure_formats"]
            if isinstance(fmts, str):
                fmts = [fmts]
            if not isinstance(fmts, Sequence) or not all(f in ("png", "pdf", "svg") for f in fmts):
                raise SimConfigError(
                    f"{key}.figure_formats must be a list of png, pdf, svg, got {fmts!r}"
                )
            kw["figure_formats"] = tuple(fmts)
        pert = PerturbationSettings.from_config(
            cfg.get("perturbation"), key=f"{key}.perturbation", base=PerturbationSettings()
        )
        kw["perturbation"] = pert
        kw["scenarios"] = _scenarios_value(
            cfg.get("scenarios"), f"{key}.scenarios", horizon=horizon, box=box, pert=pert
        )
        return cls(**kw)

    def check(self, *, n_subsystems: int, gamma_bound: float) -> None:
        """The checks that need the network: call before the design to fail early.

        Perturbation amplitudes against the design bound ``Gamma`` (``plant.gamma_bound``),
        hold times against ``dt`` and explicit representative indices against ``N``.

        Examples
        --------
        >>> s = SimSettings.from_config({"perturbation": {"kind": "sine", "amplitude": 25}})
        >>> s.check(n_subsystems=10, gamma_bound=20.0)
        Traceback (most recent call last):
        ...
        ddism_lab.simulate.SimConfigError: sim.scenarios[0].perturbation.amplitude=25 exceeds the design bound plant.gamma_bound=20 used for Theta (eq. Theta): the sliding mode is not guaranteed; lower it or set sim.scenarios[0].perturbation.allow_exceed=true
        """
        for k, sc in enumerate(self.scenarios):
            where = f"sim.scenarios[{k}].perturbation"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # simulate() warns when it runs
                sc.perturbation.resolved_amplitude(gamma_bound, key=where)
            if sc.perturbation.kind == "random":
                _steps_of(sc.perturbation.hold, self.dt, f"{where}.hold", "sim.dt")
        _representative_rows(self.representatives, n_subsystems, "sim.representatives")

    def to_dict(self) -> dict:
        """Plain JSON-able form (for ``metrics.json``)."""
        out = {k: getattr(self, k) for k in self.KEYS if k not in ("scenarios", "perturbation")}
        out["x0_box"] = list(self.x0_box)
        out["figure_formats"] = list(self.figure_formats)
        if isinstance(self.representatives, tuple):
            out["representatives"] = list(self.representatives)
        out["perturbation"] = self.perturbation.to_dict()
        out["scenarios"] = [s.to_dict() for s in self.scenarios]
        return out


def _representatives_value(value: object, key: str) -> int | tuple[int, ...]:
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return _integer(value, key, minimum=1)
    if isinstance(value, Sequence) and not isinstance(value, str) and len(value) > 0:
        idx = tuple(_integer(v, f"{key}[{k}]", minimum=0) for k, v in enumerate(value))
        if len(set(idx)) != len(idx):
            raise SimConfigError(f"{key} has repeated indices: {list(value)!r}")
        return idx
    raise SimConfigError(
        f"{key} must be a count >= 1 (spread over the network) or a list of subsystem "
        f"indices, got {value!r}"
    )


def _scenarios_value(
    value: object, key: str, *, horizon: float, box: tuple[float, float], pert: PerturbationSettings
) -> tuple[ScenarioSettings, ...]:
    if value is None:
        value = [
            {"name": "iss_only", "controller": "iss_only"},
            {"name": "ism", "controller": "ism"},
        ]
    if isinstance(value, Mapping) or isinstance(value, str) or not isinstance(value, Sequence):
        raise SimConfigError(f"{key} must be a list of scenario mappings, got {value!r}")
    if len(value) == 0:
        raise SimConfigError(f"{key} is empty; give at least one scenario or set sim.enabled=false")
    out = []
    names: set[str] = set()
    for k, sc in enumerate(value):
        where = f"{key}[{k}]"
        if not isinstance(sc, Mapping):
            raise SimConfigError(f"{where} must be a mapping with name and controller, got {sc!r}")
        _check_keys(sc, ScenarioSettings.KEYS, where)
        name = sc.get("name", sc.get("controller"))
        if not isinstance(name, str) or not name or not name.replace("_", "").isalnum():
            raise SimConfigError(
                f"{where}.name must be a non-empty identifier-like string, got {name!r}"
            )
        if name in names:
            raise SimConfigError(f"{where}.name={name!r} is used twice; scenario names are unique")
        names.add(name)
        controller = sc.get("controller", name if name in CONTROLLERS else None)
        controller = _choice(controller, f"{where}.controller", CONTROLLERS)
        out.append(
            ScenarioSettings(
                name=name,
                controller=controller,
                x0_box=_box(sc["x0_box"], f"{where}.x0_box") if "x0_box" in sc else box,
                horizon=_number(sc["horizon"], f"{where}.horizon", positive=True)
                if "horizon" in sc
                else horizon,
                draw=_integer(sc.get("draw", 0), f"{where}.draw", minimum=0),
                perturbation=PerturbationSettings.from_config(
                    sc.get("perturbation"), key=f"{where}.perturbation", base=pert
                ),
            )
        )
    return tuple(out)


def _representative_rows(spec: int | Sequence[int], N: int, key: str) -> np.ndarray:
    if isinstance(spec, numbers.Integral) and not isinstance(spec, bool):
        count = _integer(spec, key, minimum=1)
        return np.unique(np.round(np.linspace(0, N - 1, min(count, N))).astype(np.int64))
    rows = np.asarray([_integer(v, f"{key}[{k}]", minimum=0) for k, v in enumerate(spec)])
    if rows.size == 0:
        raise SimConfigError(f"{key} is empty; give a count or at least one index")
    if rows.max() >= N:
        raise SimConfigError(f"{key} contains {int(rows.max())} but the network has N={N}")
    return rows.astype(np.int64)
