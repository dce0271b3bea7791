"""Closed-loop simulation of the designed network (Section V of the paper).

Every subsystem of the coupled network evolves by the **true** dynamics (eq. ``final_subsys``)

    x_i' = f_i(x_i) + B_i u_i + D_i w_i + B_i gamma_i(x_i, t),   D_i w_i = pattern @ sum_j w_ij x_j,

under ``u_i = u_i*`` (controller ``"iss_only"``) or ``u_i = u_i* + u_i^ISM`` (``"ism"``), with

* ``u_i* = K_i Z_i(x_i)`` (eq. ``lemma_u``) over the designer's dictionary;
* the integral sliding variable ``sigma_i = C_i x_i + zeta_i`` (eq. ``integral sliding variable``)
  with the data-based transient function of eq. ``transient_new``,
  ``zeta_i' = -C_i (F_i Z_i(x_i) + D_i w_i)``, ``F_i = (X+ - D W) G_i`` the data-based closed loop
  of eq. ``lemma_closed`` evaluated on the **full** ``Z_i(x_i)``, and ``zeta_i(0) = -C_i x_i(0)``
  so that ``sigma_i(0) = 0``;
* the unit-vector law ``u_i^ISM = -Theta_i sigma_i / |sigma_i|`` (eq. ``ISM_U``; ``-Theta_i
  sign(sigma_i)`` for ``m = 1``, and 0 at ``sigma_i = 0``). An optional boundary layer
  ``-Theta_i sigma_i / max(|sigma_i|, phi)`` (``boundary_layer = phi > 0``) is **beyond the
  paper** (a standard chattering remedy); ``phi = 0`` is the paper's discontinuous law.

Digital implementation
----------------------
The controller (``u*``, ``u^ISM`` and the update of ``zeta``) runs at the sampling instants
``t_k = k h`` (``h = control_period``, an integer multiple of ``dt``) and its output is held
(zero-order hold). ``zeta`` is integrated by the controller itself at its own rate,
``zeta_{k+1} = zeta_k - h C_i (F_i Z_i(x_k) + D_i w_k)``. The plant (with continuous coupling and
perturbation) is integrated at the fixed step ``dt`` by explicit Euler or classical RK4. With
Euler and ``h = dt`` one step of the closed loop is exactly Euler's method applied to the
nominal data-based closed loop plus the matched residual ``B_i (u^ISM + gamma_i)``.

Quasi-sliding band and the CLF floor
------------------------------------
One held sample moves ``sigma_i`` by ``h C_i B_i (u^ISM + gamma_i)``, so in the sampled sliding
mode ``|sigma_i| <= eps_i = h |C_i B_i| (Theta_i + Gamma_i)`` from the first step on (about
``4e-3`` for ``h = 1e-4``, ``Theta = 20.1``, ``Gamma = 20``, ``C B = 1``). With
``E_i = B_i (C_i B_i)^-1`` the state splits as ``x_i = xi_i + E_i sigma_i`` where ``xi`` obeys the
nominal network driven by the bounded offset ``E_i sigma_i`` (the matched residual cancels
exactly). Near the origin the nominal loop is linear, ``A_i = F_i[:, :n]``, so ``|x_i|`` is
ultimately bounded by ``r_i = (|E_i| + g_i) eps_i`` with ``g_i = int_0^inf |e^{A_i s} A_i E_i| ds``
(the L1 gain from ``sigma_i`` to ``xi_i``). Without the ISM the whole perturbation acts:
``r_i = Gamma_i int_0^inf |e^{A_i s} B_i| ds``. The **floor** of the CLF test is

    V_floor = clf_floor_factor * sum_i lambda_max(P_i) r_i^2      (proportional to (h (Theta+Gamma))^2
                                                                  with the ISM),

where ``clf_floor_factor`` (default 2) covers the weak coupling and the discretisation. The
test ``clf_bound_ok`` checks ``V(x(t)) <= V(x(0)) e^{-kappa t} + V_floor`` at every recorded step,
with ``kappa`` the network certificate's rate (Theorem 3, eq. ``New9``). The floor is a practical
ultimate bound derived as above, not a theorem of the paper.

Engines
-------
``engine="numba"`` generates one fused loop over the subsystems per step (coupling, plant,
dictionary, controller, transient function, perturbation and the recorded aggregates) from the
validated expressions' :meth:`~ddism_lab.expressions.Expression.to_source` ``(module="math")``
output (with common sub-expressions shared between plant and dictionary; ``sin``/``cos`` of
``|x| <= pi/4`` inline, within an ulp of libm); config text is never evaluated. The generated module is written to a cache directory (``$DDISM_LAB_KERNEL_CACHE`` or
``~/.cache/ddism_lab/kernels``) and compiled with numba's on-disk cache, so every process compiles
a given (plant, dictionary) kernel once. ``engine="numpy"`` is the plain vectorised reference
(one numpy step at a time) with the same discrete-time algorithm.

Examples
--------
>>> draw_initial_states(3, 2, (-1.0, 1.0), seed=0).shape
(3, 2)
>>> np.array_equal(draw_initial_states(5, 2, 1.0, seed=0)[3],
...                draw_initial_states(9, 2, 1.0, seed=0)[3])  # independent of N and chunking
True
"""

from __future__ import annotations

import ast
import copy
import hashlib
import importlib.util
import inspect
import logging
import math
import numbers
import os
import sys
import tempfile
import time
import warnings
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from ddism_lab.dictionary import Dictionary
from ddism_lab.expressions import SCALAR_HELPERS
from ddism_lab.network import Network
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.recorders.base import SimChunk
from ddism_lab.util import to_plain as _plain

__all__ = [
    "CONTROLLERS",
    "ENGINES",
    "INTEGRATORS",
    "PERTURBATIONS",
    "PerturbationSettings",
    "ScenarioSettings",
    "SimConfigError",
    "SimResult",
    "SimSettings",
    "SimulationError",
    "clf_floor",
    "draw_initial_states",
    "ism_margin",
    "sigma_band",
    "simulate",
    "simulate_from_config",
    "transient_mismatch",
]

log = logging.getLogger("ddism_lab")

CONTROLLERS = ("ism", "iss_only")
ENGINES = ("numba", "numpy")
INTEGRATORS = ("euler", "rk4")
PERTURBATIONS = ("none", "plant", "sine", "random", "step")
_PERT_CODE = {name: code for code, name in enumerate(PERTURBATIONS)}
_AGGREGATES = ("V", "norm_x", "max_abs_x", "max_abs_sigma", "u_rms")


class SimConfigError(ValueError):
    """A simulation setting is wrong; the message names the key (``sim.<key>``) and the fix."""


class SimulationError(RuntimeError):
    """The simulation cannot run (e.g. a subsystem has no usable design)."""


# ============================================================================ validation helpers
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


# ============================================================================ settings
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
        if "figures" in cfg:
            kw["figures"] = _boolean(cfg["figures"], f"{key}.figures")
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


# ============================================================================ counter-based RNG
# splitmix64 finaliser on (key, index, component, counter): the value of subsystem i never
# depends on N, on chunking or on the order of evaluation (same code in numpy and the kernel).
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_SH30, _SH27, _SH31, _SH11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO_M53 = 1.1102230246251565e-16  # 2**-53
_MASK64 = (1 << 64) - 1


def _mix64_int(z: int) -> int:
    z &= _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


def _stream_key(seed: int, stream: str, *parts: int) -> np.uint64:
    """A 64-bit key from the root seed, a stream name and integers."""
    h = _mix64_int(int(seed) + 0x243F6A8885A308D3)
    for p in (zlib.crc32(stream.encode()), *parts):
        h = _mix64_int(h + 0x9E3779B97F4A7C15 * (int(p) + 1))
    return np.uint64(h)


def _mix64_np(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> _SH30)) * _M1
    z = (z ^ (z >> _SH27)) * _M2
    return z ^ (z >> _SH31)


def _uniform_np(key: np.uint64, i: Any, c: Any, q: Any) -> np.ndarray:
    """Uniform [0, 1) numbers for (index, component, counter) broadcast together."""
    with np.errstate(over="ignore"):
        one = np.uint64(1)
        h = _mix64_np(np.uint64(key) + _GOLD * (np.asarray(i).astype(np.uint64) + one))
        h = _mix64_np(h + _GOLD * (np.asarray(c).astype(np.uint64) + one))
        h = _mix64_np(h + _GOLD * (np.asarray(q).astype(np.uint64) + one))
    return (h >> _SH11).astype(np.float64) * _TWO_M53


_RNG_SOURCE = """
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_SH30, _SH27, _SH31, _SH11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)


@njit(cache=True, error_model="numpy")
def _mix64(z):
    z = (z ^ (z >> _SH30)) * _M1
    z = (z ^ (z >> _SH27)) * _M2
    return z ^ (z >> _SH31)


@njit(cache=True, error_model="numpy")
def _uniform(key, i, c, q):
    h = _mix64(key + _GOLD * np.uint64(i + 1))
    h = _mix64(h + _GOLD * np.uint64(c + 1))
    h = _mix64(h + _GOLD * np.uint64(q + 1))
    return float(h >> _SH11) * 1.1102230246251565e-16
"""

# sin/cos of |x| <= pi/4 inline: the kernels of fdlibm/musl (__sin, __cos; < 1 ulp, so within an
# ulp of libm), libm otherwise. On the paper's plant this saves the sincos call of cos(x1 x2) and
# sin(x1 x2) for every subsystem and step once |x1 x2| <= pi/4 (about 15% of a ring step). The
# inline log of fdlibm needs a division and was not faster than libm's; exp/log stay libm calls.
_FAST_TRIG_SOURCE = """
@njit(cache=True, error_model="numpy", inline="always")
def _fast_sin(x):
    if abs(x) <= 0.7853981633974483:
        z = x * x
        w = z * z
        r = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04
            + z * 2.75573137070700676789e-06) + z * w * (-2.50507602534068634195e-08
            + z * 1.58969099521155010221e-10)
        return x + z * x * (-1.66666666666666324348e-01 + z * r)
    return math.sin(x)


@njit(cache=True, error_model="numpy", inline="always")
def _fast_cos(x):
    if abs(x) <= 0.7853981633974483:
        z = x * x
        w = z * z
        r = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03
            + z * 2.48015872894767294178e-05)) + w * w * (-2.75573143513906633035e-07
            + z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11))
        hz = 0.5 * z
        w = 1.0 - hz
        return w + (((1.0 - w) - hz) + z * r)
    return math.cos(x)
"""


