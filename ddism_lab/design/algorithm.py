"""Algorithm 1: per-subsystem design, verification, composition and "collect again".

:func:`design_dataset` runs steps 3-11 of Algorithm 1 for a shard of subsystems whose data
are given; :func:`run_algorithm1` drives the rounds: subsystems whose data, SDP or verification
failed, and those that bind a failed composition, are collected again (new excitation, longer
``T``) for a bounded number of rounds. Data collection is injected as a callback so that this
package never touches the plant.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ddism_lab.design.compose import NetworkCertificate
from ddism_lab.design.ism import (
    ISMSettings,
    b_disagreement,
    design_ism_batch,
    ism_margin_batch,
    noise_level,
    precision_prescreen,
    sliding_mismatch_bound,
)
from ddism_lab.design.iss import (
    ISSSettings,
    check_data_batch,
    data_matrices,
    in_region,
    pinv_from_svd,
    refine_gains,
    solve_iss_batch,
)
from ddism_lab.design.status import HINTS, Status
from ddism_lab.design.verify import CHECKS, VerifySettings, verify_batch

__all__ = [
    "DesignSettings",
    "DesignBlock",
    "CollectionPlan",
    "design_dataset",
    "run_algorithm1",
    "design_summary",
    "STAGES",
]

STAGES = ("data", "sdp", "ism", "verify")
SCALARS = (
    "alpha1",
    "alpha2",
    "rho",
    "kappa",
    "mu",
    "Theta",
    "theta_bound",
    "cond_delta",
    "cond_delta_bar",
    "rank_delta",
    "rank_delta_bar",
    "res_data",
    "res_data_bar",
    *CHECKS,
    "ism_margin",
    "mismatch_pred",
    "max_abs_K",
    "max_abs_K1",
    "fastest_mode",
    "euler_margin",
)


@dataclass(frozen=True)
class DesignSettings:
    """All design settings of Algorithm 1.

    Parameters
    ----------
    iss, ism, verify
        Theorem 2, Lemmas 1/3 and the a-posteriori checks.
    max_rounds : int
        Rounds of "collect again".
    T_growth : float
        Factor on ``T`` where a longer horizon is what the data need.
    T_min : int
        Smallest ``T`` Algorithm 1 starts from: ``z_i + m_i`` (Lemma 1's ``[Delta; U]`` needs
        full row rank, so ``T >= z_i + m_i``; the config sets it from the dictionary and the
        plant's inputs); round 0 uses ``max(data.T, T_min)``.
    max_experiments : int
        Cap on the experiment pairs a re-collection may stack (``data.experiments``).
    recollect_binding : bool
        All verified, Theorem 3 fails: collect the binding ones again (False: exact data, where
        it cannot help, and ``design.kappa_fallback`` follows).
    """

    iss: ISSSettings = field(default_factory=ISSSettings)
    ism: ISMSettings = field(default_factory=ISMSettings)
    verify: VerifySettings = field(default_factory=VerifySettings)
    max_rounds: int = 5
    T_growth: float = 2.0
    T_min: int = 0
    max_experiments: int = 64
    recollect_binding: bool = True


@dataclass(frozen=True)
class CollectionPlan:
    """How Algorithm 1 asks for a subsystem's next data (beside ``T``).

    ``experiments`` experiment pairs stacked (``data.experiments``) and the excitation and
    initial-state amplitudes scaled by ``excitation_scale``. :meth:`apply` turns the data
    settings of a run into the re-collection's (any dataclass with ``experiments``,
    ``amplitude`` and ``x0_amplitude``), so this package never imports the data module.
    """

    experiments: int = 1
    excitation_scale: float = 1.0

    def apply(self, data_settings):
        """The data settings for this plan (``T`` set by the caller)."""
        import dataclasses

        base_k = int(getattr(data_settings, "experiments", 1))
        return dataclasses.replace(
            data_settings,
            experiments=int(min(max(base_k, self.experiments), data_settings.T)),
            amplitude=data_settings.amplitude * self.excitation_scale,
            x0_amplitude=data_settings.x0_amplitude * self.excitation_scale,
        )


#: per-subsystem array fields of a DesignBlock (leading axis S), the index first
ARRAY_FIELDS = ("index", "status", "verified", "P", "K", "F", "B_hat", "C", "round", "T")


@dataclass
class DesignBlock:
    """Compact per-subsystem results for a set of subsystems (leading axis S)."""

    index: np.ndarray
    status: np.ndarray
    verified: np.ndarray
    messages: list[str]
    scalars: dict[str, np.ndarray]
    P: np.ndarray
    K: np.ndarray
    F: np.ndarray
    B_hat: np.ndarray
    C: np.ndarray
    round: np.ndarray
    T: np.ndarray
    timings: dict[str, np.ndarray]
    #: next-round designs made at once by the worker (:func:`collect_ahead`): ``(plan key, block)``
    ahead: list = field(default_factory=list)

    @classmethod
    def empty(cls, index: np.ndarray, n: int, m: int, z: int) -> DesignBlock:
        """A block of S not-yet-designed subsystems."""
        S = len(index)
        nan = np.nan
        return cls(
            index=np.asarray(index, np.int64),
            status=np.full(S, int(Status.NOT_RUN), np.int8),
            verified=np.zeros(S, bool),
            messages=[""] * S,
            scalars={k: np.full(S, nan) for k in SCALARS},
            P=np.full((S, n, n), nan),
            K=np.full((S, m, z), nan),
            F=np.full((S, n, z), nan),
            B_hat=np.full((S, n, m), nan),
            C=np.full((S, m, n), nan),
            round=np.zeros(S, np.int16),
            T=np.zeros(S, np.int32),
            timings={k: np.zeros(S) for k in STAGES},
        )

    def __len__(self) -> int:
        return len(self.index)

    @property
    def ok(self) -> np.ndarray:
        """Certified and verified."""
        return (self.status == int(Status.CERTIFIED)) & self.verified

    def update(self, rows: np.ndarray, other: DesignBlock) -> None:
        """Overwrite ``rows`` of this block with ``other`` (same length as ``rows``)."""
        rows = np.asarray(rows)
        for name in ARRAY_FIELDS[1:]:  # the index stays
            getattr(self, name)[rows] = getattr(other, name)
        for k in self.scalars:
            self.scalars[k][rows] = other.scalars[k]
        for k in self.timings:
            self.timings[k][rows] += other.timings[k]  # time adds up over Algorithm-1 rounds
        for r, msg in zip(rows, other.messages, strict=True):
            self.messages[int(r)] = msg

    def take(self, rows: np.ndarray) -> DesignBlock:
        """The block of ``rows`` (positions in this block); ``ahead`` is not carried."""
        rows = np.asarray(rows)
        return DesignBlock(
            **{name: getattr(self, name)[rows] for name in ARRAY_FIELDS},
            messages=[self.messages[int(r)] for r in rows],
            scalars={k: v[rows] for k, v in self.scalars.items()},
            timings={k: v[rows] for k, v in self.timings.items()},
        )

    @staticmethod
    def concat(blocks: list[DesignBlock]) -> DesignBlock:
        """Concatenate blocks (in the given order)."""
        b0 = blocks[0]
        return DesignBlock(
            **{name: np.concatenate([getattr(b, name) for b in blocks]) for name in ARRAY_FIELDS},
            messages=[m for b in blocks for m in b.messages],
            scalars={k: np.concatenate([b.scalars[k] for b in blocks]) for k in b0.scalars},
            timings={k: np.concatenate([b.timings[k] for b in blocks]) for k in b0.timings},
            ahead=[a for b in blocks for a in b.ahead],
        )

    def nbytes(self) -> int:
        """Bytes held by the numeric arrays."""
        arrs = [getattr(self, name) for name in ARRAY_FIELDS]
        arrs += [*self.scalars.values(), *self.timings.values()]
        return int(sum(a.nbytes for a in arrs))


#: factors on design.lmi_margin tried where only the LMI's re-check fails (see design_dataset)
MARGIN_RETRY = (1e2, 1e4)


def design_dataset(
    dataset,
    dictionary,
    kappa: np.ndarray,
    mu: np.ndarray,
    settings: DesignSettings,
    *,
    round_: int = 0,
    t_data: float = 0.0,
) -> DesignBlock:
    """Steps 3-11 of Algorithm 1 for every subsystem of a shard; never raises per subsystem.

    Where the a-posteriori check of eq. ``thm4`` alone fails (``lambda_max`` of the LMI with
    the returned numbers >= 0: the strict margin ``design.lmi_margin`` was eaten by the rounding
    of ``Y = Delta^+ [Phi; 0] + N Gamma``, which ``cond(Delta)`` amplifies), the same data are
    designed again with the margin raised by :data:`MARGIN_RETRY` before Algorithm 1 is asked
    to collect again; the certificate is still Theorem 2's, re-checked with the new numbers.

    Parameters
    ----------
    dataset : Dataset
        The shard's data (the designer's only view of the plant).
    dictionary : Dictionary
        Candidate basis ``Z_i`` (linear block first).
    kappa, mu : ndarray, shape (S,)
        ``kappa_i`` and ``mu_i``.
    settings : DesignSettings
    round_ : int
        Algorithm 1 round, recorded per subsystem.
    t_data : float
        Seconds spent collecting the shard's data (spread evenly over its subsystems).

    Returns
    -------
    DesignBlock
    """
    block = _design_dataset(dataset, dictionary, kappa, mu, settings, round_=round_, t_data=t_data)
    kappa, mu = np.asarray(kappa, float), np.asarray(mu, float)
    base = settings.iss.lmi_margin
    for factor in MARGIN_RETRY:
        lmi_only = (block.status == int(Status.VERIFICATION_FAILED)) & (
            block.scalars["lmi_max_eig"] >= 0
        )
        for k in ("res_thm1", "res_thm2", "res_thm3"):
            lmi_only &= block.scalars[k] <= settings.verify.eq_tol
        rows = np.flatnonzero(lmi_only)
        if rows.size == 0:
            break
        retry = dataclasses.replace(
            settings, iss=dataclasses.replace(settings.iss, lmi_margin=base * factor)
        )
        sub = _design_dataset(
            dataset.take(rows), dictionary, kappa[rows], mu[rows], retry, round_=round_
        )
        block.update(rows, sub)
    return block


def _design_dataset(
    dataset,
    dictionary,
    kappa: np.ndarray,
    mu: np.ndarray,
    settings: DesignSettings,
    *,
    round_: int = 0,
    t_data: float = 0.0,
) -> DesignBlock:
    """One pass of :func:`design_dataset` (no margin retry)."""
    S, n, m, T = dataset.n_subsystems, dataset.n_states, dataset.n_inputs, dataset.n_samples
    z = dictionary.n_features
    if dictionary.n_states != n:
        raise ValueError(
            f"dictionary has n_states={dictionary.n_states} but the data have n={n} states"
        )
    block = DesignBlock.empty(dataset.index, n, m, z)
    block.round[:] = round_
    block.T[:] = T
    sc = block.scalars
    sc["kappa"][:] = kappa
    sc["mu"][:] = mu
    kappa = np.asarray(kappa, float)
    mu = np.asarray(mu, float)
    tm = block.timings
    # step 3: Delta_i, bar Delta_i (eq. PD) and E = X+ - D W; richness and Lemma-1 checks
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        Delta_x, E_x = data_matrices(
            dictionary, dataset.X, dataset.Xdot, dataset.DW(), keep_precision=True
        )
        Deltabar, Ebar = data_matrices(dictionary, dataset.Xbar, dataset.Xdotbar, dataset.DWbar())
    # extended-precision data (data.precision): float64 copies for the solvers, the originals
    # for the refinement of G, K_i = U G and F_i = E G (see refine_gains)
    extended = Delta_x.dtype != np.float64
    Delta, E = Delta_x.astype(float, copy=False), E_x.astype(float, copy=False)
    fac: dict = {}  # thin SVDs of the checks, reused by the least squares below
    st, msgs, diag = check_data_batch(Delta, Deltabar, dataset.U, E, Ebar, settings.iss, fac)
    for k, v in diag.items():
        sc[k][:] = v
    block.status[:] = st
    block.messages = list(msgs)
    tm["data"][:] = (t_data + time.perf_counter() - t0) / max(S, 1)
    good = np.flatnonzero(st == int(Status.CERTIFIED))
    # steps 8-11 need the data only (Lemma 1 B_i, C_i, Theta_i of eq. Theta): before the SDP,
    # so that the precision screen can be predicted from the data alone
    t0 = time.perf_counter()
    region, ism_s = settings.ism.region, settings.ism
    prescreen = region > 0 and ism_s.prescreen and ism_s.theta_rule == "paper" and good.size
    ism_g = design_ism_batch(
        Delta[good],
        Deltabar[good],
        E[good],
        Ebar[good],
        dataset.U[good],
        dataset.gamma_bound[good],
        settings.ism,
        pinv_bar=_rows_pinv(fac, "Dbar", good),
        defer_check=bool(prescreen),  # the B_i check only for the rows the prescreen keeps
    )
    designed = good
    need_svd = prescreen or settings.iss.formulation == "eliminated"
    dsvd = _rows_of(fac["Delta"], good) if "Delta" in fac else _delta_svd(Delta[good], need_svd)
    if prescreen:
        good, ism_g = _prescreen(
            block, dictionary, Delta, E_x, dataset.gamma_bound, good, ism_g, settings.ism, dsvd
        )
        dsvd = _rows_of(dsvd, np.searchsorted(designed, good))
        if ism_g.deferred:
            ism_g.res_B = b_disagreement(
                Delta[good], Deltabar[good], E[good], Ebar[good], dataset.U[good], ism_g.B_hat
            )
    tm["ism"][designed] = (time.perf_counter() - t0) / max(designed.size, 1)
    # steps 4-7: Theorem 2 SDP -> P_i, K_i, alpha's, rho_i
    sc["rho"][:] = np.asarray(dataset.D_norm, float) ** 2 / mu
    iss = solve_iss_batch(
        Delta[good],
        E[good],
        dataset.U[good],
        n=n,
        kappa=kappa[good],
        mu=mu[good],
        D_norm=dataset.D_norm[good],
        settings=settings.iss,
        delta_svd=dsvd,
    )
    del dsvd
    tm["sdp"][good] = iss.t_sdp
    for j, r in enumerate(good):
        if iss.status[j] != int(Status.CERTIFIED):
            block.status[r], block.messages[r] = iss.status[j], iss.messages[j]
    sel = iss.status == int(Status.CERTIFIED)
    rows = good[sel]
    if rows.size == 0:
        return block
    sc["alpha1"][rows], sc["alpha2"][rows] = iss.alpha1[sel], iss.alpha2[sel]
    G, Y = iss.G[sel], iss.Y[sel]
    Dv, Ev = Delta[rows], E[rows]
    if extended:
        Dv, Ev = Delta_x[rows], E_x[rows]
        pinvA = None if iss.g2_pinv is None else iss.g2_pinv[sel]
        pinvD = _rows_pinv(fac, "DU", rows)
        G = refine_gains(
            Dv,
            Ev,
            G,
            n,
            U=dataset.U[rows],
            pinvA=pinvA,
            pinvD=None if pinvD is None else pinvD[:, :, :z],
        )
        Y = G[:, :, :n] @ iss.Phi[sel]  # G_1 = Y P
    block.P[rows] = iss.P[sel]
    # K = U G (proof of Theorem 2) and (X+ - D W) G, the data-based closed loop of eq.
    # lemma_closed used by eq. transient_new: both from the same G, rounded once at the end
    block.K[rows] = (dataset.U[rows] @ G).astype(float)
    block.F[rows] = (Ev @ G).astype(float)
    # steps 8-11 (designed above, before the SDP): Lemma 1 B_i, C_i, Theta_i (eq. Theta)
    ism = ism_g.take(sel)
    block.B_hat[rows], block.C[rows] = ism.B_hat, ism.C
    sc["Theta"][rows], sc["theta_bound"][rows] = ism.Theta, ism.theta_bound
    # a-posteriori verification with the returned numbers
    t0 = time.perf_counter()
    ok, vmsgs, checks = verify_batch(
        Dv,
        Ev,
        iss.Phi[sel],
        Y,
        G,
        kappa[rows],
        mu[rows],
        ism,
        settings.verify,
    )
    tm["verify"][rows] = (time.perf_counter() - t0) / rows.size
    for k, v in checks.items():
        sc[k][rows] = v
    block.verified[rows] = ok
    for j, r in enumerate(rows):
        if ism.status[j] != int(Status.CERTIFIED):
            block.status[r], block.messages[r] = ism.status[j], ism.messages[j]
            block.verified[r] = False
        elif not ok[j]:
            block.status[r], block.messages[r] = int(Status.VERIFICATION_FAILED), vmsgs[j]
    # usable gains (ISSSettings.spectral_rule): the nominal closed loop x' = F_1 x with the
    # data-based F_1 = E G_1; its fastest mode and the explicit-Euler margin of the step
    # 1 - max |1 + h lambda| (> 0: the step is stable for the closed loop), re-checked here
    K_r = block.K[rows]
    sc["max_abs_K"][rows] = np.abs(K_r).max(axis=(1, 2))
    sc["max_abs_K1"][rows] = np.abs(K_r[:, :, :n]).max(axis=(1, 2))
    with np.errstate(all="ignore"):
        lam = np.linalg.eigvals(np.nan_to_num(block.F[rows][:, :, :n]))
    sc["fastest_mode"][rows] = np.abs(lam).max(axis=1)
    iss_s = settings.iss
    if iss_s.step > 0:
        sc["euler_margin"][rows] = 1.0 - np.abs(1.0 + iss_s.step * lam).max(axis=1)
    omega = iss_s.omega
    if np.isfinite(omega) and iss_s.formulation == "eliminated":
        inside = in_region(lam, omega).all(axis=1)
        for j in np.flatnonzero(block.verified[rows] & ~inside):
            r = rows[j]
            block.verified[r] = False
            block.status[r] = int(Status.GAIN_EXCESSIVE)
            block.messages[r] = (
                f"the certified closed loop F_1 has modes outside the disk |lambda + w/2| <= "
                f"w/2, w = design.step_fraction / design.step = {omega:.4g} rad/s (fastest "
                f"|lambda|={sc['fastest_mode'][r]:.4g}); {HINTS[Status.GAIN_EXCESSIVE]}"
            )
    # Lemma 3's margin eta_i and, over the operating box ism.region, the predicted mismatch of
    # the data-based transient function (the data's rounding amplified by |G_i| and Z(x))
    t0 = time.perf_counter()
    sc["ism_margin"][rows] = ism_margin_batch(ism.CB, ism.Theta, dataset.gamma_bound[rows])
    if region > 0:
        noise = noise_level(sc["res_data"][rows], Ev, dictionary.n_features, m)
        pred = sliding_mismatch_bound(
            dictionary, Dv, Ev, G, block.F[rows], block.K[rows], ism.B_hat, ism.C, region, noise
        )
        sc["mismatch_pred"][rows] = pred
        if ism_s.theta_rule == "robust":
            # carry the mismatch into the gain (ISMSettings.theta_rule): eq. Theta's bound
            # Gamma |CB| / lambda_min plus region_safety * delta / lambda_min
            bound = ism.theta_bound + ism_s.region_safety * pred / ism.CB_min_eig
            sc["theta_bound"][rows] = bound
            sc["Theta"][rows] = (1.0 + ism_s.theta_margin) * bound
            sc["ism_margin"][rows] = ism_margin_batch(
                ism.CB, sc["Theta"][rows], dataset.gamma_bound[rows]
            )
        limit = sc["ism_margin"][rows] / ism_s.region_safety
        for j in np.flatnonzero(block.verified[rows] & ~((pred <= limit) & np.isfinite(pred))):
            r = rows[j]
            block.verified[r] = False
            block.status[r] = int(Status.PRECISION_LIMITED)
            block.messages[r] = (
                f"predicted sliding mismatch {pred[j]:.3g} over |x| <= ism.region={region:g} "
                f"exceeds eta_i / ism.region_safety = {limit[j]:.3g} (cond(Delta)="
                f"{sc['cond_delta'][r]:.3g}, data precision {np.finfo(Ev.dtype).eps:.1e}); "
                f"{HINTS[Status.PRECISION_LIMITED]}"
            )
    tm["ism"][rows] += (time.perf_counter() - t0) / rows.size
    return block


def _rows_of(svd, rows):
    """The factorisation ``svd`` (a tuple of stacked arrays, or None) at ``rows``."""
    return None if svd is None else tuple(a[rows] for a in svd)


def _rows_pinv(fac: dict, key: str, rows: np.ndarray):
    """``np.linalg.pinv(., rcond=1e-15)`` at ``rows`` from the checks' thin SVD ``fac[key]``."""
    if key not in fac or rows.size == 0:
        return None
    return pinv_from_svd(*_rows_of(fac[key], rows), rcond=1e-15)


