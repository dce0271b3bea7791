"""The named interface of the engines: what one call of ``advance`` receives.

Every engine (the generated numba kernel and the numpy reference) is called with five named
bundles. The generated kernel takes their fields as separate arguments, in this order, named
after the fields (``_X``, ``_PR``, ``_rec_x``, ``_step0``, ``_dt``, ...; see
:func:`kernel_arguments`): this module is the one place where the interface is spelled out.

* :class:`State` - the evolving arrays (states, transient function, held input, scratch);
* :class:`DesignArrays` - the per-subsystem design and the interconnection, in storage order;
* :class:`Records` - the output buffers of one streamed block;
* :class:`Window` - which steps this call advances;
* :class:`Schedule` - the fixed settings of the run (sampling, perturbation, step sizes).

Examples
--------
>>> kernel_arguments()[:3], kernel_arguments()[-2:]
(['_X', '_Xn', '_XA'], ['_t_step', '_a2a_weight'])
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "ACC_SLOTS",
    "AGGREGATES",
    "DesignArrays",
    "Records",
    "Schedule",
    "State",
    "Window",
    "kernel_arguments",
]

#: Recorded network-wide aggregates, in the column order of :attr:`Records.agg`.
AGGREGATES = ("V", "norm_x", "max_abs_x", "max_abs_sigma", "u_rms")

#: Slots of :attr:`State.acc` (accumulated over the whole run).
ACC_SLOTS = (
    "max_sigma2_after_first_sample",
    "max_sigma2",
    "sum_u2",
    "tail_sum_x2",
    "tail_count",
    "max_gamma2",
    "max_mismatch2",
)


class State(NamedTuple):
    """Arrays that evolve during the run (updated in place by the engines).

    ``X`` (storage order) is the state at the current step; ``Xn``, ``XA``, ``XB``, ``Acc`` are
    scratch of the integrator; ``Zeta`` the transient function, ``U`` the held input (``Us`` its ``u*`` part), ``Zd`` the held
    rate ``C (F Z + D w)`` of ``-zeta``, ``G``
    the held random perturbation, ``CPH``/``SPH`` the cosines/sines of the sine phases, ``S``
    the all-to-all sums, ``gg`` the x-free perturbation values of the step, ``part`` the
    per-chunk partial reductions, ``acc`` the run accumulators (:data:`ACC_SLOTS`) and ``key``
    the random stream key.
    """

    X: np.ndarray
    Xn: np.ndarray
    XA: np.ndarray
    XB: np.ndarray
    Acc: np.ndarray
    Zeta: np.ndarray
    U: np.ndarray
    Us: np.ndarray
    Zd: np.ndarray
    G: np.ndarray
    CPH: np.ndarray
    SPH: np.ndarray
    S: np.ndarray
    gg: np.ndarray
    part: np.ndarray
    acc: np.ndarray
    key: np.ndarray


class DesignArrays(NamedTuple):
    """Per-subsystem rows in storage order and the interconnection.

    ``PR`` packs ``K_i``, ``C_i F_i``, ``C_i`` and ``Theta_i`` per row (offsets from the class
    spec's layout; rows of a narrower class are zero-padded), ``P`` is ``P_i`` flattened.
    The coupling: with a pattern (one class) ``indptr``/``indices``/``weights`` are the
    in-edges (CSR over storage rows); with a matrix (several classes) they are the CSR rows
    of ``D`` over the stacked states, ``indices``/``comps`` the (storage row, component) of
    each entry and ``sbase[i]`` the stacked index of row ``i``'s first state. ``bounds`` are
    the row ranges of the classes (``[0, N]`` for one), ``gid`` the subsystem index of each
    row (random streams are keyed by it) and ``rep_slot`` the recorded slot of each row (-1:
    not recorded).
    """

    PR: np.ndarray
    P: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    comps: np.ndarray
    sbase: np.ndarray
    bounds: np.ndarray
    gid: np.ndarray
    rep_slot: np.ndarray


class Records(NamedTuple):
    """Output buffers of one block: representatives' ``x``, ``sigma``, ``u``, the aggregates
    (:data:`AGGREGATES`) and the step index of every recorded step."""

    x: np.ndarray
    sigma: np.ndarray
    u: np.ndarray
    agg: np.ndarray
    step: np.ndarray

    @classmethod
    def empty(cls, n_rec: int, n_rep: int, n: int, m: int) -> Records:
        """Zeroed buffers for ``n_rec`` recorded steps of ``n_rep`` representatives."""
        return cls(
            x=np.zeros((n_rec, n_rep, n)),
            sigma=np.zeros((n_rec, n_rep, m)),
            u=np.zeros((n_rec, n_rep, m)),
            agg=np.zeros((n_rec, len(AGGREGATES))),
            step=np.zeros(n_rec, np.int64),
        )


class Window(NamedTuple):
    """The steps one call advances: ``n_steps`` steps from step ``step0``; with
    ``record_final`` (0 or 1) the state after the last one is recorded too."""

    step0: int
    n_steps: int
    record_final: int


class Schedule(NamedTuple):
    """Fixed settings of a run.

    Attributes
    ----------
    k_final : int
        Index of the last step (always recorded).
    control_every : int
        Integration steps per controller sample (``h / dt``).
    decimate : int
        Record every ``decimate``-th step.
    ism : bool
        Whether the ISM law and the transient function run.
    all_to_all : bool
        Coupling by the all-to-all operator (``a2a_weight``) instead of the CSR edges.
    perturbation : int
        Code of the perturbation kind (index in :data:`~.settings.PERTURBATIONS`).
    hold : int
        Steps a random perturbation is held.
    first_sigma : int
        First step counted in ``max |sigma|`` after the first sample.
    tail : int
        First step of the last simulated second (RMS window).
    chunk : int
        Rows per chunk of the (parallel) reductions.
    dt, h, phi : float
        Integration step, control period, boundary layer.
    amplitude : ndarray
        Per-component perturbation amplitude of each class.
    omega, t_step : float
        Sine frequency, step switch-on time.
    a2a_weight : float
        Weight of the all-to-all coupling.
    """

    k_final: int
    control_every: int
    decimate: int
    ism: bool
    all_to_all: bool
    perturbation: int
    hold: int
    first_sigma: int
    tail: int
    chunk: int
    dt: float
    h: float
    phi: float
    amplitude: np.ndarray
    omega: float
    t_step: float
    a2a_weight: float


def kernel_arguments() -> list[str]:
    """The generated kernel's argument names, in call order (``State``, ``DesignArrays``,
    ``Records`` with the prefix ``_rec_``, ``Window``, ``Schedule``)."""
    return (
        [f"_{f}" for f in State._fields]
        + [f"_{f}" for f in DesignArrays._fields]
        + [f"_rec_{f}" for f in Records._fields]
        + [f"_{f}" for f in Window._fields]
        + [f"_{f}" for f in Schedule._fields]
    )