def draw_initial_states(
    n_subsystems: int, n_states: int, box: float | Sequence[float], *, seed: int, draw: int = 0
) -> np.ndarray:
    """Initial states uniform in a box, one independent stream per subsystem.

    Parameters
    ----------
    n_subsystems, n_states : int
        ``N`` and ``n``.
    box : float or (float, float)
        Half-width ``a`` (box ``[-a, a]``) or ``(lo, hi)``; the paper uses ``[-1, 1]``,
        ``[-5000, 5000]`` and ``[-5e5, 5e5]``.
    seed : int
        Root seed.
    draw : int
        Index of the draw (different draws are independent).

    Returns
    -------
    ndarray, shape (N, n)
        Entry ``(i, a)`` depends only on ``(seed, draw, i, a)``: not on ``N`` or on chunking.

    Examples
    --------
    >>> x0 = draw_initial_states(1000, 2, 5e5, seed=1)
    >>> bool(np.all(np.abs(x0) <= 5e5)), x0.shape
    (True, (1000, 2))
    """
    lo, hi = _box(box, "x0_box") if not isinstance(box, tuple) else box
    key = _stream_key(seed, "x0", draw)
    u = _uniform_np(key, np.arange(n_subsystems)[:, None], np.arange(n_states)[None, :], 0)
    return lo + (hi - lo) * u


# ============================================================================ code generation
def _math_call(node: ast.AST, names: tuple[str, ...], n_args: int) -> bool:
    """Whether ``node`` is ``math.<name>(...)`` with one of ``names`` and ``n_args`` arguments."""
    f = getattr(node, "func", None)
    return (
        isinstance(node, ast.Call)
        and isinstance(f, ast.Attribute)
        and isinstance(f.value, ast.Name)
        and f.value.id == "math"
        and f.attr in names
        and len(node.args) == n_args
    )


class _Square(ast.NodeTransformer):
    """Small integer powers as products: ``math.pow(a, 2.0)`` -> ``a * a`` (exact, like
    numpy's fast path), ``3.0`` -> ``a * a * a`` and ``4.0`` -> ``(a * a) * (a * a)`` (within
    an ulp or two of ``pow``, several times faster)."""

    def visit_Call(self, node: ast.Call) -> ast.AST:
        node = self.generic_visit(node)  # type: ignore[assignment]
        if (
            _math_call(node, ("pow",), 2)
            and isinstance(node.args[1], ast.Constant)
            and node.args[1].value in (2.0, 3.0, 4.0)
        ):
            a = node.args[0]

            def sq() -> ast.BinOp:
                return ast.BinOp(left=copy.deepcopy(a), op=ast.Mult(), right=copy.deepcopy(a))

            p = node.args[1].value
            if p == 2.0:
                return sq()
            if p == 3.0:
                return ast.BinOp(left=sq(), op=ast.Mult(), right=copy.deepcopy(a))
            return ast.BinOp(left=sq(), op=ast.Mult(), right=sq())
        return node


class _FastTrig(ast.NodeTransformer):
    """``math.sin``/``math.cos`` -> the inline ``_fast_sin``/``_fast_cos`` of the generated
    module (``_FAST_TRIG_SOURCE``: fdlibm's kernels for ``|x| <= pi/4``, libm beyond)."""

    def visit_Call(self, node: ast.Call) -> ast.AST:
        node = self.generic_visit(node)  # type: ignore[assignment]
        if _math_call(node, ("sin", "cos"), 1):
            return ast.Call(
                func=ast.Name(id=f"_fast_{node.func.attr}", ctx=ast.Load()),
                args=node.args,
                keywords=[],
            )
        return node


class _Hoist(ast.NodeTransformer):
    """Replace repeated sub-expressions by temporaries (common-subexpression elimination)."""

    def __init__(self, counts: dict[str, int], memo: dict[str, str], lines: list[str], prefix: str):
        self.counts, self.memo, self.lines, self.prefix = counts, memo, lines, prefix

    def _hoist(self, node: ast.AST) -> ast.AST:
        key = ast.dump(node)
        if key in self.memo:
            return ast.Name(id=self.memo[key], ctx=ast.Load())
        node = self.generic_visit(node)
        if self.counts.get(key, 0) >= 2:
            name = f"{self.prefix}{len(self.memo)}"
            self.lines.append(f"{name} = {ast.unparse(node)}")
            self.memo[key] = name
            return ast.Name(id=name, ctx=ast.Load())
        return node

    visit_Call = visit_BinOp = visit_UnaryOp = _hoist


def _cse(targets: Sequence[tuple[str, str]], prefix: str, *, fast_trig: bool = False) -> list[str]:
    """Straight-line code assigning each ``(name, math-source)`` with shared temporaries.

    ``fast_trig`` calls the generated module's inline ``_fast_sin``/``_fast_cos`` instead of
    ``math.sin``/``math.cos`` (see ``_FAST_TRIG_SOURCE``).

    Examples
    --------
    >>> for line in _cse([("a", "math.cos((x1 * x2))"), ("b", "(math.cos((x1 * x2)) + 1.0)")],
    ...                  "_c"):
    ...     print(line)
    _c0 = x1 * x2
    _c1 = math.cos(_c0)
    a = _c1
    b = _c1 + 1.0
    """
    trees = []
    for _, src in targets:
        tree = ast.parse(src, mode="eval").body
        tree = _Square().visit(tree)
        if fast_trig:
            tree = _FastTrig().visit(tree)
        trees.append(ast.fix_missing_locations(tree))
    counts: dict[str, int] = {}
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, ast.Call | ast.BinOp | ast.UnaryOp):
                k = ast.dump(node)
                counts[k] = counts.get(k, 0) + 1
    memo: dict[str, str] = {}
    lines: list[str] = []
    hoist = _Hoist(counts, memo, lines, prefix)
    outs = []
    for (name, _), tree in zip(targets, trees, strict=True):
        outs.append(f"{name} = {ast.unparse(hoist.visit(tree))}")
    return lines + outs


def _lin(coeffs: Sequence[float], names: Sequence[str]) -> str:
    """``sum c_k * name_k`` with literal coefficients, skipping zeros (``"0.0"`` if empty)."""
    terms = []
    for c, name in zip(coeffs, names, strict=True):
        if c == 0.0:
            continue
        if c == 1.0:
            terms.append(name)
        elif c == -1.0:
            terms.append(f"(-{name})")
        else:
            terms.append(f"{c!r} * {name}")
    return " + ".join(terms) if terms else "0.0"


@dataclass(frozen=True)
class _KernelSpec:
    """Everything the generated code depends on (its hash names the cached module)."""

    n: int
    m: int
    z: int
    f_src: tuple[str, ...]
    dict_src: tuple[str, ...]
    gamma_src: tuple[str, ...]
    gamma_mode: str  # "global" (x-free, once per step) | "local" (depends on x)
    B: tuple[tuple[float, ...], ...]
    pattern: tuple[tuple[float, ...], ...]

    @classmethod
    def build(cls, plant: PlantSpec, dictionary: Dictionary, pattern: np.ndarray) -> _KernelSpec:
        p = Plant(plant)
        f_src = tuple(e.to_source("math") for e in p._f)
        gam = p._gamma
        # x-free perturbations (the paper's 20 sin(100 t)) are evaluated once per step
        mode = "global" if all(e.free_variables <= {"t"} for e in gam) else "local"
        return cls(
            n=plant.n_states,
            m=plant.n_inputs,
            z=dictionary.n_features,
            f_src=f_src,
            dict_src=tuple(e.to_source("math") for e in dictionary.expressions),
            gamma_src=tuple(e.to_source("math") for e in gam),
            gamma_mode=mode,
            B=tuple(tuple(float(v) for v in row) for row in np.asarray(plant.B, float)),
            pattern=tuple(tuple(float(v) for v in row) for row in np.asarray(pattern, float)),
        )

    @property
    def layout(self) -> dict[str, int]:
        """Offsets of the packed per-subsystem parameter row ``PR[i]``."""
        n, m, z = self.n, self.m, self.z
        off = {"K": 0, "CF": m * z, "C": 2 * m * z}
        off["Theta"] = off["C"] + m * n
        off["L"] = off["Theta"] + 1
        return off


_KERNEL_VERSION = "6"


class _Emitter:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.level = 0

    def __call__(self, *lines: str) -> None:
        for line in lines:
            self.lines.append("    " * self.level + line if line else "")

    def indent(self) -> _Emitter:
        self.level += 1
        return self

    def dedent(self) -> None:
        self.level -= 1

    def __enter__(self) -> _Emitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.dedent()


def _gen_coupling(e: _Emitter, sp: _KernelSpec, src: str) -> None:
    n = sp.n
    e("if _a2a:")
    with e.indent():
        for a in range(n):
            e(f"_y{a} = _aw * (_S[{a}] - {src}[_i, {a}])")
    e("else:")
    with e.indent():
        for a in range(n):
            e(f"_y{a} = 0.0")
        e("for _e in range(_indptr[_i], _indptr[_i + 1]):")
        with e.indent():
            e("_j = _indices[_e]", "_w = _weights[_e]")
            for a in range(n):
                e(f"_y{a} += _w * {src}[_j, {a}]")
    # D_i w_i = pattern @ y_i (shared by the plant and the transient function)
    ys = [f"_y{b}" for b in range(n)]
    for a in range(n):
        e(f"_dw{a} = {_lin(sp.pattern[a], ys)}")


def _gen_gamma_local(e: _Emitter, sp: _KernelSpec, goff: str) -> None:
    """Per-subsystem perturbation ``_g{c}`` (``_gp{c}`` holds x-dependent plant values)."""
    m = sp.m
    e("if _pk == 1:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _gp{c}" if sp.gamma_mode == "local" else f"_g{c} = _gg[{goff} + {c}]")
    e("elif _pk == 2:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _ac * (_gg[{goff}] * _CPH[_i, {c}] + _gg[{goff} + 1] * _SPH[_i, {c}])")
    e("elif _pk == 3:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _G[_i, {c}]")
    e("elif _pk == 4:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _gg[{goff} + {c}]")
    e("else:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = 0.0")


