"""``simulate``: one scenario of the closed loop, streamed block by block.

:func:`simulate` reads as its steps: validate the arguments (:class:`_Run`), lay the design
out in storage order (:func:`~ddism_lab.simulate.context._build_context`), set up the state,
the schedule and the bounds the run is checked against, make the engine, advance block by
block (streaming a :class:`~ddism_lab.recorders.base.SimChunk` per block) and summarise.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddism_lab.network import Network
from ddism_lab.recorders.base import SimChunk
from ddism_lab.simulate.bounds import (
    clf_floor,
    ism_input_mismatch,
    ism_margin,
    sigma_band,
    step_amplification,
    transient_mismatch,
)
from ddism_lab.simulate.context import _build_context, _Context, is_class_network
from ddism_lab.simulate.engines import Engine, _dot_seq, make_engine
from ddism_lab.simulate.params import (
    ACC_SLOTS,
    AGGREGATES,
    DesignArrays,
    Records,
    Schedule,
    State,
    Window,
)
from ddism_lab.simulate.rng import _stream_key, _uniform_np, draw_initial_states
from ddism_lab.simulate.settings import (
    _PERT_CODE,
    CONTROLLERS,
    ENGINES,
    INTEGRATORS,
    PerturbationSettings,
    SimConfigError,
    _box,
    _choice,
    _integer,
    _number,
    _representative_rows,
    _steps_of,
)

__all__ = ["SimResult", "simulate"]

log = logging.getLogger("ddism_lab")

_CHUNK = 256  # rows per chunk of the kernel's (parallel) reductions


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
    ism_region: float = 0.0,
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
    ism_region : float
        The design's ``ism.region`` (0: none): an ISM scenario starting outside
        ``|x_ij| <= ism_region`` is warned about before it starts.
    callbacks : sequence of callable
        Each receives every :class:`~ddism_lab.recorders.base.SimChunk` in time order.

    Returns
    -------
    SimResult
        ``metrics`` holds: ``final_norm_inf``, ``final_norm``, ``V0``, ``V_final``,
        ``clf_bound_ok`` (None without ``kappa``), ``clf_floor``, ``clf_max_ratio``
        (max of ``V / (V0 e^{-kappa t} + floor)``), ``max_abs_sigma``,
        ``max_abs_sigma_after_first_step`` (from the first controller update on; equal when
        ``sigma(0) = 0``; ``inf`` when the state turned NaN/inf), ``sigma_band`` (the band the
        sampled loop holds: ``sigma_band_nominal``, the max of :func:`sigma_band`, plus
        ``sigma_band_input``, ``h`` times the max of :func:`ism_input_mismatch`, plus ``h``
        times ``sliding_mismatch``, the max of the sliding mismatch ``|delta|`` along the run),
        ``step_amplification`` and ``stiff_subsystems`` (see
        :func:`~ddism_lab.simulate.bounds.step_amplification`), ``rms_last_second``
        (RMS of all state components over the last second, every step), ``control_effort``
        (``(1/N) int sum_i |u_i|^2 dt``), ``max_abs_gamma`` (over the recorded steps),
        ``transient_mismatch_x0`` and
        ``ism_margin`` (max of :func:`transient_mismatch` at ``x(0)`` and min of
        :func:`ism_margin`: the band can only hold while the first stays below the second),
        ``steps``, ``wall_s``, ``compile_s`` (kernel compile/load, inside ``wall_s``),
        ``subsystem_steps_per_s`` (excluding it), ``converged``, ``diverged``, ``status``
        (``ok``, ``band_exceeded``, ``stiff`` or ``diverged``; see the package docstring),
        ``message`` and the run settings.

    Raises
    ------
    SimConfigError
        For invalid settings (the message names the key).
    SimulationError
        When a subsystem has no usable design.
    """
    t_start = time.perf_counter()
    run = _Run.validate(
        network, scenario=scenario, controller=controller, x0=x0, horizon=horizon, dt=dt,
        control_period=control_period, integrator=integrator, engine=engine,
        perturbation=perturbation, boundary_layer=boundary_layer,
        representatives=representatives, decimate=decimate, block_steps=block_steps,
        seed=seed, draw=draw, kappa=kappa, clf_floor_factor=clf_floor_factor,
        converge_tol=converge_tol, divergence_threshold=divergence_threshold, threads=threads,
    )  # fmt: skip
    ctx = _build_context(network, block, run.controller, reorder=run.engine == "numba")
    st = _initial_state(ctx, run)
    schedule = _schedule(ctx, run)
    checks = _Checks.of(ctx, run)
    checks.warn_before(run, float(ism_region))
    engine_ = make_engine(
        run.engine,
        ctx,
        ctx.spec,
        _design_rows(ctx, run),
        schedule,
        integrator=run.integrator,
        threads=run.threads,
    )
    engine_.warm_up(st, run.rows.size)
    t_loop = time.perf_counter()
    outcome = _advance_blocks(engine_, st, ctx, run, checks, callbacks)
    timing = {
        "wall_s": time.perf_counter() - t_start,
        "loop_s": time.perf_counter() - t_loop,
        "compile_s": engine_.compile_s,
    }
    return _summarise(ctx, st, run, checks, outcome, timing)


