"""Two-trajectory data collection (eqs. ``data_ct`` and ``PD``), batched over a shard.

For each subsystem two input-state trajectories are collected from the same initial state:
one excited by a random input, one with zero input (needed for the data-based ``B_i`` of
eq. ``lemma_B``). ``T`` samples are taken every ``tau`` seconds; inputs (control and internal)
are held between samples (zero-order hold) and the plant is integrated with classic RK4 on
``substeps`` sub-intervals per sample. Derivative samples are either exact (the paper's
noise-free case) or forward differences (Remark 2).

The subsystems are collected in isolation: the internal input ``w_i`` is an injected signal
(zero or random), which is legitimate because the designer knows ``D_i`` and ``w_i`` and only
ever uses ``D_i W_i`` (Lemma 1). The :class:`Dataset` is all the designer gets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddism_lab.expressions import compile_expressions
from ddism_lab.plant import Plant

__all__ = [
    "DataError",
    "Dataset",
    "CollectionSettings",
    "subsystem_rng",
    "subsystem_rngs",
    "collect_trajectories",
    "EXCITATIONS",
]

EXCITATIONS = ("uniform", "prbs", "multisine")
DERIVATIVES = ("exact", "forward", "central", "savgol", "tv")
PRECISIONS = ("auto", "extended", "float64")
#: True where ``np.longdouble`` carries more digits than float64 (x86-64 Linux: 64-bit mantissa)
HAS_EXTENDED = bool(np.finfo(np.longdouble).eps < 1e-18)
INTERNAL_INPUTS = ("zero", "random")


from ddism_lab.errors import DataError  # noqa: E402 - defined in ddism_lab.errors


@dataclass(frozen=True)
class CollectionSettings:
    """How trajectories are collected (the ``data`` config group).

    Parameters
    ----------
    T : int
        Number of samples per trajectory (``mathcal T``).
    tau : float
        Sampling time.
    excitation : {"uniform", "prbs", "multisine"}
        Excitation of the first trajectory.
    amplitude : float
        Input amplitude (uniform in ``[-a, a]``, PRBS ``+-a``, multisine peak about ``a``).
    x0_amplitude : float
        Initial state drawn uniformly in ``[-x0_amplitude, x0_amplitude]^n`` (shared by both runs).
    internal_input : {"zero", "random"}
        Internal input injected during collection.
    internal_amplitude : float
        Amplitude of the random internal input.
    derivative : {"exact", "forward", "central", "savgol", "tv"}
        Exact derivative samples (the paper's noise-free case) or estimates from the sampled
        states (Remark 2): forward differences (consistent with the zero-order-held input over
        each interval), central differences, a Savitzky-Golay smoothing differentiator, or
        total-variation regularised differentiation (:mod:`ddism_lab.derivatives`; weight from
        the discrepancy principle, or ``tv_weight``).
        Central and Savitzky-Golay estimates straddle the input's switching instants, so with a
        held input they carry an O(1) bias at each switch; they pay off with noisy states.
    substeps : int
        RK4 steps per sampling interval.
    prbs_hold : int
        Samples a PRBS level is held.
    noise_std : float
        Standard deviation of additive Gaussian measurement noise on the sampled states (and on
        the derivative samples when ``derivative="exact"``); 0 is the paper's noise-free case.
    savgol_window, savgol_order : int
        Window length (odd) and polynomial order of the Savitzky-Golay differentiator.
    tv_weight : float or None
        ``derivative="tv"``: fixed weight ``lambda`` of ``TV(x')``; None chooses it from the
        data by the discrepancy principle (:mod:`ddism_lab.derivatives`).
    tv_noise : float or None
        ``derivative="tv"``: known noise standard deviation of the sampled states for the
        discrepancy principle; None estimates it from the samples.
    precision : {"auto", "extended", "float64"}
        Arithmetic of the exact derivative samples ``X^+ = f(X) + B U + D W``. The states are
        float64 samples; ``extended`` evaluates ``X^+`` at them in ``np.longdouble`` (about
        1e-19 relative rounding instead of 1e-16), and the designer then forms ``Delta``,
        ``E``, ``G``, ``K_i`` and ``F_i`` in the same precision (see
        :func:`ddism_lab.design.iss.refine_gains`). This matters only where ``Z(x)`` is huge:
        from the paper's ``x(0)`` in ``[-5e5, 5e5]`` the data rounding of ``E`` times ``|G_i|``
        times ``x1**2 = 2.5e11`` is the sliding variable's mismatch (README, "Known limits").
        ``auto`` is ``extended`` with ``derivative="exact"`` and no noise on a platform whose
        ``np.longdouble`` is wider than float64, else ``float64``.
    experiments : int
        Number of experiment pairs whose samples are stacked into the ``T`` columns (the
        paper's single pair is 1). Pair ``j`` starts from its own random ``x0_j`` (shared by its
        excited and zero-input runs) and lasts ``ceil(T / experiments)`` samples. Still the
        paper's method: Lemma 1 and Theorem 2 use the data only through the sample-wise
        equations ``x_dot(t_k) = A Z(x(t_k)) + B u(t_k) + D w(t_k)`` (eqs. ``data_ct``), which
        hold for every column whichever trajectory it comes from, and through the ranks of
        ``Delta_i``, ``bar Delta_i`` (Remark 3). Several short pairs help where one long pair
        cannot: a zero-input trajectory on an invariant set (a torque-free rigid body keeps two
        invariants, so ``bar Delta_i`` is rank-deficient whatever ``T``) or an open loop that
        escapes over a long horizon. Algorithm 1 raises it by itself when it sees either case.
    source : {"plant", "recorded"}
        ``plant`` collects by simulating the plant group (the default); ``recorded`` reads the
        trajectories from ``path`` instead (:mod:`ddism_lab.recorded`, README "Your own data").
    path : str or list of str
        Recorded data (Parquet, CSV or MCAP files, or a folder of them); later files replace
        earlier ones per subsystem. Used with ``source="recorded"``.
    x0_tol : float
        Tolerance on the shared initial state of the two recorded experiments (Lemma 1):
        ``|x(t0) - bar x(t0)|_inf <= x0_tol (1 + |x(t0)|_inf)``.
    export : bool
        Write the collected data to ``<run>/data.parquet`` in the recorded-data format (the
        pipeline hands the workers the folder of their parts here instead of ``True``).
    mcap : mapping or None
        How MCAP topics map to subsystems (see :mod:`ddism_lab.recorded.readers`).
    """

    T: int = 10
    tau: float = 0.01
    excitation: str = "uniform"
    amplitude: float = 100.0
    x0_amplitude: float = 3.0
    internal_input: str = "random"
    internal_amplitude: float = 1.0
    derivative: str = "exact"
    substeps: int = 2
    prbs_hold: int = 1
    noise_std: float = 0.0
    savgol_window: int = 7
    savgol_order: int = 3
    precision: str = "auto"
    experiments: int = 1
    tv_weight: float | None = None
    tv_noise: float | None = None
    source: str = "plant"
    path: Any = None
    x0_tol: float = 1e-6
    export: Any = False
    mcap: Any = None

    def __post_init__(self) -> None:
        if self.source not in ("plant", "recorded") or (
            self.source == "recorded" and not self.path
        ):
            raise DataError(
                f"data.source={self.source!r}: choose plant, or recorded with data.path=<file>"
            )
        if not isinstance(self.T, int | np.integer) or self.T < 2:
            raise DataError(f"data.T must be an integer >= 2, got {self.T!r}")
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise DataError(f"data.tau must be a positive number, got {self.tau!r}")
        if self.excitation not in EXCITATIONS:
            raise DataError(f"data.excitation={self.excitation!r}; choose one of {EXCITATIONS}")
        if self.derivative not in DERIVATIVES:
            raise DataError(f"data.derivative={self.derivative!r}; choose one of {DERIVATIVES}")
        if self.internal_input not in INTERNAL_INPUTS:
            raise DataError(
                f"data.internal_input={self.internal_input!r}; choose one of {INTERNAL_INPUTS}"
            )
        for name in ("amplitude", "x0_amplitude", "internal_amplitude"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise DataError(f"data.{name} must be a finite number >= 0, got {v!r}")
        if not isinstance(self.substeps, int | np.integer) or self.substeps < 1:
            raise DataError(f"data.substeps must be an integer >= 1, got {self.substeps!r}")
        if self.prbs_hold < 1:
            raise DataError(f"data.prbs_hold must be >= 1, got {self.prbs_hold!r}")
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise DataError(f"data.noise_std must be a finite number >= 0, got {self.noise_std!r}")
        if self.precision not in PRECISIONS:
            raise DataError(f"data.precision={self.precision!r}; choose one of {PRECISIONS}")
        if self.precision == "extended" and self.derivative != "exact":
            raise DataError(
                f"data.precision=extended applies to exact derivative samples only, but "
                f"data.derivative={self.derivative!r}; use data.precision=float64 (or auto)"
            )
        for name in ("tv_weight", "tv_noise"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise DataError(f"data.{name} must be null or a finite number >= 0, got {v!r}")
        if self.savgol_window < 3 or self.savgol_window % 2 == 0:
            raise DataError(
                f"data.savgol_window must be an odd integer >= 3, got {self.savgol_window!r}"
            )
        if not isinstance(self.experiments, int | np.integer) or not 1 <= self.experiments:
            raise DataError(f"data.experiments must be an integer >= 1, got {self.experiments!r}")
        if self.experiments > self.T:
            raise DataError(
                f"data.experiments={self.experiments} exceeds data.T={self.T}: every experiment "
                "pair needs at least one sample"
            )
        if not 1 <= self.savgol_order < self.savgol_window:
            raise DataError(
                f"data.savgol_order must be in [1, savgol_window), got {self.savgol_order!r}"
            )

    @property
    def extended(self) -> bool:
        """Whether the derivative samples are evaluated in ``np.longdouble`` (see ``precision``)."""
        if self.precision == "float64" or self.derivative != "exact":
            return False
        if self.precision == "extended":
            return True
        return HAS_EXTENDED and self.noise_std == 0

    @property
    def margins(self) -> tuple[int, int]:
        """Extra samples needed before and after the ``T`` used ones by the estimator."""
        if self.derivative in ("forward", "tv"):
            return 0, 1
        if self.derivative == "central":
            return 1, 1
        if self.derivative == "savgol":
            h = (self.savgol_window - 1) // 2
            return h, h
        return 0, 0


@dataclass
class Dataset:
    """The designer's view of a shard of ``S`` subsystems: data and known matrices only.

    All arrays have a leading shard axis. Samples are columns, as in the paper.

    Attributes
    ----------
    U : (S, m, T)  excited input samples ``U_i`` (eq. ``Ii``)
    X, Xdot : (S, n, T)  states ``X_i`` and derivatives ``X_i^+`` (eqs. ``Si``, ``Sip``)
    W : (S, p, T)  internal inputs over the actual senders only (eq. ``Wi``)
    Xbar, Xdotbar, Wbar : zero-input trajectory (``bar U_i = 0``)
    D : (S, n, p)  known internal-input matrix restricted to the senders (zero-padded)
    D_norm : (S,)  induced 2-norm of the full ``D_i`` (``rho_i = ||D_i||^2 / mu_i``)
    gamma_bound : (S,)  known perturbation bounds ``Gamma_i``
    index : (S,)  global subsystem indices
    """

    U: np.ndarray
    X: np.ndarray
    Xdot: np.ndarray
    W: np.ndarray
    Xbar: np.ndarray
    Xdotbar: np.ndarray
    Wbar: np.ndarray
    D: np.ndarray
    D_norm: np.ndarray
    gamma_bound: np.ndarray
    index: np.ndarray

    def __post_init__(self) -> None:
        S, n, T = np.shape(self.X) if np.ndim(self.X) == 3 else (None, None, None)
        if S is None:
            raise DataError(f"Dataset.X must have shape (S, n, T), got {np.shape(self.X)}")
        m = np.shape(self.U)[1] if np.ndim(self.U) == 3 else -1
        p = np.shape(self.D)[2] if np.ndim(self.D) == 3 else -1
        expected = {
            "U": (S, m, T),
            "Xdot": (S, n, T),
            "Xbar": (S, n, T),
            "Xdotbar": (S, n, T),
            "W": (S, p, T),
            "Wbar": (S, p, T),
            "D": (S, n, p),
            "D_norm": (S,),
            "gamma_bound": (S,),
            "index": (S,),
        }
        for name, shape in expected.items():
            got = np.shape(getattr(self, name))
            if got != shape or m < 1:
                raise DataError(
                    f"Dataset.{name} has shape {got}, expected {shape} "
                    f"(S={S} subsystems, n={n} states, m={m} inputs, p={p} internal inputs, "
                    f"T={T} samples)"
                )

    @property
    def n_subsystems(self) -> int:
        """Shard size ``S``."""
        return self.X.shape[0]

    @property
    def n_states(self) -> int:
        """States per subsystem ``n``."""
        return self.X.shape[1]

    @property
    def n_inputs(self) -> int:
        """Inputs per subsystem ``m``."""
        return self.U.shape[1]

    @property
    def n_samples(self) -> int:
        """Samples per trajectory ``T``."""
        return self.X.shape[2]

    @property
    def dtype(self) -> np.dtype:
        """Working precision of the derivative samples (float64, or longdouble if extended)."""
        return np.result_type(self.Xdot.dtype, np.float64)

    def DW(self) -> np.ndarray:
        """``D_i W_i`` for the excited trajectory, shape (S, n, T), in :attr:`dtype`."""
        return _dw(self.D, self.W, self.dtype)

    def DWbar(self) -> np.ndarray:
        """``D_i bar W_i`` for the zero-input trajectory, shape (S, n, T), in :attr:`dtype`."""
        return _dw(self.D, self.Wbar, self.dtype)

    def take(self, rows: Sequence[int] | np.ndarray) -> Dataset:
        """The sub-dataset of the given shard rows."""
        rows = np.asarray(rows, dtype=int)
        return Dataset(**{k: getattr(self, k)[rows] for k in self.__dataclass_fields__})

    def nbytes(self) -> int:
        """Bytes held by the arrays."""
        return int(sum(getattr(self, k).nbytes for k in self.__dataclass_fields__))


def _dw(D: np.ndarray, W: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """``D W`` per subsystem in the given precision (the same operation plant- and design-side)."""
    return np.einsum("snp,spt->snt", D.astype(dtype, copy=False), W.astype(dtype, copy=False))


def subsystem_rng(seed: int, index: int, round_: int = 0) -> np.random.Generator:
    """Random generator of subsystem ``index`` in collection round ``round_``.

    Derived from one root seed and the subsystem's index only, so every number is
    the same whatever the shard size, the number of jobs or the backend.

    Examples
    --------
    >>> a = subsystem_rng(7, 3).uniform()
    >>> b = subsystem_rng(7, 3).uniform()
    >>> a == b
    True
    """
    return np.random.default_rng(
        np.random.SeedSequence(int(seed), spawn_key=(int(round_), int(index)))
    )


# numpy's SeedSequence (bit_generator.pyx) and PCG64 seeding constants
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_L, _MIX_R = 0xCA01F9DD, 0x4973F715
_M32, _M128 = 0xFFFFFFFF, (1 << 128) - 1
_PCG_MULT = (2549297995355413924 << 64) + 4865540595714422341


def _words(v: int) -> list[int]:
    """``SeedSequence``'s uint32 words of a non-negative int (least significant first)."""
    out = [v & _M32]
    v >>= 32
    while v:
        out.append(v & _M32)
        v >>= 32
    return out


def _pcg64_states(seed: int, index: np.ndarray, round_: int) -> list[tuple[int, int]]:
    """PCG64 ``(state, inc)`` of :func:`subsystem_rng` for every index, hashed at once.

    ``SeedSequence(seed, spawn_key=(round_, i))`` followed by ``PCG64``'s seeding, the same
    uint32 operations vectorised over the indices (the hash constant evolves alike for all);
    tests/test_data.py holds it to numpy's generators.
    """
    idx = np.asarray(index, np.int64)
    run = _words(int(seed))
    run += [0] * (4 - len(run))  # a spawn key is given: the entropy is padded to the pool
    ent = [np.full(idx.size, w, np.uint32) for w in run + _words(int(round_))]
    ent.append((idx & _M32).astype(np.uint32))
    hc = [_INIT_A]

    def hashmix(v: np.ndarray) -> np.ndarray:
        v = v ^ np.uint32(hc[0])
        hc[0] = (hc[0] * _MULT_A) & _M32
        v = v * np.uint32(hc[0])
        return v ^ (v >> np.uint32(16))

    def mix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r = np.uint32(_MIX_L) * x - np.uint32(_MIX_R) * y
        return r ^ (r >> np.uint32(16))

    pool = [hashmix(ent[i]) for i in range(4)]
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    for e in ent[4:]:
        for i_dst in range(4):
            pool[i_dst] = mix(pool[i_dst], hashmix(e))
    h = _INIT_B
    words = []
    for k in range(8):  # generate_state(4, uint64): 8 words, little-endian pairs
        h2 = (h * _MULT_B) & _M32
        v = (pool[k % 4] ^ np.uint32(h)) * np.uint32(h2)
        words.append((v ^ (v >> np.uint32(16))).astype(np.uint64))
        h = h2
    val = [words[2 * j] | (words[2 * j + 1] << np.uint64(32)) for j in range(4)]
    out = []
    for s0, s1, i0, i1 in zip(*(v.tolist() for v in val), strict=True):
        inc = ((((i0 << 64) | i1) << 1) | 1) & _M128
        # pcg_setseq_128_srandom_r: state 0, one step (state = inc), + initstate, one step
        st = (((inc + ((s0 << 64) | s1)) & _M128) * _PCG_MULT + inc) & _M128
        out.append((st, inc))
    return out


def subsystem_rngs(seed: int, index: np.ndarray, round_: int = 0):
    """:func:`subsystem_rng` of every index in turn, as one reused generator re-seeded.

    Yields a :class:`numpy.random.Generator` whose stream is that of ``subsystem_rng(seed, i,
    round_)`` for each ``i`` of ``index`` (the same numbers; valid until the next one is
    yielded). Cheaper than a new ``SeedSequence``, bit generator and generator per subsystem.
    """
    idx = np.asarray(index, np.int64)
    if idx.size and (idx.min() < 0 or idx.max() > _M32 or int(seed) < 0 or int(round_) < 0):
        for i in idx:  # outside the vectorised hash's domain
            yield subsystem_rng(seed, int(i), round_)
        return
    bg = np.random.PCG64(0)
    gen = np.random.Generator(bg)
    for st, inc in _pcg64_states(seed, idx, round_):
        bg.state = {
            "bit_generator": "PCG64",
            "state": {"state": st, "inc": inc},
            "has_uint32": 0,
            "uinteger": 0,
        }
        yield gen


def _excitation(rng: np.random.Generator, m: int, T: int, s: CollectionSettings) -> np.ndarray:
    a = s.amplitude
    if s.excitation == "uniform":
        return rng.uniform(-a, a, size=(m, T))
    if s.excitation == "prbs":
        n_levels = -(-T // s.prbs_hold)
        levels = rng.choice(np.array([-a, a]), size=(m, n_levels))
        return np.repeat(levels, s.prbs_hold, axis=1)[:, :T]
    # multisine: K harmonics of the record length with random phases, peak about a
    K = max(3, T // 2)
    k = np.arange(1, K + 1)
    phases = rng.uniform(0, 2 * np.pi, size=(m, K))
    tt = np.arange(T) / T
    sig = np.sin(2 * np.pi * k[None, :, None] * tt[None, None, :] + phases[:, :, None]).sum(1)
    return a * sig / np.sqrt(K / 2) / 1.5


#: vectorised drifts by (expressions, state names): see :func:`_drift`
_DRIFTS: dict[tuple, Any] = {}


def _drift(plant: Plant, X: np.ndarray) -> np.ndarray:
    """``plant.f(X)``, the same numbers, without the per-call checks of each expression.

    The collection evaluates ``f`` four times per RK4 step on small arrays, where
    :class:`~ddism_lab.expressions.Expression`'s argument validation costs more than the
    arithmetic. The validated expressions' numpy source (``Expression.to_source``, the same
    ufuncs as their evaluation) is compiled once into one function of the state columns.
    """
    key = (tuple(plant.spec.f), tuple(plant.state_names))
    fn = _DRIFTS.get(key)
    if fn is None:
        exprs = compile_expressions(plant.spec.f, plant.state_names, key=f"{plant.spec.key}.f")
        body = ", ".join(e.to_source("np") for e in exprs)
        fn = eval(f"lambda {', '.join(plant.state_names)}: ({body},)", {"np": np})  # noqa: S307
        _DRIFTS[key] = fn
    X = np.asarray(X)
    X = X if X.dtype == np.longdouble else np.asarray(X, dtype=float)
    with np.errstate(all="ignore"):
        vals = fn(*(X[..., k] for k in range(X.shape[-1])))
    out = np.empty(X.shape[:-1] + (len(vals),), X.dtype)
    for k, v in enumerate(vals):
        out[..., k] = v  # a constant expression broadcasts
    return out


def _rk4_hold(plant: Plant, x: np.ndarray, u: np.ndarray, dw: np.ndarray, h: float, steps: int):
    """Integrate ``x' = f(x) + B u + D w`` over ``steps`` RK4 steps with ``u, dw`` held."""
    forced = u @ plant.B.T + dw
    for _ in range(steps):
        k1 = _drift(plant, x) + forced
        k2 = _drift(plant, x + 0.5 * h * k1) + forced
        k3 = _drift(plant, x + 0.5 * h * k2) + forced
        k4 = _drift(plant, x + h * k3) + forced
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _simulate(plant: Plant, x0: np.ndarray, U: np.ndarray, DW: np.ndarray, s: CollectionSettings):
    """Sampled trajectory for a batch: x0 (S, n), U (S, m, K), DW (S, n, K) -> X (S, n, K)."""
    S, n = x0.shape
    K = U.shape[2]
    X = np.empty((S, n, K))
    X[:, :, 0] = x0
    x = x0
    h = s.tau / s.substeps
    with np.errstate(all="ignore"):
        for k in range(K - 1):
            x = _rk4_hold(plant, x, U[:, :, k], DW[:, :, k], h, s.substeps)
            X[:, :, k + 1] = x
    return X


def _rhs(plant: Plant, X: np.ndarray, U: np.ndarray, DW: np.ndarray) -> np.ndarray:
    """Exact ``f(x) + B u + D w`` at the samples; arrays (S, ., K)."""
    sw = lambda a: np.moveaxis(a, 1, 2)  # noqa: E731
    return sw(_drift(plant, sw(X)) + sw(U) @ plant.B.T + sw(DW))  # plant.nominal_rhs


def estimate_derivative(X: np.ndarray, settings: CollectionSettings) -> np.ndarray:
    """Derivative estimate along the last axis (Remark 2); same shape, edges invalid.

    ``forward``: ``(x_{k+1} - x_k) / tau``; ``central``: ``(x_{k+1} - x_{k-1}) / (2 tau)``;
    ``savgol``: Savitzky-Golay differentiator (least-squares polynomial of ``savgol_order``
    over ``savgol_window`` samples); ``tv``: total-variation regularised differentiation
    (:func:`ddism_lab.derivatives.tv_derivative`). A series (last axis) with NaN or inf states
    (the open loop blew up during collection) gets non-finite derivatives whatever the
    estimator (``savgol``: NaN over the whole series; scipy would raise), so its subsystem is
    reported ``data_invalid`` by the design instead of the shard being lost.
    """
    tau = settings.tau
    out = np.full_like(X, np.nan)
    if settings.derivative == "forward":
        out[..., :-1] = np.diff(X, axis=-1) / tau
    elif settings.derivative == "central":
        out[..., 1:-1] = (X[..., 2:] - X[..., :-2]) / (2 * tau)
    elif settings.derivative == "savgol":
        from scipy.signal import savgol_filter

        def sg(a: np.ndarray) -> np.ndarray:
            return savgol_filter(
                a,
                settings.savgol_window,
                settings.savgol_order,
                deriv=1,
                delta=tau,
                axis=-1,
                mode="interp",
            )

        # scipy refuses NaN/inf (a blown-up collection): such a series gets NaN derivatives,
        # as forward differences would give, and its subsystem is data_invalid (not a crash)
        good = np.isfinite(X).all(axis=-1)
        if good.all():
            out = sg(X)
        else:
            # the dtype savgol_filter returns (float32 stays, the rest becomes float64)
            dt = X.dtype if X.dtype in (np.float32, np.float64) else np.dtype(np.float64)
            out = np.full(X.shape, np.nan, dtype=dt)
            if good.any():
                out[good] = sg(X[good])
    elif settings.derivative == "tv":
        from ddism_lab.derivatives import tv_derivative

        out = tv_derivative(X, tau, noise=settings.tv_noise, weight=settings.tv_weight)
    else:
        raise DataError(f"no estimator for data.derivative={settings.derivative!r}")
    return out


def collect_trajectories(
    plant: Plant,
    settings: CollectionSettings,
    index: np.ndarray,
    D: np.ndarray,
    D_norm: np.ndarray,
    *,
    seed: int,
    round_: int = 0,
    record: dict | None = None,
) -> Dataset:
    """Collect the two trajectories of every subsystem of a shard (eqs. ``data_ct``, ``PD``).

    Parameters
    ----------
    plant : Plant
        True dynamics of the shard's class (simulator-side only).
    settings : CollectionSettings
        Horizon, sampling, excitation and derivative estimator.
    index : ndarray of int, shape (S,)
        Global indices of the shard's subsystems (they seed the per-subsystem generators).
    D : ndarray, shape (S, n, p)
        Internal-input matrices over the senders (zero-padded to a common ``p``).
    D_norm : ndarray, shape (S,)
        Induced norms of the full ``D_i``.
    seed : int
        Root seed.
    round_ : int
        Algorithm 1 round (a new round draws new data).
    record : dict, optional
        Receives the full records (``X, Xbar, U, W, Wbar`` over all ``T + margins`` samples) for
        :mod:`ddism_lab.recorded`'s export.

    Returns
    -------
    Dataset
        Samples of both trajectories plus the known matrices.
    """
    index = np.asarray(index, dtype=np.int64)
    S = index.shape[0]
    n, m = plant.n_states, plant.n_inputs
    D = np.asarray(D, dtype=float)
    if D.shape[:2] != (S, n) or D.ndim != 3:
        raise DataError(f"D has shape {D.shape}, expected (S, n, p) = ({S}, {n}, p)")
    p = D.shape[2]
    T = int(settings.T)
    k_exp = int(settings.experiments)
    L = -(-T // k_exp)  # samples per experiment pair (the last pairs' tails are dropped)
    lead, tail = settings.margins
    K = L + lead + tail
    SK = S * k_exp  # trajectories: subsystem r, experiment j at row r * k_exp + j
    x0 = np.empty((SK, n))
    U = np.empty((SK, m, K))
    W = np.zeros((SK, p, K))
    Wbar = np.zeros((SK, p, K))
    noise = settings.noise_std > 0
    if noise:
        nX = np.empty((SK, n, K))
        nXbar = np.empty((SK, n, K))
        nD = np.empty((SK, n, L))
        nDbar = np.empty((SK, n, L))
    # each subsystem draws w_i over its own senders only (the n-blocks of D_i up to its last
    # nonzero one, as recorded.sender_width), not over the shard's zero-padded width: the draws
    # after W (bar W, noise) then do not depend on which subsystems share the shard
    width = np.zeros(S, np.int64)
    if p:
        used = np.abs(D).max(axis=1) > 0  # (S, p)
        last = np.where(used.any(axis=1), p - 1 - np.argmax(used[:, ::-1], axis=1), -1)
        width = np.minimum(n * ((last + n) // n), p)
    rand_w = settings.internal_input == "random"
    amps = (settings.x0_amplitude, settings.amplitude, settings.internal_amplitude)
    # uniform excitation: each experiment's x0, U, W, bar W in one draw of the same doubles
    # (uniform(-a, a) is -a + (a + a) * random() draw by draw), scaled below for the shard
    batched = settings.excitation == "uniform" and all(np.isfinite(2.0 * a) for a in amps)
    nw = (width if rand_w else np.zeros(S, np.int64)) * K  # W entries per experiment
    if batched:
        buf = np.empty((SK, n + m * K + 2 * int(nw.max(initial=0))))
    for r, rng in enumerate(subsystem_rngs(seed, index, round_)):
        pr = int(width[r])
        for j in range(k_exp):  # one experiment: the paper's draws in the paper's order
            q = r * k_exp + j
            if batched:
                rng.random(out=buf[q, : n + m * K + 2 * int(nw[r])])
            else:
                x0[q] = rng.uniform(-settings.x0_amplitude, settings.x0_amplitude, size=n)
                U[q] = _excitation(rng, m, K, settings)
                if rand_w and pr:
                    a = settings.internal_amplitude
                    W[q, :pr] = rng.uniform(-a, a, size=(pr, K))
                    Wbar[q, :pr] = rng.uniform(-a, a, size=(pr, K))
            if noise:  # drawn last, so noise-free data are the same with or without this option
                nX[q], nXbar[q] = rng.standard_normal((2, n, K))
                nD[q], nDbar[q] = rng.standard_normal((2, n, L))
    if batched:
        a0, au, aw = amps
        x0[:] = -a0 + (a0 - -a0) * buf[:, :n]
        U[:] = -au + (au - -au) * buf[:, n : n + m * K].reshape(SK, m, K)
        off = n + m * K
        widths = np.repeat(width if rand_w else np.zeros(S, np.int64), k_exp)
        for pr in np.unique(widths[widths > 0]):
            rows, c = np.flatnonzero(widths == pr), int(pr) * K
            W[rows, :pr] = -aw + (aw - -aw) * buf[rows, off : off + c].reshape(-1, pr, K)
            Wbar[rows, :pr] = -aw + (aw - -aw) * buf[rows, off + c : off + 2 * c].reshape(-1, pr, K)
    Dk = np.repeat(D, k_exp, axis=0)
    DW = np.einsum("snp,spt->snt", Dk, W)
    DWbar = np.einsum("snp,spt->snt", Dk, Wbar)
    # both trajectories in one batch (the integration is row by row: the same numbers as two
    # calls, at half the per-step overhead)
    both = _simulate(
        plant,
        np.concatenate([x0, x0]),
        np.concatenate([U, np.zeros_like(U)]),
        np.concatenate([DW, DWbar]),
        settings,
    )
    Xfull, Xbarfull = both[:SK], both[SK:]
    win = slice(lead, lead + L)
    if settings.derivative == "exact":
        # exact samples of f at the (float64) sampled states; in extended precision when asked,
        # so the data equations X^+ = A Z(X) + B U + D W hold to ~1e-19 (precision docstring)
        dt = np.longdouble if settings.extended else np.float64
        Xw, Xbw = Xfull[:, :, win].astype(dt), Xbarfull[:, :, win].astype(dt)
        with np.errstate(all="ignore"):
            Xdot = _rhs(plant, Xw, U[:, :, win].astype(dt), _dw(Dk, W[:, :, win], dt))
            Xdotbar = _rhs(plant, Xbw, np.zeros((SK, m, L), dt), _dw(Dk, Wbar[:, :, win], dt))
        if noise:
            Xdot = Xdot + settings.noise_std * nD
            Xdotbar = Xdotbar + settings.noise_std * nDbar
    if noise:  # measured states
        Xfull = Xfull + settings.noise_std * nX
        Xbarfull = Xbarfull + settings.noise_std * nXbar
    if settings.derivative != "exact":
        Xdot = estimate_derivative(Xfull, settings)[:, :, win]
        Xdotbar = estimate_derivative(Xbarfull, settings)[:, :, win]

    def stack(a: np.ndarray) -> np.ndarray:
        """(S * k, rows, L) -> (S, rows, T): the pairs' samples side by side, first T kept."""
        if k_exp == 1:
            return a
        rows = a.shape[1]
        a = a.reshape(S, k_exp, rows, L).transpose(0, 2, 1, 3).reshape(S, rows, k_exp * L)
        return np.ascontiguousarray(a[:, :, :T])

    if record is not None and k_exp == 1:
        record.update(X=Xfull, Xbar=Xbarfull, U=U, W=W, Wbar=Wbar, lead=lead)
    U, W, Wbar = stack(U[:, :, win]), stack(W[:, :, win]), stack(Wbar[:, :, win])
    X, Xbar = stack(Xfull[:, :, win]), stack(Xbarfull[:, :, win])
    Xdot, Xdotbar = stack(Xdot), stack(Xdotbar)
    if record is not None and k_exp > 1:
        # several experiment pairs: the stacked samples (no estimator margins; the export's
        # time column is then a sample index, and only exact derivative samples re-read well)
        record.update(X=X, Xbar=Xbar, U=U, W=W, Wbar=Wbar, lead=0, experiments=k_exp)
    return Dataset(
        U=U,
        X=X,
        Xdot=Xdot,
        W=W,
        Xbar=Xbar,
        Xdotbar=Xdotbar,
        Wbar=Wbar,
        D=D,
        D_norm=np.asarray(D_norm, dtype=float).reshape(S),
        gamma_bound=np.full(S, plant.spec.gamma_bound),
        index=index,
    )