def _gen_plant_block(e: _Emitter, sp: _KernelSpec, *, with_dict: bool, tag: str) -> None:
    """CSE'd plant drift ``_f{a}`` (+ dictionary ``_z{k}``) (+ local gamma ``_gp{c}``)."""
    n = sp.n
    targets = [(f"_f{a}", s) for a, s in enumerate(sp.f_src)]
    if with_dict:
        targets += [(f"_z{n + k}", s) for k, s in enumerate(sp.dict_src)]
    if sp.gamma_mode == "local":
        targets += [(f"_gp{c}", s) for c, s in enumerate(sp.gamma_src)]
    e(*_cse(targets, f"_t{tag}_", fast_trig=True))
    if with_dict:
        for a in range(n):
            e(f"_z{a} = x{a + 1}")


def _gen_derivative(e: _Emitter, sp: _KernelSpec) -> None:
    """``x' = f(x) + B (u + gamma) + D w`` (zero coefficients skipped, left to right)."""
    n, m = sp.n, sp.m
    ug = [f"(_u{c} + _g{c})" for c in range(m)]
    for a in range(n):
        parts = [f"_f{a}"]
        bterm = _lin(sp.B[a], ug)
        if bterm != "0.0":
            parts.append(bterm)
        if any(v != 0.0 for v in sp.pattern[a]):
            parts.append(f"_dw{a}")
        e(f"_d{a} = " + " + ".join(parts))


def _gen_controller(e: _Emitter, sp: _KernelSpec) -> None:
    """At a control instant: ``u* = K Z``, sigma, ``u^ISM`` and the ``zeta`` update."""
    n, m, z = sp.n, sp.m, sp.z
    lay = sp.layout
    zs = [f"_z{k}" for k in range(z)]
    for c in range(m):
        e(f"_u{c} = " + " + ".join(f"_PR[_i, {lay['K'] + c * z + k}] * {zs[k]}" for k in range(z)))
    e("if _ism:")
    with e.indent():
        _gen_sigma(e, sp)
        _gen_ism_law(e, sp)
        e("if _commit:")
        with e.indent():
            for c in range(m):
                # eq. transient_new: zeta' = -C (F Z(x) + D w)
                cf = " + ".join(f"_PR[_i, {lay['CF'] + c * z + k}] * {zs[k]}" for k in range(z))
                cd = " + ".join(f"_PR[_i, {lay['C'] + c * n + a}] * _dw{a}" for a in range(n))
                e(f"_Zeta[_i, {c}] = _Zeta[_i, {c}] - _h * (({cf}) + ({cd}))")
    e("if _commit:")
    with e.indent():
        for c in range(m):
            e(f"_U[_i, {c}] = _u{c}")


def _gen_sigma(e: _Emitter, sp: _KernelSpec) -> None:
    n, m = sp.n, sp.m
    lay = sp.layout
    for c in range(m):
        cx = " + ".join(f"_PR[_i, {lay['C'] + c * n + a}] * x{a + 1}" for a in range(n))
        e(f"_s{c} = {cx} + _Zeta[_i, {c}]")


def _gen_ism_law(e: _Emitter, sp: _KernelSpec) -> None:
    """eq. ISM_U: unit vector (sign for m = 1), optional boundary layer."""
    m = sp.m
    th = f"_PR[_i, {sp.layout['Theta']}]"
    if m == 1:
        e("if _phi == 0.0:")
        with e.indent():
            e(f"_u0 = _u0 - {th} * ((_s0 > 0.0) - (_s0 < 0.0))")
        e("else:")
        e.indent()
        e("_den = abs(_s0)")
    else:
        e("_den = math.sqrt(" + " + ".join(f"_s{c} * _s{c}" for c in range(m)) + ")")
    e("if _den < _phi:", "    _den = _phi")
    e("if _den > 0.0:")
    with e.indent():
        for c in range(m):
            e(f"_u{c} = _u{c} - {th} * (_s{c} / _den)")
    if m == 1:
        e.dedent()


def _gen_stage1(e: _Emitter, sp: _KernelSpec, *, rk4: bool) -> None:
    """First pass of a step: control, records, reductions and (Euler) the update."""
    n, m = sp.n, sp.m
    e("for _c in prange(_nch):")
    with e.indent():
        e("_lo = _c * _chunk", "_hi = min(_N, _lo + _chunk)")
        e("_pms = 0.0", "_pu2 = 0.0", "_px2 = 0.0", "_pv = 0.0", "_pmx = 0.0", "_pmg = 0.0")
        e("for _i in range(_lo, _hi):")
        with e.indent():
            _gen_coupling(e, sp, "_X")
            for a in range(n):
                e(f"x{a + 1} = _X[_i, {a}]")
            e("t = _t")
            for c in range(m):
                e(f"_s{c} = 0.0")
            e("if _is_ctrl:")
            with e.indent():
                _gen_plant_block(e, sp, with_dict=True, tag="c")
                _gen_controller(e, sp)
            e("else:")
            with e.indent():
                _gen_plant_block(e, sp, with_dict=False, tag="h")
                for c in range(m):
                    e(f"_u{c} = _U[_i, {c}]")
                e("if _ism:")
                with e.indent():
                    _gen_sigma(e, sp)
            _gen_gamma_local(e, sp, "0")
            _gen_derivative(e, sp)
            e("if _commit:")
            with e.indent():
                for a in range(n):
                    if rk4:
                        e(f"_Acc[_i, {a}] = _d{a}", f"_XA[_i, {a}] = x{a + 1} + _hdt * _d{a}")
                    else:
                        e(f"_Xn[_i, {a}] = x{a + 1} + _dt * _d{a}")
            # reductions (every step) -------------------------------------------------
            e("_pms = max(_pms, " + " + ".join(f"_s{c} * _s{c}" for c in range(m)) + ")")
            e("_pu2 += " + " + ".join(f"_u{c} * _u{c}" for c in range(m)))
            e("if _need_x2:")
            with e.indent():
                e("_px2 += " + " + ".join(f"x{a + 1} * x{a + 1}" for a in range(n)))
            e("if _is_rec:")
            with e.indent():
                e("_pmg = max(_pmg, " + " + ".join(f"_g{c} * _g{c}" for c in range(m)) + ")")
                terms = []
                for a in range(n):
                    for b in range(n):
                        terms.append(f"_P[_i, {a * n + b}] * x{a + 1} * x{b + 1}")
                e("_pv += " + " + ".join(terms))
                for a in range(n):
                    e(f"_q = abs(x{a + 1})", "if _q > _pmx:", "    _pmx = _q")
                e("_slot = _rep_slot[_i]")
                e("if _slot >= 0:")
                with e.indent():
                    for a in range(n):
                        e(f"_rec_x[_r, _slot, {a}] = x{a + 1}")
                    for c in range(m):
                        e(f"_rec_sig[_r, _slot, {c}] = _s{c}", f"_rec_u[_r, _slot, {c}] = _u{c}")
        e(
            "_part[_c, 0] = _pms",
            "_part[_c, 1] = _pu2",
            "_part[_c, 2] = _px2",
            "_part[_c, 3] = _pv",
            "_part[_c, 4] = _pmx",
            "_part[_c, 5] = _pmg",
        )


def _gen_stage(e: _Emitter, sp: _KernelSpec, src: str, tvar: str, goff: str, write: str) -> None:
    """RK4 stages 2-4 (plant only, held input)."""
    n, m = sp.n, sp.m
    e("for _c in prange(_nch):")
    with e.indent():
        e("_lo = _c * _chunk", "_hi = min(_N, _lo + _chunk)")
        e("for _i in range(_lo, _hi):")
        with e.indent():
            _gen_coupling(e, sp, src)
            for a in range(n):
                e(f"x{a + 1} = {src}[_i, {a}]")
            e(f"t = {tvar}")
            _gen_plant_block(e, sp, with_dict=False, tag="s")
            for c in range(m):
                e(f"_u{c} = _U[_i, {c}]")
            _gen_gamma_local(e, sp, goff)
            _gen_derivative(e, sp)
            for a in range(n):
                e(f"_x0{a} = _X[_i, {a}]")
            for line in write.splitlines():
                for a in range(n):
                    e(line.replace("{a}", str(a)))


def _gen_globals(e: _Emitter, sp: _KernelSpec, src: str, tvar: str, goff: str) -> None:
    """Per-stage quantities shared by all subsystems: all-to-all sums, global gamma."""
    n = sp.n
    e("if _a2a:")
    with e.indent():
        for a in range(n):
            e(f"_S[{a}] = 0.0")
        e("for _i in range(_N):")
        with e.indent():
            for a in range(n):
                e(f"_S[{a}] += {src}[_i, {a}]")
    e(f"t = {tvar}")
    _gen_globals_gamma_only(e, sp, "t", goff)