@dataclass(frozen=True)
class _Run:
    """The validated arguments of one :func:`simulate` call."""

    scenario: str
    controller: str
    engine: str
    integrator: str
    dt: float
    h: float
    control_every: int
    phi: float
    decimate: int
    block_steps: int
    threads: int
    clf_floor_factor: float
    converge_tol: float
    divergence_threshold: float
    perturbation: PerturbationSettings
    amplitudes: tuple[float, ...]  # per class
    hold: int
    horizon: float
    n_total: int
    X0: np.ndarray
    box: tuple[float, float] | None
    rows: np.ndarray
    seed: int
    draw: int
    kappa: float | None

    @property
    def ism(self) -> bool:
        return self.controller == "ism"

    @classmethod
    def validate(cls, network: Network, *, x0: Any, perturbation: Any, **kw: Any) -> _Run:
        """Check every argument (errors name the ``sim.`` key) and draw ``x(0)``."""
        key = "sim"
        scenario, controller = kw["scenario"], kw["controller"]
        if controller is None:
            if scenario not in CONTROLLERS:
                raise SimConfigError(
                    f"controller is required for scenario {scenario!r}; choose one of "
                    f"{', '.join(CONTROLLERS)}"
                )
            controller = scenario
        controller = _choice(controller, f"{key}.scenarios.controller", CONTROLLERS)
        engine = _choice(kw["engine"], f"{key}.engine", ENGINES)
        integrator = _choice(kw["integrator"], f"{key}.integrator", INTEGRATORS)
        dt = _number(kw["dt"], f"{key}.dt", positive=True)
        horizon = _number(kw["horizon"], f"{key}.horizon", positive=True)
        cp = kw["control_period"]
        h = dt if cp is None else _number(cp, f"{key}.control_period")
        ce = _steps_of(h, dt, f"{key}.control_period", f"{key}.dt")
        phi = _number(kw["boundary_layer"], f"{key}.boundary_layer", minimum=0.0)
        dec = _integer(kw["decimate"], f"{key}.decimate", minimum=1)
        bsteps = _integer(kw["block_steps"], f"{key}.block_steps", minimum=1)
        threads = _integer(kw["threads"], f"{key}.threads", minimum=1)
        factor = _number(kw["clf_floor_factor"], f"{key}.clf_floor_factor", positive=True)
        tol = _number(kw["converge_tol"], f"{key}.converge_tol", positive=True)
        thr = _number(kw["divergence_threshold"], f"{key}.divergence_threshold", positive=True)
        if isinstance(perturbation, PerturbationSettings):
            pert = perturbation
        else:
            pert = PerturbationSettings.from_config(
                perturbation, key=f"{key}.perturbation", base=PerturbationSettings()
            )
        dims = _class_dims(network)
        amps = tuple(pert.resolved_amplitude(gb, key=f"{key}.perturbation") for _, _, _, gb in dims)
        N, n = int(network.n_subsystems), max(d[1] for d in dims)
        hold = 1
        if pert.kind == "random":
            hold = _steps_of(pert.hold, dt, f"{key}.perturbation.hold", f"{key}.dt")
        seed, draw = kw["seed"], kw["draw"]
        if isinstance(x0, np.ndarray) and x0.ndim == 2:
            X0 = np.array(x0, dtype=np.float64, order="C")
            if X0.shape != (N, n):
                raise SimConfigError(
                    f"x0 has shape {X0.shape}; the network needs (N, n) = ({N}, {n})"
                )
            if not np.isfinite(X0).all():
                raise SimConfigError("x0 contains NaN or inf")
            box = None
        else:
            box = _box(x0, f"{key}.x0_box")
            X0 = np.zeros((N, n))
            for members, n_k, _, _ in dims:  # each class draws with its own n (as alone)
                X0[members, :n_k] = draw_initial_states(N, n_k, box, seed=seed, draw=draw)[members]
        rows = _representative_rows(kw["representatives"], N, f"{key}.representatives")
        kappa = kw["kappa"]
        have_kappa = kappa is not None and math.isfinite(float(kappa)) and float(kappa) > 0
        return cls(
            scenario=scenario, controller=controller, engine=engine, integrator=integrator,
            dt=dt, h=ce * dt, control_every=ce, phi=phi, decimate=dec, block_steps=bsteps,
            threads=threads, clf_floor_factor=factor, converge_tol=tol,
            divergence_threshold=thr, perturbation=pert, amplitudes=amps, hold=hold,
            horizon=horizon, n_total=max(1, math.ceil(horizon / dt - 1e-9)), X0=X0, box=box,
            rows=rows, seed=seed, draw=draw, kappa=float(kappa) if have_kappa else None,
        )  # fmt: skip