def _delta_svd(Delta: np.ndarray, needed: bool):
    """``np.linalg.svd(Delta)`` once for the prescreen and the SDP (None: each does its own)."""
    if not needed or Delta.shape[0] == 0:
        return None
    try:
        with np.errstate(all="ignore"):
            return np.linalg.svd(Delta)
    except np.linalg.LinAlgError:
        return None


def _prescreen(block, dictionary, Delta, E_x, gamma_bound, good, ism_g, ism_s, dsvd=None):
    """:func:`~ddism_lab.design.ism.precision_prescreen` on rows ``good``: rejected rows are
    ``precision_limited`` (collected again, longer); returns the kept rows and their ISM designs."""
    sc = block.scalars
    pre, eta, limit, drop = precision_prescreen(
        dictionary,
        Delta[good],
        E_x[good],
        sc["res_data"][good],
        ism_g,
        gamma_bound[good],
        ism_s,
        delta_svd=dsvd,
    )
    eps = np.finfo(E_x.dtype).eps
    for j in np.flatnonzero(drop):
        r = good[j]
        block.status[r] = int(Status.PRECISION_LIMITED)
        sc["mismatch_pred"][r], sc["ism_margin"][r] = pre[j], eta[j]
        sc["Theta"][r], sc["theta_bound"][r] = ism_g.Theta[j], ism_g.theta_bound[j]
        block.B_hat[r], block.C[r] = ism_g.B_hat[j], ism_g.C[j]
        block.messages[r] = (
            f"predicted sliding mismatch {pre[j]:.3g} over |x| <= ism.region={ism_s.region:g} "
            f"exceeds eta_i / ism.region_safety = {limit[j]:.3g} already from the data (G_2 "
            f"and the minimum-norm G_1, before the SDP; cond(Delta)={sc['cond_delta'][r]:.3g}, "
            f"data precision {eps:.1e}); {HINTS[Status.PRECISION_LIMITED]}"
        )
    keep = ~drop
    return good[keep], ism_g.take(keep)