def _gen_kernel(e: _Emitter, sp: _KernelSpec, name: str, *, rk4: bool) -> None:
    m = sp.m
    e(
        f"def {name}(_X0, _Xn0, _XA, _XB, _Acc, _Zeta, _U, _G, _CPH, _SPH, _PR, _P, _indptr,",
        "        _indices, _weights, _rep_slot, _gid, _rec_x, _rec_sig, _rec_u, _rec_agg, _rec_step,",
        "        _acc, _part, _S, _gg, _ip, _fp, _key):",
    )
    with e.indent():
        e('"""Advance the network by _ip[1] steps (generated; see ddism_lab.simulate)."""')
        e(
            "_step0 = _ip[0]",
            "_n_steps = _ip[1]",
            "_n_iter = _ip[1] + _ip[2]",
            "_k_final = _ip[3]",
            "_ce = _ip[4]",
            "_dec = _ip[5]",
            "_ism = _ip[6] != 0",
            "_a2a = _ip[7] != 0",
            "_pk = _ip[8]",
            "_hold = _ip[9]",
            "_first_sig = _ip[10]",
            "_tail = _ip[11]",
            "_chunk = _ip[12]",
            "_N = _X0.shape[0]",
            "_nch = (_N + _chunk - 1) // _chunk",
            "_dt = _fp[0]",
            "_h = _fp[1]",
            "_phi = _fp[2]",
            "_ac = _fp[3]",
            "_om = _fp[4]",
            "_tstep = _fp[5]",
            "_aw = _fp[6]",
            "_hdt = 0.5 * _dt",
            "_dt6 = _dt / 6.0",
            "_X = _X0",
            "_Xn = _Xn0",
            "_swapped = False",
            "_r = 0",
        )
        e("for _s_ in range(_n_iter):")
        with e.indent():
            e(
                "_k = _step0 + _s_",
                "_commit = _s_ < _n_steps",
                "_t = _k * _dt",
                "_is_ctrl = (_k % _ce) == 0",
                "_is_rec = ((_k % _dec) == 0) or (_k == _k_final)",
                "if not _commit and not _is_rec:",
                "    break",
                "_need_x2 = _is_rec or _k >= _tail",
                "if _pk == 3 and ((_k % _hold) == 0 or _s_ == 0):",
                "    _qh = _k // _hold",
                "    for _i in range(_N):",
            )
            for c in range(m):
                e(
                    f"        _G[_i, {c}] = _ac * (2.0 * _uniform(_key[0], _gid[_i], {c}, _qh) - 1.0)"
                )
            _gen_globals(e, sp, "_X", "_t", "0")
            if rk4:
                e("if _commit:")
                with e.indent():
                    e("t = _t + _hdt")
                    _gen_globals_gamma_only(e, sp, "_t + _hdt", str(max(m, 2)))
                    e("t = _t + _dt")
                    _gen_globals_gamma_only(e, sp, "_t + _dt", str(2 * max(m, 2)))
            _gen_stage1(e, sp, rk4=rk4)
            e(
                "_ms = 0.0",
                "_su = 0.0",
                "_sx = 0.0",
                "_sv = 0.0",
                "_mx = 0.0",
                "_mg = 0.0",
                "for _c in range(_nch):",
                "    _su += _part[_c, 1]",
                "    _sx += _part[_c, 2]",
                "    _sv += _part[_c, 3]",
                "    if _part[_c, 0] > _ms:",
                "        _ms = _part[_c, 0]",
                "    if _part[_c, 4] > _mx:",
                "        _mx = _part[_c, 4]",
                "    if _part[_c, 5] > _mg:",
                "        _mg = _part[_c, 5]",
                "if _ms > _acc[1]:",
                "    _acc[1] = _ms",
                "if _k >= _first_sig and _ms > _acc[0]:",
                "    _acc[0] = _ms",
                "if _mg > _acc[5]:",
                "    _acc[5] = _mg",
                "if _k >= _tail:",
                "    _acc[3] += _sx",
                "    _acc[4] += 1.0",
                "if _is_rec:",
                "    _rec_step[_r] = _k",
                "    _rec_agg[_r, 0] = _sv",
                "    _rec_agg[_r, 1] = math.sqrt(_sx)",
                "    _rec_agg[_r, 2] = _mx",
                "    _rec_agg[_r, 3] = math.sqrt(_ms)",
                "    _rec_agg[_r, 4] = math.sqrt(_su / _N)",
                "    _r += 1",
                "if not _commit:",
                "    break",
                "_acc[2] += _su",
            )
            if rk4:
                g1, g2 = str(max(m, 2)), str(2 * max(m, 2))
                _gen_globals_sums(e, sp, "_XA")
                _gen_stage(
                    e,
                    sp,
                    "_XA",
                    "_t + _hdt",
                    g1,
                    "_Acc[_i, {a}] += 2.0 * _d{a}\n_XB[_i, {a}] = _x0{a} + _hdt * _d{a}",
                )
                _gen_globals_sums(e, sp, "_XB")
                _gen_stage(
                    e,
                    sp,
                    "_XB",
                    "_t + _hdt",
                    g1,
                    "_Acc[_i, {a}] += 2.0 * _d{a}\n_XA[_i, {a}] = _x0{a} + _dt * _d{a}",
                )
                _gen_globals_sums(e, sp, "_XA")
                _gen_stage(
                    e,
                    sp,
                    "_XA",
                    "_t + _dt",
                    g2,
                    "_Xn[_i, {a}] = _x0{a} + _dt6 * (_Acc[_i, {a}] + _d{a})",
                )
            e("_X, _Xn = _Xn, _X", "_swapped = not _swapped")
        e("if _swapped:")
        with e.indent():
            e("_X0[:, :] = _X[:, :]")
        e("return _r")


def _gen_globals_gamma_only(e: _Emitter, sp: _KernelSpec, tvar: str, goff: str) -> None:
    m = sp.m
    if sp.gamma_mode == "global":
        e("if _pk == 1:")
        with e.indent():
            e(*_cse([(f"_gg[{goff} + {c}]", s) for c, s in enumerate(sp.gamma_src)], "_tg_"))
    e("if _pk == 2:")
    with e.indent():
        e(f"_gg[{goff}] = math.sin(_om * ({tvar}))", f"_gg[{goff} + 1] = math.cos(_om * ({tvar}))")
    e("elif _pk == 4:")
    with e.indent():
        for c in range(m):
            e(f"_gg[{goff} + {c}] = _ac if ({tvar}) >= _tstep else 0.0")


def _gen_globals_sums(e: _Emitter, sp: _KernelSpec, src: str) -> None:
    e("if _a2a:")
    with e.indent():
        for a in range(sp.n):
            e(f"_S[{a}] = 0.0")
        e("for _i in range(_N):")
        with e.indent():
            for a in range(sp.n):
                e(f"_S[{a}] += {src}[_i, {a}]")


def _helpers_source() -> str:
    parts = []
    for name, fn in SCALAR_HELPERS.items():
        src = inspect.getsource(fn)
        parts.append('@njit(cache=True, error_model="numpy")\n' + src)
        assert src.startswith(f"def {name}(")
    return "\n\n".join(parts)


def _generate_module_source(sp: _KernelSpec) -> str:
    """Source of the generated kernel module for ``sp``."""
    e = _Emitter()
    e(
        f'"""Generated by ddism_lab.simulate (kernel version {_KERNEL_VERSION}); do not edit.',
        "",
        f"plant f: {list(sp.f_src)}",
        f"dictionary terms: {list(sp.dict_src)}",
        f"gamma ({sp.gamma_mode}): {list(sp.gamma_src)}",
        '"""',
        "import math",
        "",
        "import numpy as np",
        "from numba import njit, prange",
        "",
    )
    e(*_RNG_SOURCE.splitlines())
    e(*_FAST_TRIG_SOURCE.splitlines())
    e("", *_helpers_source().splitlines(), "")
    for name, rk4 in (("advance_euler", False), ("advance_rk4", True)):
        for suffix in ("", "_par"):
            _gen_kernel(e, sp, f"_{name}{suffix}_py", rk4=rk4)
            e("")
    for name in ("advance_euler", "advance_rk4"):
        e(f'{name} = njit(cache=True, error_model="numpy")(_{name}_py)')
        e(f'{name}_par = njit(cache=True, error_model="numpy", parallel=True)(_{name}_par_py)')
    return "\n".join(e.lines) + "\n"


_MODULES: dict[str, ModuleType] = {}


def _kernel_cache_dir() -> Path:
    base = os.environ.get("DDISM_LAB_KERNEL_CACHE")
    path = Path(base) if base else Path.home() / ".cache" / "ddism_lab" / "kernels"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError:
        path = Path(tempfile.gettempdir()) / "ddism_lab_kernels"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _load_kernel_module(sp: _KernelSpec) -> ModuleType:
    """Generate (once), write and import the kernel module of ``sp`` (cached per process)."""
    source = _generate_module_source(sp)
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    hit = _MODULES.get(digest)
    if hit is not None:
        return hit
    path = _kernel_cache_dir() / f"ddism_kernel_{digest}.py"
    if not path.exists() or path.read_text() != source:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        os.replace(tmp, path)
    name = f"ddism_lab_kernel_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _MODULES[digest] = module
    return module


# ============================================================================ preparation
@dataclass
class _Context:
    """Per-(network, design) arrays shared by both engines."""

    network: Network
    plant: Plant
    N: int
    n: int
    m: int
    z: int
    K: np.ndarray
    CF: np.ndarray
    C: np.ndarray
    Theta: np.ndarray
    P: np.ndarray
    PR: np.ndarray
    B: np.ndarray
    pattern: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    a2a: bool
    a2a_weight: float
    order: np.ndarray  # storage row r holds subsystem order[r]


def _design_arrays(network: Network, block: Any, controller: str) -> dict[str, np.ndarray]:
    """Order the block by subsystem index and check that every subsystem can be simulated."""
    N = network.n_subsystems
    index = np.asarray(block.index, dtype=np.int64)
    if index.shape != (N,) or not np.array_equal(np.sort(index), np.arange(N)):
        raise SimulationError(
            f"the design block covers {index.size} subsystem(s) but the network has N={N}: "
            "simulate the block returned by the design of this network"
        )
    order = np.argsort(index, kind="stable")
    out = {
        "K": np.asarray(block.K, float)[order],
        "F": np.asarray(block.F, float)[order],
        "C": np.asarray(block.C, float)[order],
        "P": np.asarray(block.P, float)[order],
        "B_hat": np.asarray(block.B_hat, float)[order],
        "Theta": np.asarray(block.scalars["Theta"], float)[order],
    }
    need = ["K", "P"] + (["F", "C", "Theta"] if controller == "ism" else [])
    bad = np.zeros(N, bool)
    for name in need:
        a = out[name]
        bad |= ~np.isfinite(a.reshape(N, -1)).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"{int(bad.sum())} of {N} subsystem(s) have no usable design (NaN in "
            f"{'/'.join(need)}; first: subsystem {first}); the network can only be simulated "
            "when every subsystem is designed (see the design status in metrics.json)"
        )
    return out


