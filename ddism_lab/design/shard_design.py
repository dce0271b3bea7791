"""Steps 3-11 of Algorithm 1 for a shard whose data are given (:func:`design_dataset`).

The data checks, Lemma 1's ``B_i``, ``C_i``, ``Theta_i`` and the precision prescreen, the
Theorem-2 SDP, the refinement in the data's precision and the a-posteriori verification, all
vectorised over the shard's subsystems. Each matrix is factorised once: the checks' SVDs give
the least squares' pseudo-inverses (:func:`~ddism_lab.design.iss_data.pinv_from_svd`).
Split out of :mod:`ddism_lab.design.algorithm`, which re-exports the public names.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ddism_lab.design.block import DesignBlock, DesignSettings
from ddism_lab.design.ism import (
    b_disagreement,
    design_ism_batch,
    ism_margin_batch,
    noise_level,
    precision_prescreen,
    sliding_mismatch_bound,
)
from ddism_lab.design.iss import (
    check_data_batch,
    data_matrices,
    in_region,
    pinv_from_svd,
    refine_gains,
    solve_iss_batch,
)
from ddism_lab.design.status import HINTS, Status
from ddism_lab.design.verify import verify_batch

__all__ = ["design_dataset", "MARGIN_RETRY"]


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
    fac.pop("Dbar", None)  # the checks' factorisations, each dropped after its last use
    full = fac.pop("Delta", None)
    dsvd = _delta_svd(Delta[good], need_svd) if full is None else _rows_of(full, good)
    del full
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