def _class_dims(network: Any) -> list[tuple[np.ndarray, int, int, float]]:
    """``(members, n, m, Gamma)`` of each class (one class for a homogeneous network)."""
    if is_class_network(network):
        return [
            (np.asarray(c.members, np.int64), c.plant.n_states, c.plant.n_inputs,
             float(c.plant.gamma_bound))
            for c in network.classes
        ]  # fmt: skip
    p = network.plant
    return [(np.arange(network.n_subsystems), p.n_states, p.n_inputs, float(p.gamma_bound))]


def _zeta0(ctx: _Context, X0s: np.ndarray) -> np.ndarray:
    """``zeta(0) = -C x(0)`` per class (so ``sigma(0) = 0``), zero-padded."""
    out = np.zeros((ctx.N, ctx.m))
    for c in ctx.classes:
        out[c.rows, : c.m] = -_dot_seq(c.C, X0s[c.rows, : c.n])
    return out


def _initial_state(ctx: _Context, run: _Run) -> State:
    """``x(0)`` in storage order, ``zeta(0) = -C x(0)`` (so ``sigma(0) = 0``) and scratch."""
    N, n, m = ctx.N, ctx.n, ctx.m
    X0s = np.ascontiguousarray(run.X0[ctx.order])  # storage order (see _locality_order)
    buf = (N, n) if run.integrator == "rk4" else (1, n)
    pert = run.perturbation
    CPH = SPH = np.zeros((1, m))
    if pert.kind == "sine":
        phase = pert.phase_spread * _uniform_np(
            _stream_key(run.seed, "phase", pert.seed),
            np.arange(N)[:, None],
            np.arange(m)[None, :],
            0,
        )
        CPH, SPH = np.cos(phase)[ctx.order], np.sin(phase)[ctx.order]
        for c in ctx.classes:  # unused phases of narrower classes
            CPH[c.rows, c.m :] = SPH[c.rows, c.m :] = 0.0
    return State(
        X=X0s.copy(),
        Xn=np.empty_like(X0s),
        XA=np.zeros(buf),
        XB=np.zeros(buf),
        Acc=np.zeros(buf),
        Zeta=_zeta0(ctx, X0s) if run.ism else np.zeros((N, m)),
        U=np.zeros((N, m)),
        Us=np.zeros((N, m) if run.ism else (1, m)),
        Zd=np.zeros((N, m) if run.ism else (1, m)),
        G=np.zeros((N, m) if pert.kind == "random" else (1, m)),
        CPH=CPH,
        SPH=np.zeros((1, m)) if pert.kind != "sine" else SPH,
        S=np.zeros(n),
        gg=np.zeros(ctx.spec.gg_size),
        part=np.zeros(((N + _CHUNK - 1) // _CHUNK + len(ctx.classes), 7)),
        acc=np.zeros(len(ACC_SLOTS)),
        key=np.array([_stream_key(run.seed, "random", pert.seed)], dtype=np.uint64),
    )


def _schedule(ctx: _Context, run: _Run) -> Schedule:
    """The fixed settings the engines read, by name."""
    pert = run.perturbation
    return Schedule(
        k_final=run.n_total,
        control_every=run.control_every,
        decimate=run.decimate,
        ism=run.ism,
        all_to_all=bool(ctx.a2a),
        perturbation=_PERT_CODE[pert.kind],
        hold=run.hold,
        first_sigma=run.control_every,
        tail=max(0, run.n_total - round(1.0 / run.dt)),
        chunk=_CHUNK,
        dt=run.dt,
        h=run.h,
        phi=run.phi,
        amplitude=np.array(
            [a / math.sqrt(c.m) for a, c in zip(run.amplitudes, ctx.classes, strict=True)]
        ),
        omega=float(pert.frequency),
        t_step=float(pert.time),
        a2a_weight=float(ctx.a2a_weight),
    )


def _design_rows(ctx: _Context, run: _Run) -> DesignArrays:
    """The design and the interconnection in storage order, and the recorded slots."""
    rep_slot = np.full(ctx.N, -1, np.int64)
    rep_slot[run.rows] = np.arange(run.rows.size)
    return DesignArrays(
        PR=ctx.PR,
        P=ctx.P,
        indptr=ctx.indptr,
        indices=ctx.indices,
        weights=ctx.weights,
        comps=ctx.comps,
        sbase=ctx.sbase,
        bounds=ctx.bounds,
        gid=ctx.order,
        rep_slot=rep_slot[ctx.order],
    )


@dataclass(frozen=True)
class _Checks:
    """What the run is checked against: the CLF floor and rate, the nominal sliding band,
    the step's amplification of the closed loop and (with the ISM) the transient mismatch at
    ``x(0)`` beside the ISM margin."""

    floor: float
    band: float
    kappa: float | None
    input_band: float  # h max (Theta + Gamma) |C (B - B^)| (see sigma_band), 0 without ISM
    mismatch: float | None
    margin: float | None
    amplification: float
    n_stiff: int

    @classmethod
    def of(cls, ctx: _Context, run: _Run) -> _Checks:
        """The checks of every class, combined (floors add up, bands and mismatches take the
        largest, margins the smallest)."""
        floor, band, mismatch, margin, amp, stiff = 0.0, 0.0, 0.0, math.inf, 0.0, 0
        inb = 0.0
        one = len(ctx.classes) == 1
        for c in ctx.classes:
            net, block = c.view, c.block
            floor += clf_floor(
                net, block, controller=run.controller, control_period=run.h,
                factor=run.clf_floor_factor,
            )  # fmt: skip
            a = step_amplification(
                net, block, dt=run.dt, control_period=run.h, integrator=run.integrator
            )
            amp, stiff = max(amp, float(a.max())), stiff + int((a >= 1).sum())
            if run.ism:
                band = max(band, float(sigma_band(net, block, control_period=run.h).max()))
                inb = max(inb, run.h * float(ism_input_mismatch(net, block).max()))
                X0 = run.X0 if one else run.X0[ctx.order[c.rows], : c.n]
                mismatch = max(mismatch, float(transient_mismatch(net, block, X0).max()))
                margin = min(margin, float(ism_margin(net, block).min()))
        if not run.ism:
            return cls(floor, 0.0, run.kappa, 0.0, None, None, amp, stiff)
        return cls(floor, band, run.kappa, inb, mismatch, margin, amp, stiff)

    def warn_before(self, run: _Run, region: float) -> None:
        """Say before the run what the checks already know: a stiff step, a start outside
        the box the ISM was screened for (``ism.region``)."""
        if self.n_stiff:
            log.warning(
                "scenario %r: the step is unstable for the closed loop of %d subsystem(s) "
                "(max |R(s lambda)| = %.4g >= 1 at sim.dt=%g, sim.control_period=%g); expect "
                "status 'stiff': lower sim.dt / sim.control_period or bound the gains "
                "(design.gain_weight)",
                run.scenario, self.n_stiff, self.amplification, run.dt, run.h,
            )  # fmt: skip
        x0_max = float(np.abs(run.X0).max())
        if run.ism and region > 0 and x0_max > region * (1 + 1e-12):
            log.warning(
                "scenario %r starts outside ism.region: max |x_ij(0)| = %.4g > %.4g; the "
                "design screened the sliding mode only for |x_ij| <= ism.region (the band "
                "may not hold): shrink the scenario's x0_box or design for a larger "
                "ism.region",
                run.scenario, x0_max, region,
            )  # fmt: skip


@dataclass
class _Outcome:
    """What the block loop found."""

    steps: int = 0
    V0: float = float("nan")
    clf_ok: bool = True
    clf_ratio: float = 0.0
    status: str = "ok"
    message: str = ""


def _n_recorded(k: int, n_adv: int, dec: int, final: bool) -> int:
    """Recorded steps among ``k .. k + n_adv - 1`` (multiples of ``dec``) plus the final."""
    first_mult = -(-k // dec) * dec
    n_rec = max(0, (k + n_adv - 1 - first_mult) // dec + 1) if n_adv > 0 else 0
    return n_rec + int(final)


def _advance_blocks(
    engine: Engine,
    st: State,
    ctx: _Context,
    run: _Run,
    checks: _Checks,
    callbacks: Sequence[Callable[[SimChunk], None]],
) -> _Outcome:
    """Advance ``block_steps`` at a time; stream every block; stop when the state diverges."""
    out = _Outcome()
    n, m, R = ctx.n, ctx.m, run.rows.size
    slot_rows = np.empty(R, np.int64)  # storage row of each recorded slot
    pos = np.empty(ctx.N, np.int64)
    pos[ctx.order] = np.arange(ctx.N)
    slot_rows[:] = pos[run.rows]
    pad = [
        (np.flatnonzero((slot_rows >= c.lo) & (slot_rows < c.hi)), c.n, c.m)
        for c in ctx.classes
        if c.n < n or c.m < m
    ]
    k = 0
    while True:
        n_adv = min(run.block_steps, run.n_total - k)
        final = k + n_adv == run.n_total
        n_rec = _n_recorded(k, n_adv, run.decimate, final)
        rec = Records.empty(n_rec, R, n, m)
        got = engine.advance(st, rec, Window(k, n_adv, int(final)))
        if got != n_rec:  # pragma: no cover - internal consistency
            raise RuntimeError(f"kernel recorded {got} steps, expected {n_rec}")
        for slots, n_k, m_k in pad:  # narrower classes: no such component
            rec.x[:, slots, n_k:] = np.nan
            rec.sigma[:, slots, m_k:] = rec.u[:, slots, m_k:] = np.nan
        chunk = SimChunk(
            scenario=run.scenario,
            t=rec.step * run.dt,
            step=rec.step,
            index=run.rows.copy(),
            x=rec.x,
            sigma=rec.sigma,
            u=rec.u,
            aggregates={name: rec.agg[:, j].copy() for j, name in enumerate(AGGREGATES)},
        )
        if run.ism:  # the band the sampled loop holds so far (metrics "sigma_band" at the end)
            held = checks.band + checks.input_band + run.h * math.sqrt(st.acc[6])
            chunk.aggregates["sigma_band"] = np.full(n_rec, held)
        _check_clf(out, chunk, k, n_rec, checks)
        for cb in callbacks:
            cb(chunk)
        k += n_adv
        out.steps = k
        xmax = float(np.abs(st.X).max())
        if not math.isfinite(xmax) or xmax > run.divergence_threshold:
            out.status = "diverged"
            out.message = (
                f"scenario {run.scenario!r}: the state left the bound "
                f"{run.divergence_threshold:g} (or became NaN/inf) between t="
                f"{(k - n_adv) * run.dt:g} s and t={k * run.dt:g} s; try a smaller sim.dt, "
                "a smaller sim.x0_box, or check the design (metrics.json)"
            )
            log.warning(out.message)
            return out
        if final:
            return out


def _check_clf(out: _Outcome, chunk: SimChunk, k: int, n_rec: int, checks: _Checks) -> None:
    """``V(t) <= V(0) e^{-kappa t} + V_floor`` at the recorded steps of one block."""
    V = chunk.aggregates["V"]
    if k == 0 and n_rec:
        out.V0 = float(V[0])
    if checks.kappa is None:
        return
    bound = out.V0 * np.exp(-checks.kappa * chunk.t) + checks.floor
    chunk.aggregates["clf_bound"] = bound  # streamed beside V for the viewers
    if not n_rec:
        return
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = V / bound
    out.clf_ratio = max(out.clf_ratio, float(np.nanmax(ratio)) if np.isfinite(ratio).any() else 0)
    if not np.all(V <= bound * (1 + 1e-9)):
        out.clf_ok = False


def _summarise(
    ctx: _Context, st: State, run: _Run, checks: _Checks, out: _Outcome, timing: dict
) -> SimResult:
    """The metrics of the run (see :func:`simulate`) and the final state in subsystem order."""
    N = ctx.N
    inv = np.empty(N, np.int64)
    inv[ctx.order] = np.arange(N)
    finite = bool(np.isfinite(st.X).all())
    X, Zeta = st.X.copy(), st.Zeta.copy()
    n_states = 0
    V_final = 0.0
    with np.errstate(invalid="ignore", over="ignore"):
        for c in ctx.classes:  # narrower classes' padding is NaN in the outputs
            x = st.X[c.rows, : c.n]
            V_final += float(np.einsum("ia,iab,ib->", x, c.P.reshape(-1, c.n, c.n), x))
            X[c.rows, c.n :] = np.nan
            Zeta[c.rows, c.m :] = np.nan
            n_states += (c.hi - c.lo) * c.n
        Xf, zeta_f = X[inv], Zeta[inv]
        final_inf = float(np.nanmax(np.abs(Xf))) if finite else math.inf
        rms = math.sqrt(st.acc[3] / (st.acc[4] * n_states)) if st.acc[4] > 0 else float("nan")
    gamma_bound = max(float(c.spec.gamma_bound) for c in ctx.classes)
    max_g = math.sqrt(st.acc[5])
    if run.perturbation.kind == "plant" and max_g > gamma_bound * (1 + 1e-9):
        warnings.warn(
            f"the plant perturbation reached |gamma| = {max_g:g} > plant.gamma_bound = "
            f"{gamma_bound:g}: the design bound of eq. Theta is violated",
            stacklevel=3,
        )
    sig = _sigma_summary(st, run, checks, finite=finite)
    status, message = _status(run, checks, out, sig)
    diverged = out.status == "diverged"
    have_kappa = checks.kappa is not None
    loop_wall = timing["loop_s"]
    metrics = {
        "scenario": run.scenario,
        "controller": run.controller,
        "engine": run.engine,
        "integrator": run.integrator,
        "dt": run.dt,
        "control_period": run.h,
        "boundary_layer": run.phi,
        "horizon": run.horizon,
        "t_final": out.steps * run.dt,
        "N": N,
        "x0_box": list(run.box) if run.box is not None else None,
        "draw": run.draw,
        "perturbation": {
            **run.perturbation.to_dict(),
            "amplitude": run.amplitudes[0] if len(run.amplitudes) == 1 else list(run.amplitudes),
        },
        "representatives": run.rows.tolist(),
        "final_norm_inf": final_inf,
        "final_norm": float(np.sqrt(np.nansum(Xf * Xf))) if finite else math.inf,
        "V0": out.V0,
        "V_final": V_final,
        "kappa": checks.kappa if have_kappa else None,
        "clf_floor": checks.floor,
        "clf_bound_ok": (bool(out.clf_ok) and not diverged) if have_kappa else None,
        "clf_max_ratio": out.clf_ratio if have_kappa else None,
        **sig,
        "step_amplification": checks.amplification,
        "stiff_subsystems": checks.n_stiff,
        "transient_mismatch_x0": checks.mismatch,
        "ism_margin": checks.margin,
        "rms_last_second": rms,
        "rms_window_s": min(1.0, run.n_total * run.dt),
        "control_effort": float(st.acc[2] * run.dt / N),
        "max_abs_gamma": max_g,
        "steps": int(out.steps),
        "wall_s": timing["wall_s"],
        "compile_s": timing["compile_s"],
        "subsystem_steps_per_s": float(N * out.steps / loop_wall) if loop_wall > 0 else None,
        "converged": bool(status == "ok" and final_inf <= run.converge_tol),
        "converge_tol": run.converge_tol,
        "diverged": diverged,
        "status": status,
        "message": message,
    }
    if len(ctx.classes) > 1:  # a network of classes: the final state of each
        with np.errstate(invalid="ignore"):
            metrics["final_norm_inf_per_class"] = {
                c.name: float(np.max(np.abs(st.X[c.rows, : c.n]))) for c in ctx.classes
            }
    return SimResult(run.scenario, run.controller, metrics, Xf, zeta_f, status, message)


def _sigma_summary(st: State, run: _Run, checks: _Checks, *, finite: bool) -> dict:
    """``max |sigma|`` and the band the sampled loop can hold (see :func:`sigma_band`).

    A state that turned NaN/inf has no bounded sliding variable: its ``max |sigma|`` is
    ``inf`` (the kernel's maxima skip NaN, so they would read as a small number).
    """
    mismatch = math.sqrt(st.acc[6]) if run.ism else 0.0
    top = math.sqrt(st.acc[1]) if finite else math.inf
    after = math.sqrt(st.acc[0]) if finite else math.inf
    return {
        "max_abs_sigma": top,
        "max_abs_sigma_after_first_step": after,
        "sigma_band": checks.band + checks.input_band + run.h * mismatch if run.ism else 0.0,
        "sigma_band_nominal": checks.band,
        "sigma_band_input": checks.input_band if run.ism else None,
        "sliding_mismatch": mismatch if run.ism else None,
    }


STATUSES = ("ok", "band_exceeded", "stiff", "diverged")


def _status(run: _Run, checks: _Checks, out: _Outcome, sig: dict) -> tuple[str, str]:
    """The scenario's status (:data:`STATUSES`; the worst one found) and what to do."""
    where = f"scenario {run.scenario!r}"
    stiff = (
        f"the step is unstable for the closed loop of {checks.n_stiff} subsystem(s) (max "
        f"|R(s lambda)| = {checks.amplification:.4g} >= 1): lower sim.dt / "
        "sim.control_period or bound the gains (design.gain_weight)"
    )
    if out.status == "diverged":
        return "diverged", out.message + (f"; {stiff}" if checks.n_stiff else "")
    if checks.n_stiff:
        msg = f"{where}: {stiff}"
        log.warning(msg)
        return "stiff", msg
    band, top = sig["sigma_band"], sig["max_abs_sigma_after_first_step"]
    if run.ism and not top <= band * (1 + 1e-9):
        msg = (
            f"{where}: max |sigma| = {top:.5g} exceeds the band the sampled loop holds, "
            f"{band:.5g} = h |C B^| (Theta + Gamma) {checks.band:.5g} + h (Theta + Gamma) "
            f"|C (B - B^)| {checks.input_band:.3g} + h max |delta| "
            f"{band - checks.band - checks.input_band:.3g}; the sliding mode was lost"
        )
        delta, margin = sig["sliding_mismatch"], checks.margin
        if margin is not None and delta > margin:
            msg += (
                f" (sliding mismatch max |delta| = {delta:.3g} > ISM margin eta = "
                f"{margin:.3g}: start inside ism.region, shrink x0_box or raise the data "
                "precision)"
            )
        elif run.integrator == "rk4":
            msg += " (zeta is integrated once per sample: use sim.integrator=euler)"
        log.warning(msg)
        return "band_exceeded", msg
    return out.status, out.message