def _locality_order(net: Any) -> np.ndarray | None:
    """A storage order of the subsystems with neighbours close together, or None.

    Depth-first preorder of the (undirected) interconnection, kept when it at least halves the
    mean index distance over the edges (e.g. the binary tree, whose breadth-first indices put
    a parent N/4 rows away from its children on average). Only the storage order changes:
    every subsystem sums its senders in the original order, so trajectories are bitwise the
    same; only the order of the network-wide sums (aggregates) differs.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, depth_first_order

    N = net.n_subsystems
    if net.kind != "sparse" or N < 1024 or net.indices.size == 0:
        return None
    rows = np.repeat(np.arange(N), np.diff(net.indptr))
    cols = np.asarray(net.indices)
    base = float(np.abs(rows - cols).mean())
    G = csr_matrix((np.ones(rows.size), (rows, cols)), shape=(N, N))
    G = G + G.T
    n_comp, labels = connected_components(G, directed=False)
    if n_comp > 64:
        return None
    parts = []
    for c in range(n_comp):
        start = int(np.flatnonzero(labels == c)[0])
        parts.append(depth_first_order(G, start, directed=False, return_predecessors=False))
    order = np.concatenate(parts).astype(np.int64)
    pos = np.empty(N, np.int64)
    pos[order] = np.arange(N)
    if float(np.abs(pos[rows] - pos[cols]).mean()) > 0.5 * base:
        return None
    return order


def _build_context(
    network: Network, block: Any, controller: str, *, reorder: bool = False
) -> _Context:
    arr = _design_arrays(network, block, controller)
    N, n = network.n_subsystems, network.n_states
    m = network.plant.n_inputs
    z = network.dictionary.n_features
    if arr["K"].shape != (N, m, z):
        raise SimulationError(
            f"block.K has shape {arr['K'].shape} but the network needs (N, m, z) = ({N}, {m}, {z})"
        )
    pattern = np.asarray(network.pattern, float)
    F = np.nan_to_num(arr["F"]) if controller != "ism" else arr["F"]
    C = np.nan_to_num(arr["C"]) if controller != "ism" else arr["C"]
    Theta = np.nan_to_num(arr["Theta"]) if controller != "ism" else arr["Theta"]
    CF = np.einsum("imn,inz->imz", C, F)  # C_i F_i of eq. transient_new
    PR = np.concatenate(
        [arr["K"].reshape(N, -1), CF.reshape(N, -1), C.reshape(N, -1), Theta[:, None]],
        axis=1,
    )  # fmt: skip
    net = network.interconnection
    a2a = net.kind == "all_to_all"
    if a2a:
        indptr = np.zeros(N + 1, np.int64)
        indices = np.zeros(1, np.int64)
        weights = np.zeros(1)
        weight = float(net.weight) if N > 1 else 0.0
    else:
        # writable copies: numba compiles read-only arrays (the topology's views) separately
        indptr = np.array(net.indptr, np.int64)
        indices = np.array(net.indices, np.int64)
        weights = np.array(net.weights, np.float64)
        weight = 0.0
    order = _locality_order(net) if reorder else None
    if order is None:
        order = np.arange(N, dtype=np.int64)
    else:
        inv = np.empty(N, np.int64)
        inv[order] = np.arange(N)
        deg = np.diff(indptr)[order]
        new_ptr = np.concatenate([[0], np.cumsum(deg)]).astype(np.int64)
        src = np.repeat(indptr[order], deg) + (
            np.arange(new_ptr[-1]) - np.repeat(new_ptr[:-1], deg)
        )
        indptr, indices, weights = new_ptr, inv[indices[src]], weights[src].copy()
        arr = {k: v[order] for k, v in arr.items()}
        F, C, Theta, CF, PR = F[order], C[order], Theta[order], CF[order], PR[order]
    return _Context(
        network=network,
        plant=Plant(network.plant),
        N=N,
        n=n,
        m=m,
        z=z,
        K=np.ascontiguousarray(arr["K"]),
        CF=np.ascontiguousarray(CF),
        C=np.ascontiguousarray(C),
        Theta=np.ascontiguousarray(Theta),
        P=np.ascontiguousarray(arr["P"].reshape(N, n * n)),
        PR=np.ascontiguousarray(PR),
        B=np.asarray(network.plant.B, float),
        pattern=pattern,
        indptr=indptr,
        indices=indices,
        weights=weights,
        a2a=a2a,
        a2a_weight=weight,
        order=order,
    )


def sigma_band(network: Network, block: Any, *, control_period: float) -> np.ndarray:
    """Quasi-sliding band ``eps_i = h |C_i B_i| (Theta_i + Gamma_i)`` per subsystem.

    One held controller sample of length ``h`` changes ``sigma_i`` by ``h C_i B_i (u^ISM +
    gamma_i)`` with ``|u^ISM| = Theta_i`` (eq. ``ISM_U``) and ``|gamma_i| <= Gamma_i`` (eq.
    ``Gamma``), so in the sampled sliding mode ``|sigma_i| <= eps_i`` from the first step on.
    ``B_i`` is the data-based estimate of eq. ``lemma_B``.

    Returns
    -------
    ndarray, shape (N,)
    """
    arr = _design_arrays(network, block, "ism")
    return sigma_band_of(
        arr["C"], arr["B_hat"], arr["Theta"], network.plant.gamma_bound, control_period
    )


def sigma_band_of(
    C: np.ndarray, B_hat: np.ndarray, Theta: np.ndarray, gamma_bound: float, control_period: float
) -> np.ndarray:
    """:func:`sigma_band` from the design's arrays: ``h |C_i B_i| (Theta_i + Gamma_i)``.

    ``C`` (N, m, n), ``B_hat`` (N, n, m), ``Theta`` (N,); used by the recorders, which hold the
    design table but not the network.

    Examples
    --------
    >>> eps = sigma_band_of(np.ones((1, 1, 2)), np.full((1, 2, 1), 0.5), np.array([20.1]), 20.0, 1e-4)
    >>> round(float(eps[0]), 6)
    0.00401
    """
    CB = np.einsum("imn,ink->imk", np.asarray(C, float), np.asarray(B_hat, float))
    norm = np.linalg.norm(CB, 2, axis=(1, 2))
    return control_period * norm * (np.asarray(Theta, float) + gamma_bound)


def _l1_gain(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Upper bound of ``int_0^inf |e^{A s} M|_F ds`` per subsystem (inf if not Hurwitz).

    With ``A = V diag(lambda) V^-1`` and ``W = V^-1 M``, ``|e^{A s} M| <= sum_k |v_k| |w_k|
    e^{Re(lambda_k) s}``, so the integral is at most ``sum_k |v_k| |w_k| / -Re(lambda_k)``
    (within a few tens of percent of the exact value for the paper's well-damped loops).
    Where the eigenbasis is ill-conditioned (near-defective ``A``) the integral is evaluated
    by propagating the matrix exponential on a grid instead.
    """
    from scipy.linalg import expm

    N = A.shape[0]
    gains = np.full(N, np.inf)
    finite = np.isfinite(A).reshape(N, -1).all(axis=1) & np.isfinite(M).reshape(N, -1).all(axis=1)
    lam = np.full((N, A.shape[1]), np.nan, complex)
    V = np.full(A.shape, np.nan, complex)
    if finite.any():
        lam[finite], V[finite] = np.linalg.eig(A[finite])
    with np.errstate(invalid="ignore"):
        good = finite & (lam.real.max(axis=1) < 0)
    cond = np.full(N, np.inf)
    if good.any():
        cond[good] = np.linalg.cond(V[good])
    modal = np.flatnonzero(good & (cond < 1e6))
    if modal.size:
        W = np.linalg.solve(V[modal], M[modal].astype(complex))  # (b, n, m)
        vn = np.linalg.norm(V[modal], axis=1)  # |v_k|, (b, n)
        wn = np.linalg.norm(W, axis=2)  # |w_k|, (b, n)
        gains[modal] = np.sum(vn * wn / -lam[modal].real, axis=1)
    for i in np.flatnonzero(good & (cond >= 1e6)):
        slow, fast = float(-lam[i].real.max()), float(np.abs(lam[i]).max())
        horizon = 40.0 / slow
        steps = int(min(200000, max(400, np.ceil(horizon * fast * 20))))
        ds = horizon / steps
        Phi = expm(A[i] * ds)
        Mk = M[i].copy()
        total = 0.5 * float(np.linalg.norm(Mk))
        for _ in range(steps):
            Mk = Phi @ Mk
            total += float(np.linalg.norm(Mk))
        gains[i] = (total - 0.5 * float(np.linalg.norm(Mk))) * ds
    return gains


def clf_floor(
    network: Network,
    block: Any,
    *,
    controller: str,
    control_period: float,
    factor: float = 2.0,
) -> float:
    """The floor ``V_floor`` of the CLF test (see the module docstring).

    ``V_floor = factor * sum_i lambda_max(P_i) r_i^2`` with the ultimate bound ``r_i`` of
    ``|x_i|``: with the ISM ``r_i = (|E_i| + g_i) eps_i`` (``eps_i`` from :func:`sigma_band`,
    ``E_i = B_i (C_i B_i)^-1``, ``g_i`` the L1 gain of ``e^{A_i s} A_i E_i``); without it
    ``r_i = Gamma_i int |e^{A_i s} B_i| ds``. ``A_i = F_i[:, :n]`` is the data-based closed
    loop at the origin (eq. ``lemma_closed``). Returns ``inf`` when an ``A_i`` is not Hurwitz.
    With the ISM the floor scales like ``(h (Theta + Gamma))^2``: halving the sampling period
    quarters it.
    """
    arr = _design_arrays(network, block, "ism" if controller == "ism" else "iss_only")
    n = network.n_states
    A = arr["F"][:, :, :n]
    if not np.isfinite(A).all():
        return float("inf")
    B = arr["B_hat"]
    lam_P = np.linalg.eigvalsh(arr["P"])[:, -1]
    gamma = float(network.plant.gamma_bound)
    if controller == "ism":
        CB = np.einsum("imn,ink->imk", arr["C"], B)
        E = B @ np.linalg.inv(CB)
        eps = sigma_band(network, block, control_period=control_period)
        g = _l1_gain(A, A @ E)
        r = (np.linalg.norm(E, 2, axis=(1, 2)) + g) * eps
    else:
        if not np.isfinite(B).all():
            return float("inf")
        r = gamma * _l1_gain(A, B)
    return float(factor * np.sum(lam_P * r**2))


def transient_mismatch(network: Network, block: Any, X: np.ndarray) -> np.ndarray:
    """``|C_i (f_i(x_i) + B_i K_i Z_i(x_i) - F_i Z_i(x_i))|`` per subsystem at states ``X``.

    The sliding-variable dynamics are ``sigma_i' = C_i B_i (u^ISM + gamma_i) + delta_i`` with
    this ``delta_i``: zero when the data-based closed loop of eq. ``lemma_closed`` equals the true
    closed loop (Lemma 1's ``I = Delta G`` exactly). Lemma 3's reachability argument holds
    while ``|delta_i|`` stays below the margin ``eta_i`` (:func:`ism_margin`); residuals of
    ``Delta G = I`` are multiplied by ``Z(x)`` (e.g. ``x1**2 = 2.5e11`` at ``|x| = 5e5``).
    Uses the true plant: a diagnostic of the simulation, unavailable to the designer.

    Returns
    -------
    ndarray, shape (N,)
    """
    arr = _design_arrays(network, block, "ism")
    X = np.asarray(X, float)
    plant = Plant(network.plant)
    Z = network.dictionary.transform(X)
    u = np.einsum("imz,iz->im", arr["K"], Z)
    true = plant.f(X) + u @ plant.B.T
    d = np.einsum("imn,in->im", arr["C"], true - np.einsum("inz,iz->in", arr["F"], Z))
    return np.linalg.norm(d, axis=1)