@dataclass
class RoundReport:
    """What happened in one round of Algorithm 1.

    ``failures`` counts the attempted subsystems that failed, by status label; ``first`` gives
    the first such subsystem's message per status; ``plan`` what the next round changes.
    """

    round: int
    n_attempted: int
    n_ok: int
    T: int | list[int]
    composition: dict
    wall_s: float
    failures: dict = field(default_factory=dict)
    first: dict = field(default_factory=dict)
    plan: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return self.__dict__.copy()


def _round_failures(block: DesignBlock, todo: np.ndarray) -> tuple[dict, dict]:
    counts: dict[str, int] = {}
    first: dict[str, dict] = {}
    bad = todo[~block.ok[todo]]
    for r in bad:
        label = Status(int(block.status[r])).label
        counts[label] = counts.get(label, 0) + 1
        if label not in first:
            first[label] = {"subsystem": int(block.index[r]), "message": block.messages[int(r)]}
    return counts, first


def next_collection(
    block: DesignBlock, k_cur: np.ndarray, a_cur: np.ndarray, rnd: int, settings: DesignSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How Algorithm 1 collects the failed subsystems of ``block`` again (its one rule).

    Per subsystem, from its own status, ``T`` and round only (see :func:`run_algorithm1`,
    Notes), so the driver and a worker that collects again at once (:func:`collect_ahead`)
    make the same plan. ``k_cur``, ``a_cur``: the experiment pairs and excitation scale of the
    data ``block`` was designed from.

    Returns
    -------
    T, experiments, excitation_scale : ndarray, shape (len(block),)
    """
    st = block.status
    blew = np.isin(st, [int(Status.DATA_INVALID), int(Status.DATA_UNBOUNDED)])
    z = block.K.shape[2]
    m = block.K.shape[1]
    bar_deficient = (st == int(Status.DATA_NOT_RICH)) & (block.scalars["rank_delta_bar"] < z)
    excited_short = (st == int(Status.DATA_NOT_RICH)) & ~bar_deficient
    longer = excited_short | (st == int(Status.PRECISION_LIMITED))
    other = ~(blew | bar_deficient | longer)
    T_cur = block.T.astype(np.int64)
    grow = np.ceil(T_cur * settings.T_growth).astype(np.int64)
    T_new = np.where(longer | (other & (rnd >= 1)), grow, T_cur)
    T_new = np.maximum(T_new, z + m)
    k_cur = np.asarray(k_cur, np.int64)
    k_new = np.where(blew | bar_deficient, 2 * k_cur, k_cur)
    k_new = np.where(other & (rnd >= 1), np.ceil(k_cur * T_new / T_cur), k_new)
    k_new = np.clip(k_new, 1, np.minimum(settings.max_experiments, T_new)).astype(np.int64)
    a_new = np.where(blew, 0.5 * np.asarray(a_cur, float), np.asarray(a_cur, float))
    return T_new, k_new, a_new


#: statuses a worker collects again at once (:func:`collect_ahead`): its own checks failed
AHEAD_STATUSES = tuple(
    s for s in Status if s not in (Status.CERTIFIED, Status.WORKER_LOST, Status.NOT_RUN)
)


def collect_ahead(
    block: DesignBlock,
    k_cur: int,
    a_cur: float,
    settings: DesignSettings,
    design_next: Callable[[np.ndarray, int, int, float], DesignBlock],
) -> None:
    """Collect and design the next round of ``block``'s subsystems that failed, at once.

    Algorithm 1 collects every subsystem that failed its own checks (:data:`AHEAD_STATUSES`)
    again with the plan of :func:`next_collection`; a worker that knows the failure does it in
    the same task. The results go to ``block.ahead`` keyed by the plan; :func:`run_algorithm1`
    takes them where its own plan has the same key, so the numbers are the driver's (same
    data, seeded by subsystem and round; same design). Only while a next round exists.

    ``design_next(rows, T, experiments, excitation_scale)`` collects and designs the given
    rows (positions in ``block``) for round ``block.round + 1``; it may itself look ahead.
    """
    if len(block) == 0:
        return
    rnd = int(block.round[0])
    if rnd + 1 >= max(1, settings.max_rounds):
        return
    rows = np.flatnonzero(~block.ok & np.isin(block.status, [int(s) for s in AHEAD_STATUSES]))
    if rows.size == 0:
        return
    sub = block.take(rows)
    T_new, k_new, a_new = next_collection(
        sub, np.full(rows.size, k_cur), np.full(rows.size, a_cur), rnd, settings
    )
    for key in sorted(
        {(int(t), int(k), float(a)) for t, k, a in zip(T_new, k_new, a_new, strict=True)}
    ):
        sel = rows[(T_new == key[0]) & (k_new == key[1]) & (a_new == key[2])]
        block.ahead.append((key, design_next(sel, *key)))


def first_collection(T0: int, settings: DesignSettings) -> tuple[int, int]:
    """Round 0's ``(T, experiments)``: ``max(data.T, T_min)`` samples in pairs of <= data.T."""
    T = max(int(T0), int(settings.T_min))
    return T, min(-(-T // max(int(T0), 1)), settings.max_experiments)


def run_algorithm1(
    n_subsystems: int,
    collect_and_design: Callable[..., DesignBlock],
    compose: Callable[[DesignBlock], NetworkCertificate],
    T0: int,
    settings: DesignSettings,
    *,
    log: Callable[[str], None] | None = None,
) -> tuple[DesignBlock, NetworkCertificate, list[RoundReport]]:
    """Drive Algorithm 1's rounds.

    Parameters
    ----------
    n_subsystems : int
    collect_and_design : callable ``(indices, round, T[, plan]) -> DesignBlock``
        Collects new data for the given subsystems and designs them (possibly in parallel);
        ``plan`` (a :class:`CollectionPlan`, passed only when it differs from the default)
        says how many experiment pairs to stack and how to scale the excitation.
    compose : callable ``(block) -> NetworkCertificate``
        Theorem 3 on the full block.
    T0 : int
        Samples in round 0 (``data.T``). Where ``settings.T_min`` is larger, round 0 takes
        ``T_min`` samples from ``ceil(T_min / T0)`` experiment pairs, so no experiment is
        longer than the configured horizon.
    settings : DesignSettings
    log : callable, optional
        Receives one line per round (and the first cause when the network is not certified).

    Notes
    -----
    A subsystem collected again always gets a new excitation; what else changes depends on
    why it failed (the re-collection adapts to what went wrong):

    - data that blew up (``data_invalid``, ``data_unbounded``): the excitation and initial
      box are halved and the horizon of each experiment is halved (twice the experiment
      pairs, same ``T``);
    - zero-input data that stay rank-deficient (``bar Delta_i``, e.g. an invariant set): twice
      the experiment pairs from new initial states, same ``T`` (a longer ``T`` cannot help);
    - excited data not rich, or ``precision_limited``: ``T`` grows by ``T_growth``;
    - any other failure (SDP, gains, verification, small gain): from the second repetition
      on ``T`` grows together with the experiment pairs, so each experiment's horizon stays
      the same (an open-loop-unstable plant does not escape over a longer record).

    Returns
    -------
    (DesignBlock, NetworkCertificate, list of RoundReport)
    """
    reports: list[RoundReport] = []
    block: DesignBlock | None = None
    todo = np.arange(n_subsystems, dtype=np.int64)
    T_start, k0 = first_collection(T0, settings)
    T_next = np.full(n_subsystems, T_start, np.int64)
    k_next = np.full(n_subsystems, k0, np.int64)
    a_next = np.ones(n_subsystems)
    cert = None
    # designs of round r made ahead by the workers (collect_ahead): (r, key, block)
    pending: list[tuple[int, tuple, DesignBlock]] = []
    for rnd in range(max(1, settings.max_rounds)):
        t0 = time.perf_counter()
        # one call per distinct (T, plan) (a round may mix new excitations and longer horizons)
        keys = sorted({(int(T_next[i]), int(k_next[i]), float(a_next[i])) for i in todo})
        ahead, pending = [p for p in pending if p[0] == rnd], []
        for T, k, a in keys:
            sel = todo[(T_next[todo] == T) & (k_next[todo] == k) & (a_next[todo] == a)]
            for _, key, done in ahead:  # the same plan, designed already: take it
                if key != (T, k, a) or block is None:
                    continue
                hit = np.isin(done.index, sel)
                if hit.any():
                    block.update(done.index[hit], done.take(np.flatnonzero(hit)))
                    sel = sel[~np.isin(sel, done.index[hit])]
                pending += [(rnd + 1, key2, b2) for key2, b2 in done.ahead]
            if sel.size == 0:
                continue
            if k == 1 and a == 1.0:
                new = collect_and_design(sel, rnd, int(T))
            else:
                new = collect_and_design(sel, rnd, int(T), CollectionPlan(k, a))
            pending += [(rnd + 1, key2, b2) for key2, b2 in new.ahead]
            new.ahead = []
            if block is None:
                block = new
            else:
                block.update(sel, new)
        assert block is not None
        cert = compose(block)
        ok = block.ok
        Ts = sorted({k[0] for k in keys})
        T_label = int(Ts[0]) if len(Ts) == 1 else [int(t) for t in Ts]
        counts, first = _round_failures(block, todo)
        report = RoundReport(
            rnd,
            int(todo.size),
            int(ok[todo].sum()),
            T_label,
            cert.to_dict(),
            time.perf_counter() - t0,
            failures=counts,
            first=first,
        )
        reports.append(report)
        if log:
            log(
                f"round {rnd}: designed {todo.size} subsystem(s) with T={T_label}, "
                f"{int(ok.sum())}/{n_subsystems} verified, composition "
                f"{'holds' if cert.certified else 'fails'}"
                + (f" (kappa={cert.kappa:.4g})" if cert.certified else f": {cert.message}")
                + (f"; failures {counts}" if counts else "")
            )
        if cert.certified:
            break
        failed = np.flatnonzero(~ok)
        if failed.size == 0:
            if not settings.recollect_binding:  # all verified, small gain fails: no re-collection
                break
            failed = np.flatnonzero(cert.Xi >= 0)
        todo = failed.astype(np.int64)
        if todo.size == 0 or rnd == max(1, settings.max_rounds) - 1:
            break
        T_new, k_new, a_new = next_collection(
            block.take(todo), k_next[todo], a_next[todo], rnd, settings
        )
        T_next[todo], k_next[todo], a_next[todo] = T_new, k_new, a_new
        report.plan = {
            "T": sorted({int(t) for t in T_new}),
            "experiments": sorted({int(k) for k in k_new}),
            "excitation_scale": sorted({float(a) for a in a_next[todo]}),
        }
    assert block is not None and cert is not None
    if log and not cert.certified:
        log(design_summary(block, reports)["line"])
    return block, cert, reports


def _extreme(values: np.ndarray, fn) -> float:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else float("nan")


def design_summary(block: DesignBlock, reports: list[RoundReport]) -> dict:
    """Network extremes of the design and Algorithm 1's failure history (for metrics.json).

    Returns
    -------
    dict
        ``max_abs_K``, ``max_abs_K1``, ``fastest_mode`` (max over the verified subsystems),
        ``euler_margin`` (min), ``failures_by_round`` (per round, counts by status),
        ``first_cause`` (the first round with failures: its most frequent status, a message
        and the hint) and ``line`` (one sentence naming it).
    """
    ok = block.ok
    sc = block.scalars
    out = {
        "max_abs_K": _extreme(sc["max_abs_K"][ok], np.max),
        "max_abs_K1": _extreme(sc["max_abs_K1"][ok], np.max),
        "fastest_mode": _extreme(sc["fastest_mode"][ok], np.max),
        "euler_margin": _extreme(sc["euler_margin"][ok], np.min),
        "failures_by_round": [dict(r.failures) for r in reports],
        "first_cause": None,
    }
    first = next((r for r in reports if r.failures), None)
    if first is None:
        out["line"] = f"all {len(block)} subsystem(s) verified in round 0"
        return out
    label = max(first.failures, key=lambda k: first.failures[k])
    st = next(s for s in Status if s.label == label)
    msg = first.first[label]["message"]
    out["first_cause"] = {
        "round": first.round,
        "status": label,
        "count": first.failures[label],
        "subsystem": first.first[label]["subsystem"],
        "message": msg,
        "hint": HINTS.get(st, ""),
    }
    final = reports[-1].failures
    n_bad = int((~ok).sum())
    out["line"] = (
        (
            f"{n_bad}/{len(block)} subsystem(s) not verified after {len(reports)} round(s) "
            f"(last round: {final}); "
            if n_bad
            else ""
        )
        + f"first cause (round {first.round}): {label} x{first.failures[label]}, e.g. "
        f"subsystem {first.first[label]['subsystem']}: {msg}"
        + ("" if HINTS.get(st, "") in msg else f"; hint: {HINTS.get(st, '')}")
    )
    return out
