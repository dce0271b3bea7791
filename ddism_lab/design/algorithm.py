"""Algorithm 1: per-subsystem design, verification, composition and "collect again".

:func:`design_dataset` runs steps 3-11 of Algorithm 1 for a shard of subsystems whose data
are given; :func:`run_algorithm1` drives the rounds: subsystems whose data, SDP or verification
failed, and those that bind a failed composition, are collected again (new excitation, longer
``T``) for a bounded number of rounds. Data collection is injected as a callback so that this
package never touches the plant.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ddism_lab.design.compose import NetworkCertificate
from ddism_lab.design.ism import (
    ISMSettings,
    design_ism_batch,
    ism_margin_batch,
    noise_level,
    sliding_mismatch_bound,
)
from ddism_lab.design.iss import (
    ISSSettings,
    check_data_batch,
    data_matrices,
    refine_gains,
    solve_iss_batch,
)
from ddism_lab.design.status import HINTS, Status
from ddism_lab.design.verify import CHECKS, VerifySettings, verify_batch

__all__ = ["DesignSettings", "DesignBlock", "design_dataset", "run_algorithm1", "STAGES"]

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
    "res_data",
    "res_data_bar",
    *CHECKS,
    "ism_margin",
    "mismatch_pred",
)


@dataclass(frozen=True)
class DesignSettings:
    """All design settings of Algorithm 1."""

    iss: ISSSettings = field(default_factory=ISSSettings)
    ism: ISMSettings = field(default_factory=ISMSettings)
    verify: VerifySettings = field(default_factory=VerifySettings)
    max_rounds: int = 5
    T_growth: float = 2.0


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

    @staticmethod
    def concat(blocks: list[DesignBlock]) -> DesignBlock:
        """Concatenate blocks (in the given order)."""
        b0 = blocks[0]
        return DesignBlock(
            **{name: np.concatenate([getattr(b, name) for b in blocks]) for name in ARRAY_FIELDS},
            messages=[m for b in blocks for m in b.messages],
            scalars={k: np.concatenate([b.scalars[k] for b in blocks]) for k in b0.scalars},
            timings={k: np.concatenate([b.timings[k] for b in blocks]) for k in b0.timings},
        )

    def nbytes(self) -> int:
        """Bytes held by the numeric arrays."""
        arrs = [getattr(self, name) for name in ARRAY_FIELDS]
        arrs += [*self.scalars.values(), *self.timings.values()]
        return int(sum(a.nbytes for a in arrs))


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
    st, msgs, diag = check_data_batch(Delta, Deltabar, dataset.U, E, Ebar, settings.iss)
    for k, v in diag.items():
        sc[k][:] = v
    block.status[:] = st
    block.messages = list(msgs)
    tm["data"][:] = (t_data + time.perf_counter() - t0) / max(S, 1)
    good = np.flatnonzero(st == int(Status.CERTIFIED))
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
    )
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
        G = refine_gains(Dv, Ev, G, n)
        Y = G[:, :, :n] @ iss.Phi[sel]  # G_1 = Y P
    block.P[rows] = iss.P[sel]
    # K = U G (proof of Theorem 2) and (X+ - D W) G, the data-based closed loop of eq.
    # lemma_closed used by eq. transient_new: both from the same G, rounded once at the end
    block.K[rows] = (dataset.U[rows] @ G).astype(float)
    block.F[rows] = (Ev @ G).astype(float)
    # steps 8-11: Lemma 1 B_i, C_i, Theta_i (eq. Theta)
    t0 = time.perf_counter()
    ism = design_ism_batch(
        Delta[rows],
        Deltabar[rows],
        E[rows],
        Ebar[rows],
        dataset.U[rows],
        dataset.gamma_bound[rows],
        settings.ism,
    )
    tm["ism"][rows] = (time.perf_counter() - t0) / rows.size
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
    # Lemma 3's margin eta_i and, over the operating box ism.region, the predicted mismatch of
    # the data-based transient function (the data's rounding amplified by |G_i| and Z(x))
    sc["ism_margin"][rows] = ism_margin_batch(ism.CB, ism.Theta, dataset.gamma_bound[rows])
    region, ism_s = settings.ism.region, settings.ism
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
    return block


@dataclass
class RoundReport:
    """What happened in one round of Algorithm 1."""

    round: int
    n_attempted: int
    n_ok: int
    T: int | list[int]
    composition: dict
    wall_s: float

    def to_dict(self) -> dict:
        """JSON-able form."""
        return self.__dict__.copy()


def run_algorithm1(
    n_subsystems: int,
    collect_and_design: Callable[[np.ndarray, int, int], DesignBlock],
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
    collect_and_design : callable ``(indices, round, T) -> DesignBlock``
        Collects new data for the given subsystems and designs them (possibly in parallel).
    compose : callable ``(block) -> NetworkCertificate``
        Theorem 3 on the full block.
    T0 : int
        Samples in round 0. A subsystem collected again gets a new excitation; its ``T``
        grows by ``T_growth`` when its data were not rich enough (or precision-limited for
        ``ism.region``), and from the second
        repetition on in any case.
    settings : DesignSettings
    log : callable, optional
        Receives one line per round.

    Returns
    -------
    (DesignBlock, NetworkCertificate, list of RoundReport)
    """
    reports: list[RoundReport] = []
    block: DesignBlock | None = None
    todo = np.arange(n_subsystems, dtype=np.int64)
    T_next = np.full(n_subsystems, int(T0), np.int64)
    cert = None
    for rnd in range(max(1, settings.max_rounds)):
        t0 = time.perf_counter()
        # one call per distinct T (a round may mix new excitations and longer horizons)
        Ts = np.unique(T_next[todo])
        for T in Ts:
            sel = todo[T_next[todo] == T]
            new = collect_and_design(sel, rnd, int(T))
            if block is None:
                block = new
            else:
                block.update(sel, new)
        assert block is not None
        cert = compose(block)
        ok = block.ok
        T_label = int(Ts[0]) if Ts.size == 1 else [int(t) for t in Ts]
        reports.append(
            RoundReport(
                rnd,
                int(todo.size),
                int(ok[todo].sum()),
                T_label,
                cert.to_dict(),
                time.perf_counter() - t0,
            )
        )
        if log:
            log(
                f"round {rnd}: designed {todo.size} subsystem(s) with T={T_label}, "
                f"{int(ok.sum())}/{n_subsystems} verified, composition "
                f"{'holds' if cert.certified else 'fails'}"
                + (f" (kappa={cert.kappa:.4g})" if cert.certified else f": {cert.message}")
            )
        if cert.certified:
            break
        failed = np.flatnonzero(~ok)
        if failed.size == 0:
            # all verified but the small-gain test fails: collect again for the binding ones
            failed = np.flatnonzero(cert.Xi >= 0)
        todo = failed.astype(np.int64)
        if todo.size == 0:
            break
        # step 2 again: new excitation for everyone; a longer horizon where the data were not
        # rich enough or too ill-conditioned for ism.region (|G_i| falls with T), and for
        # everyone from the second repetition on
        short = np.isin(
            block.status[todo], [int(Status.DATA_NOT_RICH), int(Status.PRECISION_LIMITED)]
        )
        grow = short | (rnd >= 1)
        T_next[todo] = np.where(
            grow, np.ceil(block.T[todo] * settings.T_growth).astype(np.int64), block.T[todo]
        )
    assert block is not None and cert is not None
    return block, cert, reports