def ism_margin(network: Network, block: Any) -> np.ndarray:
    """``eta_i = Theta_i lambda_min(sym C_i B_i) - Gamma_i |C_i B_i|`` (proof of Lemma 3).

    With ``B_i`` the data-based estimate of eq. ``lemma_B``; 0.1 for the paper's numbers.
    """
    from ddism_lab.design.ism import ism_margin_batch

    arr = _design_arrays(network, block, "ism")
    CB = np.einsum("imn,ink->imk", arr["C"], arr["B_hat"])
    return ism_margin_batch(CB, arr["Theta"], np.full(len(CB), network.plant.gamma_bound))


# ============================================================================ engines
_ACC = 6  # max sigma^2 after first sample, max sigma^2, sum |u|^2, tail sum |x|^2, count, max g^2


@dataclass
class _State:
    X: np.ndarray
    Xn: np.ndarray
    XA: np.ndarray
    XB: np.ndarray
    Acc: np.ndarray
    Zeta: np.ndarray
    U: np.ndarray
    G: np.ndarray
    CPH: np.ndarray
    SPH: np.ndarray
    S: np.ndarray
    gg: np.ndarray
    part: np.ndarray
    acc: np.ndarray
    key: np.ndarray


@dataclass
class _Records:
    x: np.ndarray
    sigma: np.ndarray
    u: np.ndarray
    agg: np.ndarray
    step: np.ndarray


class _NumbaEngine:
    def __init__(self, ctx: _Context, sp: _KernelSpec, integrator: str, threads: int) -> None:
        self.ctx = ctx
        module = _load_kernel_module(sp)
        name = "advance_euler" if integrator == "euler" else "advance_rk4"
        if threads > 1:
            import numba

            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            name += "_par"
        self.fn = getattr(module, name)
        self.compile_s = 0.0

    def warm_up(self, st: _State, ip: np.ndarray, fp: np.ndarray, rec: _Records, rep: Any) -> None:
        """Compile (or load from the on-disk cache) before timing: a call with no steps."""
        t0 = time.perf_counter()
        ip0 = ip.copy()
        ip0[1] = ip0[2] = 0
        self.advance(st, ip0, fp, rec, rep)
        self.compile_s = time.perf_counter() - t0

    def advance(self, st: _State, ip: np.ndarray, fp: np.ndarray, rec: _Records, rep: Any) -> int:
        c = self.ctx
        return int(
            self.fn(
                st.X, st.Xn, st.XA, st.XB, st.Acc, st.Zeta, st.U, st.G, st.CPH, st.SPH, c.PR,
                c.P, c.indptr, c.indices, c.weights, rep, c.order, rec.x, rec.sigma, rec.u, rec.agg,
                rec.step, st.acc, st.part, st.S, st.gg, ip, fp, st.key,
            )
        )  # fmt: skip


def _dot_seq(M: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``M[i] @ V[i]`` summed left to right over the last axis (the generated code's order,
    so that both engines round alike; e.g. ``sigma(0) = C x(0) + zeta(0)`` is exactly 0)."""
    out = M[:, :, 0] * V[:, None, 0]
    for k in range(1, M.shape[2]):
        out = out + M[:, :, k] * V[:, None, k]
    return out


class _NumpyEngine:
    """Plain vectorised reference: one numpy step at a time, same discrete-time algorithm."""

    def __init__(self, ctx: _Context, sp: _KernelSpec, integrator: str) -> None:
        self.ctx, self.sp, self.rk4 = ctx, sp, integrator == "rk4"
        self.dictionary = ctx.network.dictionary

    def _gamma(self, st: _State, X: np.ndarray, t: float, pk: int, fp: np.ndarray) -> np.ndarray:
        ac, om, tstep = fp[3], fp[4], fp[5]
        N, m = X.shape[0], self.ctx.m
        if pk == 1:
            return self.ctx.plant.gamma(X, t)
        if pk == 2:
            return ac * (math.sin(om * t) * st.CPH + math.cos(om * t) * st.SPH)
        if pk == 3:
            return st.G.copy()
        if pk == 4:
            return np.full((N, m), ac if t >= tstep else 0.0)
        return np.zeros((N, m))

    def _dw(self, Y: np.ndarray) -> np.ndarray:
        """``D_i w_i = pattern @ y_i``, nonzero terms added left to right."""
        c = self.ctx
        dw = np.zeros_like(Y)
        for a in range(c.n):
            terms = [c.pattern[a, b] * Y[:, b] for b in range(c.n) if c.pattern[a, b] != 0.0]
            if terms:
                acc = terms[0]
                for t in terms[1:]:
                    acc = acc + t
                dw[:, a] = acc
        return dw

    def _deriv(self, X: np.ndarray, DW: np.ndarray, u: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``f(x) + B (u + gamma) + D w``, nonzero terms added left to right."""
        c = self.ctx
        d = c.plant.f(X)
        ug = u + g
        for a in range(c.n):
            for k in range(c.m):
                if c.B[a, k] != 0.0:
                    d[:, a] = d[:, a] + c.B[a, k] * ug[:, k]
            if np.any(c.pattern[a] != 0.0):
                d[:, a] = d[:, a] + DW[:, a]
        return d

    def advance(self, st: _State, ip: np.ndarray, fp: np.ndarray, rec: _Records, rep: Any) -> int:
        c = self.ctx
        step0, n_steps, recf, k_final, ce, dec, ism, _, pk, hold, first_sig, tail = (
            int(v) for v in ip[:12]
        )
        dt, h, phi = float(fp[0]), float(fp[1]), float(fp[2])
        N, m = c.N, c.m
        net = c.network.interconnection
        rep_rows, rep_slots = rep
        r = 0
        X = st.X
        for s in range(n_steps + recf):
            k = step0 + s
            commit = s < n_steps
            t = k * dt
            is_ctrl = k % ce == 0
            is_rec = k % dec == 0 or k == k_final
            if not commit and not is_rec:
                break
            if pk == 3 and (k % hold == 0 or s == 0):
                q = k // hold
                u01 = _uniform_np(st.key[0], np.arange(N)[:, None], np.arange(m)[None, :], q)
                st.G[:] = fp[3] * (2.0 * u01 - 1.0)
            DW = self._dw(net.apply(X))
            sig = np.zeros((N, m))
            if is_ctrl:
                Zf = self.dictionary.transform(X)
                u = _dot_seq(c.K, Zf)
                if ism:
                    sig = _dot_seq(c.C, X) + st.Zeta
                    u = u - self._ism_law(sig, phi)
                    if commit:
                        zd = _dot_seq(c.CF, Zf) + _dot_seq(c.C, DW)  # eq. transient_new
                        st.Zeta[:] = st.Zeta - h * zd
                if commit:
                    st.U[:] = u
            else:
                u = st.U.copy()
                if ism:
                    sig = _dot_seq(c.C, X) + st.Zeta
            g = self._gamma(st, X, t, pk, fp)
            d1 = self._deriv(X, DW, u, g)
            # reductions of this step
            s2 = (sig * sig).sum(axis=1)
            ms = float(s2.max())
            su = float((u * u).sum())
            sx = float((X * X).sum())
            st.acc[1] = max(st.acc[1], ms)
            if k >= first_sig:
                st.acc[0] = max(st.acc[0], ms)
            if is_rec:
                st.acc[5] = max(st.acc[5], float((g * g).sum(axis=1).max()))
            if k >= tail:
                st.acc[3] += sx
                st.acc[4] += 1.0
            if is_rec:
                rec.step[r] = k
                rec.agg[r, 0] = float(np.einsum("ia,iab,ib->", X, c.P.reshape(N, c.n, c.n), X))
                rec.agg[r, 1] = math.sqrt(sx)
                rec.agg[r, 2] = float(np.abs(X).max())
                rec.agg[r, 3] = math.sqrt(ms)
                rec.agg[r, 4] = math.sqrt(su / N)
                rec.x[r, rep_slots] = X[rep_rows]
                rec.sigma[r, rep_slots] = sig[rep_rows]
                rec.u[r, rep_slots] = u[rep_rows]
                r += 1
            if not commit:
                break
            st.acc[2] += su
            if self.rk4:
                half = 0.5 * dt
                acc = d1.copy()
                XA = X + half * d1
                d2 = self._deriv(
                    XA, self._dw(net.apply(XA)), u, self._gamma(st, XA, t + half, pk, fp)
                )
                acc += 2.0 * d2
                XB = X + half * d2
                d3 = self._deriv(
                    XB, self._dw(net.apply(XB)), u, self._gamma(st, XB, t + half, pk, fp)
                )
                acc += 2.0 * d3
                XA = X + dt * d3
                d4 = self._deriv(
                    XA, self._dw(net.apply(XA)), u, self._gamma(st, XA, t + dt, pk, fp)
                )
                X[:] = X + (dt / 6.0) * (acc + d4)
            else:
                X[:] = X + dt * d1
        return r

    def _ism_law(self, sig: np.ndarray, phi: float) -> np.ndarray:
        """``Theta sigma / max(|sigma|, phi)`` (eq. ``ISM_U``; the sign of the scalar case)."""
        th = self.ctx.Theta[:, None]
        if sig.shape[1] == 1 and phi == 0.0:
            return th * np.sign(sig)
        den = np.sqrt((sig * sig).sum(axis=1)) if sig.shape[1] > 1 else np.abs(sig[:, 0])
        den = np.maximum(den, phi)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0.0, th * (sig / np.where(den > 0.0, den, 1.0)), 0.0)


# ============================================================================ simulate
@dataclass
class SimResult:
    """Outcome of one scenario.

    Attributes
    ----------
    scenario : str
        Label.
    controller : str
        ``"ism"`` or ``"iss_only"``.
    metrics : dict
        See :func:`simulate`.
    x_final : ndarray, shape (N, n)
        State at the last simulated step.
    zeta_final : ndarray, shape (N, m)
        Transient function at the last step (zeros without the ISM).
    status : str
        ``"ok"`` or ``"diverged"``.
    message : str
        Empty, or what went wrong and what to try.
    """

    scenario: str
    controller: str
    metrics: dict
    x_final: np.ndarray
    zeta_final: np.ndarray
    status: str = "ok"
    message: str = ""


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


def simulate(
    network: Network,
    block: Any,
    *,
    scenario: str = "ism",
    controller: str | None = None,
    x0: np.ndarray | float | Sequence[float],
    horizon: float,
    dt: float = 1e-4,
    control_period: float | None = None,
    integrator: str = "euler",
    engine: str = "numba",
    perturbation: PerturbationSettings | Mapping | str | None = None,
    boundary_layer: float = 0.0,
    representatives: int | Sequence[int] = 10,
    decimate: int = 10,
    block_steps: int = 2000,
    seed: int = 0,
    draw: int = 0,
    kappa: float | None = None,
    clf_floor_factor: float = 2.0,
    converge_tol: float = 0.05,
    divergence_threshold: float = 1e100,
    threads: int = 1,
    callbacks: Sequence[Callable[[SimChunk], None]] = (),
) -> SimResult:
    """Simulate the coupled network under the designed controllers.

    Parameters
    ----------
    network : Network
        The true plant, dictionary and interconnection.
    block : DesignBlock
        The design: ``K`` (eq. ``lemma_u``), ``F`` (eq. ``lemma_closed``), ``C``, ``Theta``
        (eq. ``Theta``), ``P`` and ``B_hat`` (eq. ``lemma_B``) for every subsystem.
    scenario : str
        Label of the run (chunks and metrics carry it).
    controller : {"ism", "iss_only"}, optional
        ``u* + u^ISM`` or ``u*`` alone; defaults to ``scenario`` when that is one of the two.
    x0 : ndarray (N, n), float or (lo, hi)
        Initial states, or a box to draw them from (:func:`draw_initial_states` with ``seed``
        and ``draw``).
    horizon : float
        Simulated time (s); ``ceil(horizon / dt)`` steps.
    dt : float
        Fixed integration step of the plant (s).
    control_period : float, optional
        Sampling period ``h`` of the controller (zero-order hold); an integer multiple of
        ``dt``; default ``dt``.
    integrator : {"euler", "rk4"}
        Plant integrator.
    engine : {"numba", "numpy"}
        Fused compiled kernel or the plain numpy reference.
    perturbation : PerturbationSettings, mapping or str, optional
        Default: the plant's own ``gamma`` (``kind="plant"``).
    boundary_layer : float
        ``phi > 0`` replaces ``sigma / |sigma|`` by ``sigma / max(|sigma|, phi)`` (beyond the
        paper); 0 is the paper's law.
    representatives : int or sequence of int
        How many subsystems to stream (spread evenly over the network), or their indices.
    decimate : int
        Stream every ``decimate``-th step (and always the last one).
    block_steps : int
        Steps per streamed block (bounds memory; results do not depend on it).
    seed, draw : int
        Root seed (initial states, perturbation streams) and initial-state draw.
    kappa : float, optional
        Decay rate of the network CLF (``NetworkCertificate.kappa``) for ``clf_bound_ok``.
    clf_floor_factor : float
        Safety factor of :func:`clf_floor`.
    converge_tol : float
        ``converged`` means ``max |x_ij(T)| <= converge_tol``.
    divergence_threshold : float
        A state beyond it (or NaN/inf) stops the run as diverged.
    threads : int
        Numba threads (>1 uses the parallel kernel: bitwise identical results thanks to fixed
        chunked reductions; one OpenMP barrier per step, so it only pays on otherwise idle
        cores: oversubscription can make it 10x slower, ``OMP_WAIT_POLICY=passive`` helps).
    callbacks : sequence of callable
        Each receives every :class:`~ddism_lab.recorders.base.SimChunk` in time order.

    Returns
    -------
    SimResult
        ``metrics`` holds: ``final_norm_inf``, ``final_norm``, ``V0``, ``V_final``,
        ``clf_bound_ok`` (None without ``kappa``), ``clf_floor``, ``clf_max_ratio``
        (max of ``V / (V0 e^{-kappa t} + floor)``), ``max_abs_sigma``,
        ``max_abs_sigma_after_first_step`` (from the first controller update on; equal when
        ``sigma(0) = 0``), ``sigma_band`` (max of :func:`sigma_band`), ``rms_last_second``
        (RMS of all state components over the last second, every step), ``control_effort``
        (``(1/N) int sum_i |u_i|^2 dt``), ``max_abs_gamma`` (over the recorded steps),
        ``transient_mismatch_x0`` and
        ``ism_margin`` (max of :func:`transient_mismatch` at ``x(0)`` and min of
        :func:`ism_margin`: the band can only hold while the first stays below the second),
        ``steps``, ``wall_s``, ``compile_s`` (kernel compile/load, inside ``wall_s``),
        ``subsystem_steps_per_s`` (excluding it), ``converged``, ``diverged``, ``status``,
        ``message`` and the run settings.

    Raises
    ------
    SimConfigError
        For invalid settings (the message names the key).
    SimulationError
        When a subsystem has no usable design.
    """
    t_start = time.perf_counter()
    key = "sim"
    if controller is None:
        if scenario not in CONTROLLERS:
            raise SimConfigError(
                f"controller is required for scenario {scenario!r}; choose one of "
                f"{', '.join(CONTROLLERS)}"
            )
        controller = scenario
    controller = _choice(controller, f"{key}.scenarios.controller", CONTROLLERS)
    engine = _choice(engine, f"{key}.engine", ENGINES)
    integrator = _choice(integrator, f"{key}.integrator", INTEGRATORS)
    dt = _number(dt, f"{key}.dt", positive=True)
    horizon = _number(horizon, f"{key}.horizon", positive=True)
    h = dt if control_period is None else _number(control_period, f"{key}.control_period")
    ce = _steps_of(h, dt, f"{key}.control_period", f"{key}.dt")
    h = ce * dt
    phi = _number(boundary_layer, f"{key}.boundary_layer", minimum=0.0)
    dec = _integer(decimate, f"{key}.decimate", minimum=1)
    bsteps = _integer(block_steps, f"{key}.block_steps", minimum=1)
    threads = _integer(threads, f"{key}.threads", minimum=1)
    factor = _number(clf_floor_factor, f"{key}.clf_floor_factor", positive=True)
    tol = _number(converge_tol, f"{key}.converge_tol", positive=True)
    thr = _number(divergence_threshold, f"{key}.divergence_threshold", positive=True)
    if isinstance(perturbation, PerturbationSettings):
        pert = perturbation
    else:
        pert = PerturbationSettings.from_config(
            perturbation, key=f"{key}.perturbation", base=PerturbationSettings()
        )
    gamma_bound = float(network.plant.gamma_bound)
    amp = pert.resolved_amplitude(gamma_bound, key=f"{key}.perturbation")
    N, n, m = network.n_subsystems, network.n_states, network.plant.n_inputs
    hold = 1
    if pert.kind == "random":
        hold = _steps_of(pert.hold, dt, f"{key}.perturbation.hold", f"{key}.dt")
    if isinstance(x0, np.ndarray) and x0.ndim == 2:
        X0 = np.array(x0, dtype=np.float64, order="C")
        if X0.shape != (N, n):
            raise SimConfigError(f"x0 has shape {X0.shape}; the network needs (N, n) = ({N}, {n})")
        if not np.isfinite(X0).all():
            raise SimConfigError("x0 contains NaN or inf")
        box = None
    else:
        box = _box(x0, f"{key}.x0_box")
        X0 = draw_initial_states(N, n, box, seed=seed, draw=draw)
    rows = _representative_rows(representatives, N, f"{key}.representatives")
    ctx = _build_context(network, block, controller, reorder=engine == "numba")
    order = ctx.order
    X0s = np.ascontiguousarray(X0[order])  # storage order (see _locality_order)
    ism = controller == "ism"
    sp = _KernelSpec.build(network.plant, network.dictionary, ctx.pattern)
    if engine == "numba":
        eng: Any = _NumbaEngine(ctx, sp, integrator, threads)
    else:
        eng = _NumpyEngine(ctx, sp, integrator)

    # ---- state
    rk4 = integrator == "rk4"
    buf = (N, n) if rk4 else (1, n)
    chunk = 256
    st = _State(
        X=X0s.copy(),
        Xn=np.empty_like(X0s),
        XA=np.zeros(buf),
        XB=np.zeros(buf),
        Acc=np.zeros(buf),
        Zeta=-_dot_seq(ctx.C, X0s) if ism else np.zeros((N, m)),
        U=np.zeros((N, m)),
        G=np.zeros((N, m) if pert.kind == "random" else (1, m)),
        CPH=np.zeros((1, m)),
        SPH=np.zeros((1, m)),
        S=np.zeros(n),
        gg=np.zeros(3 * max(m, 2)),
        part=np.zeros(((N + chunk - 1) // chunk, 6)),
        acc=np.zeros(_ACC),
        key=np.array([_stream_key(seed, "random", pert.seed)], dtype=np.uint64),
    )
    if pert.kind == "sine":
        phase = pert.phase_spread * _uniform_np(
            _stream_key(seed, "phase", pert.seed), np.arange(N)[:, None], np.arange(m)[None, :], 0
        )
        st.CPH, st.SPH = np.cos(phase)[order], np.sin(phase)[order]
    amp_c = amp / math.sqrt(m)
    n_total = max(1, math.ceil(horizon / dt - 1e-9))
    tail = max(0, n_total - round(1.0 / dt))
    ip = np.zeros(14, np.int64)
    ip[4:13] = [ce, dec, int(ism), int(ctx.a2a), _PERT_CODE[pert.kind], hold, ce, tail, chunk]
    ip[3], ip[13] = n_total, N
    fp = np.array([dt, h, phi, amp_c, pert.frequency, pert.time, ctx.a2a_weight])
    rep_slot = np.full(N, -1, np.int64)
    rep_slot[rows] = np.arange(rows.size)
    rep = rep_slot[order] if engine == "numba" else (rows, np.arange(rows.size))
    R = rows.size

    floor = clf_floor(network, block, controller=controller, control_period=h, factor=factor)
    band = float(sigma_band(network, block, control_period=h).max()) if ism else 0.0
    have_kappa = kappa is not None and math.isfinite(float(kappa)) and float(kappa) > 0
    kap = float(kappa) if have_kappa else float("nan")

    mismatch = margin = None
    if ism:
        mismatch = float(transient_mismatch(network, block, X0).max())
        margin = float(ism_margin(network, block).min())
    compile_s = 0.0
    if engine == "numba":
        eng.warm_up(st, ip, fp, _Records(*(np.zeros((0, R, d)) for d in (n, m, m)),
                                         np.zeros((0, len(_AGGREGATES))), np.zeros(0, np.int64)),
                    rep)  # fmt: skip
        compile_s = eng.compile_s

    V0 = float("nan")
    clf_ok = True
    clf_ratio = 0.0
    status, message = "ok", ""
    k = 0
    t_loop = time.perf_counter()
    while True:
        n_adv = min(bsteps, n_total - k)
        final = k + n_adv == n_total
        first_mult = -(-k // dec) * dec
        n_rec = max(0, (k + n_adv - 1 - first_mult) // dec + 1) if n_adv > 0 else 0
        n_rec += int(final)
        rec = _Records(
            x=np.zeros((n_rec, R, n)),
            sigma=np.zeros((n_rec, R, m)),
            u=np.zeros((n_rec, R, m)),
            agg=np.zeros((n_rec, len(_AGGREGATES))),
            step=np.zeros(n_rec, np.int64),
        )
        ip[0], ip[1], ip[2] = k, n_adv, int(final)
        got = eng.advance(st, ip, fp, rec, rep)
        if got != n_rec:  # pragma: no cover - internal consistency
            raise RuntimeError(f"kernel recorded {got} steps, expected {n_rec}")
        chunk_ = SimChunk(
            scenario=scenario,
            t=rec.step * dt,
            step=rec.step,
            index=rows.copy(),
            x=rec.x,
            sigma=rec.sigma,
            u=rec.u,
            aggregates={name: rec.agg[:, j].copy() for j, name in enumerate(_AGGREGATES)},
        )
        V = chunk_.aggregates["V"]
        if k == 0 and n_rec:
            V0 = float(V[0])
        if ism:  # the guarantees beside the signals, for the recorders (README "Viewing logs")
            chunk_.aggregates["sigma_band"] = np.full(n_rec, band)
        if have_kappa:
            chunk_.aggregates["clf_bound"] = V0 * np.exp(-kap * chunk_.t) + floor
        if have_kappa and n_rec:
            bound = chunk_.aggregates["clf_bound"]
            with np.errstate(invalid="ignore", divide="ignore"):
                ratio = V / bound
            clf_ratio = max(clf_ratio, float(np.nanmax(ratio)) if np.isfinite(ratio).any() else 0)
            if not np.all(V <= bound * (1 + 1e-9)):
                clf_ok = False
        for cb in callbacks:
            cb(chunk_)
        k += n_adv
        xmax = float(np.abs(st.X).max())
        if not math.isfinite(xmax) or xmax > thr:
            status = "diverged"
            message = (
                f"scenario {scenario!r}: the state left the bound {thr:g} (or became NaN/inf) "
                f"between t={(k - n_adv) * dt:g} s and t={k * dt:g} s; try a smaller sim.dt, "
                "a smaller sim.x0_box, or check the design (metrics.json)"
            )
            log.warning(message)
            break
        if final:
            break
    wall = time.perf_counter() - t_start
    loop_wall = time.perf_counter() - t_loop
    inv = np.empty(N, np.int64)
    inv[order] = np.arange(N)
    Xf = st.X[inv]
    zeta_f = st.Zeta[inv]
    diverged = status == "diverged"
    steps = k
    with np.errstate(invalid="ignore", over="ignore"):
        final_inf = float(np.abs(Xf).max())
        V_final = float(np.einsum("ia,iab,ib->", st.X, ctx.P.reshape(N, n, n), st.X))
        rms = math.sqrt(st.acc[3] / (st.acc[4] * N * n)) if st.acc[4] > 0 else float("nan")
    max_g = math.sqrt(st.acc[5])
    if pert.kind == "plant" and max_g > gamma_bound * (1 + 1e-9):
        warnings.warn(
            f"the plant perturbation reached |gamma| = {max_g:g} > plant.gamma_bound = "
            f"{gamma_bound:g}: the design bound of eq. Theta is violated",
            stacklevel=2,
        )
    metrics = {
        "scenario": scenario,
        "controller": controller,
        "engine": engine,
        "integrator": integrator,
        "dt": dt,
        "control_period": h,
        "boundary_layer": phi,
        "horizon": horizon,
        "t_final": steps * dt,
        "N": N,
        "x0_box": list(box) if box is not None else None,
        "draw": draw,
        "perturbation": {**pert.to_dict(), "amplitude": amp},
        "representatives": rows.tolist(),
        "final_norm_inf": final_inf,
        "final_norm": float(np.sqrt(np.sum(Xf * Xf))),
        "V0": V0,
        "V_final": V_final,
        "kappa": kap if have_kappa else None,
        "clf_floor": floor,
        "clf_bound_ok": (bool(clf_ok) and not diverged) if have_kappa else None,
        "clf_max_ratio": clf_ratio if have_kappa else None,
        "max_abs_sigma": math.sqrt(st.acc[1]),
        "max_abs_sigma_after_first_step": math.sqrt(st.acc[0]),
        "sigma_band": band,
        "transient_mismatch_x0": mismatch,
        "ism_margin": margin,
        "rms_last_second": rms,
        "rms_window_s": min(1.0, n_total * dt),
        "control_effort": float(st.acc[2] * dt / N),
        "max_abs_gamma": max_g,
        "steps": int(steps),
        "wall_s": wall,
        "compile_s": compile_s,
        "subsystem_steps_per_s": float(N * steps / loop_wall) if loop_wall > 0 else None,
        "converged": bool(not diverged and final_inf <= tol),
        "converge_tol": tol,
        "diverged": diverged,
        "status": status,
        "message": message,
    }
    return SimResult(scenario, controller, metrics, Xf, zeta_f, status, message)


# ============================================================================ scenarios
def _run_scenario(
    network: Network,
    block: Any,
    settings: SimSettings,
    sc: ScenarioSettings,
    seed: int,
    kappa: float | None,
    callbacks: Sequence[Callable[[SimChunk], None]],
) -> dict:
    res = simulate(
        network,
        block,
        scenario=sc.name,
        controller=sc.controller,
        x0=sc.x0_box,
        horizon=sc.horizon,
        dt=settings.dt,
        control_period=settings.control_period,
        integrator=settings.integrator,
        engine=settings.engine,
        perturbation=sc.perturbation,
        boundary_layer=settings.boundary_layer,
        representatives=settings.representatives,
        decimate=settings.decimate,
        block_steps=settings.block_steps,
        seed=seed,
        draw=sc.draw,
        kappa=kappa,
        clf_floor_factor=settings.clf_floor_factor,
        converge_tol=settings.converge_tol,
        divergence_threshold=settings.divergence_threshold,
        threads=settings.threads,
        callbacks=callbacks,
    )
    return res.metrics


def _scenario_task(args: tuple) -> tuple[dict, list[SimChunk]]:
    """Worker side: run one scenario, buffer its (representative, decimated) chunks."""
    network, block, settings, sc, seed, kappa = args
    chunks: list[SimChunk] = []
    metrics = _run_scenario(network, block, settings, sc, seed, kappa, [chunks.append])
    return metrics, chunks


def simulate_from_config(
    network: Network,
    block: Any,
    certificate: Any,
    sim_cfg: Mapping,
    *,
    seed: int,
    out_dir: Path | None = None,
    callbacks: Sequence[Callable[[SimChunk], None]] = (),
) -> dict:
    """Run the ``sim.scenarios`` of a designed network; the pipeline's entry point.

    Parameters
    ----------
    network, block : Network, DesignBlock
        The designed network (``RunResult.network``, ``RunResult.block``).
    certificate : NetworkCertificate
        Its ``kappa`` is the decay rate of the CLF test.
    sim_cfg : mapping
        The ``sim`` config group (validated by :meth:`SimSettings.from_config`).
    seed : int
        Root seed of the run.
    out_dir : Path, optional
        Run directory; figures go to ``out_dir/figures`` when ``sim.figures`` is true.
    callbacks : sequence of callable
        Receive every chunk of every scenario (scenario by scenario, in time order). With
        ``sim.n_jobs > 1`` the scenarios run in worker processes and their chunks (only the
        representatives, decimated) are replayed here after each scenario.

    Returns
    -------
    dict
        ``{"settings": ..., "scenarios": {name: metrics}, "figures": [paths]}`` (JSON-able);
        ``{"enabled": False, ...}`` with no scenarios when ``sim.enabled`` is false.
    """
    settings = SimSettings.from_config(sim_cfg)
    if not settings.enabled:
        return {"enabled": False, "settings": settings.to_dict(), "scenarios": {}, "figures": []}
    settings.check(n_subsystems=network.n_subsystems, gamma_bound=network.plant.gamma_bound)
    kappa = None
    if certificate is not None and getattr(certificate, "certified", False):
        kappa = float(certificate.kappa)
    want_figs = settings.figures and out_dir is not None
    collector = None
    sinks = list(callbacks)
    if want_figs:
        from ddism_lab.figures import ChunkCollector

        collector = ChunkCollector()
        sinks.append(collector)
    results: dict[str, dict] = {}
    n_jobs = settings.n_jobs if settings.n_jobs > 0 else (os.cpu_count() or 1)
    n_jobs = min(n_jobs, len(settings.scenarios))
    if n_jobs <= 1:
        for sc in settings.scenarios:
            results[sc.name] = _run_scenario(network, block, settings, sc, seed, kappa, sinks)
    else:
        from joblib import Parallel, delayed

        tasks = [(network, block, settings, sc, seed, kappa) for sc in settings.scenarios]
        outs = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator")(
            delayed(_scenario_task)(t) for t in tasks
        )
        for sc, (metrics, chunks) in zip(settings.scenarios, outs, strict=True):
            results[sc.name] = metrics
            for ch in chunks:
                for cb in sinks:
                    cb(ch)
    figures: list[str] = []
    if want_figs and collector is not None:
        from ddism_lab.figures import make_figures

        paths = make_figures(
            collector,
            Path(out_dir) / "figures",
            metrics=results,
            network_name=network.interconnection.name,
            formats=settings.figure_formats,
        )
        figures = [str(p) for p in paths]
    return {
        "enabled": True,
        "settings": settings.to_dict(),
        "scenarios": results,
        "figures": figures,
    }
