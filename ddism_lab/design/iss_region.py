"""Beyond the paper's single solve: the raised ``cond(Phi)`` cap and the LMI spectral region.

``ISSSettings.spectral_rule`` (usable gains): where the data-based closed loop ``F_1 = E Y P``
has modes outside the disk ``|lambda + w/2| <= w/2`` (``w = nu / h``), Theorem 2 is solved again
with that LMI region (linear in ``Phi`` and ``Gamma``, so the certificate stays the paper's).
Before that second solve two closed forms are tried (issue 19): :func:`closed_form_gamma`, another
``Gamma`` for the paper's optimal ``Phi`` (elimination lemma), and, for fully actuated data,
:func:`fully_actuated_optimum`, the region problem's exact optimum. Split out of :mod:`ddism_lab.design.iss`, which re-exports the public names.
"""

from __future__ import annotations

import time

import numpy as np

from ddism_lab.design.direct import assemble_batch, solve_assembled
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "in_region",
    "CAP_RELAX",
    "closed_form_gamma",
    "closed_form_gamma_batch",
    "fully_actuated_optimum",
]


def in_region(lam: np.ndarray, omega: float, rtol: float = 1e-3) -> np.ndarray:
    """Whether eigenvalues lie in the disk of centre ``-omega/2`` and radius ``omega/2``.

    The LMI region of ``ISSSettings.spectral_rule``: ``|lambda| <= omega`` and, for the step
    ``h = nu / omega``, ``|1 + h lambda| <= 1`` (explicit Euler stable; lightly damped fast
    oscillations are outside). ``rtol`` relative to ``omega`` absorbs the solver's tolerance.

    Examples
    --------
    >>> in_region(np.array([-1.0, -3 + 921j]), 2000.0)
    array([ True, False])
    """
    return np.abs(np.asarray(lam) + 0.5 * omega) <= 0.5 * omega * (1 + rtol)


def _resolve(
    rows,
    out,
    Gam,
    M1,
    M2s,
    nscale,
    kappa,
    mu,
    settings,
    *,
    n,
    m,
    Q,
    cond_cap,
    omega,
    resolved,
    reduced_solve=None,
):
    """Theorem 2 again for ``rows`` (cap ``cond_cap``, LMI region of ``omega`` if finite).

    Rows solved are written into ``out`` / ``Gam`` as certified (pending verification);
    returns the rows still unsolved and their solver labels.
    """
    gain = Q is not None
    disk = np.isfinite(omega)
    if reduced_solve is not None and not disk and not gain:
        return _resolve_reduced(rows, out, Gam, cond_cap, resolved, reduced_solve)
    A_d, b_d = assemble_batch(
        M1[rows],
        M2s[rows],
        kappa[rows],
        mu[rows],
        lmi_margin=settings.lmi_margin,
        cond_cap=cond_cap,
        objective=settings.objective,
        Q1=Q[0][rows] if gain else None,
        Q2=Q[1][rows] if gain else None,
        disk=np.full(len(rows), omega) if disk else None,
    )
    left, labels = [], []
    for j, r in enumerate(rows):
        ts = time.perf_counter()
        try:
            status, Phi_r, Gam_r = solve_assembled(
                A_d[j],
                b_d[j],
                n,
                M2s.shape[2],
                settings.objective,
                settings.max_iter,
                m=m if gain else 0,
                gain_weight=settings.gain_weight if gain else 0.0,
                disk=disk,
            )
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            status, Phi_r = f"solver error ({exc})", None
        out.t_sdp[r] += time.perf_counter() - ts
        tag = f"cap={cond_cap:g}" + (",region" if disk else "")
        out.solver_status[r] = f"{out.solver_status[r]}+{tag}:{status}".lstrip("+")
        if status in ("optimal", "optimal_inaccurate") and Phi_r is not None:
            out.Phi[r] = 0.5 * (Phi_r + Phi_r.T)
            Gam[r] = Gam_r / nscale[r][:, None]
            out.status[r] = int(Status.CERTIFIED)
            out.messages[r] = ""
            resolved[r] = True
        else:
            left.append(r)
            labels.append(status)
    return np.asarray(left, dtype=np.int64), labels


def _resolve_reduced(rows, out, Gam, cond_cap, resolved, reduced_solve):
    """:func:`_resolve` without the region, with ``Gamma`` eliminated (``solve_reduced``)."""
    left, labels = [], []
    for r in rows:
        ts = time.perf_counter()
        try:
            status, Phi_r, Gam_r = reduced_solve(int(r), cond_cap)
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            status, Phi_r, Gam_r = f"solver error ({exc})", None, None
        out.t_sdp[r] += time.perf_counter() - ts
        out.solver_status[r] = f"{out.solver_status[r]}+cap={cond_cap:g}:{status}".lstrip("+")
        if status in ("optimal", "optimal_inaccurate") and Gam_r is not None:
            out.Phi[r], Gam[r] = Phi_r, Gam_r
            out.status[r] = int(Status.CERTIFIED)
            out.messages[r] = ""
            resolved[r] = True
        else:
            left.append(r)
            labels.append(status)
    return np.asarray(left, dtype=np.int64), labels


def _closed_loop_modes(out, Gam, M1, M2, r) -> np.ndarray:
    """Eigenvalues of the data-based ``F_1 = E Y P = (M1 Phi + M2 Gamma) Phi^-1``."""
    with np.errstate(all="ignore"):
        try:
            F1 = (M1[r] @ out.Phi[r] + M2[r] @ Gam[r]) @ np.linalg.inv(out.Phi[r])
            return np.linalg.eigvals(F1)
        except np.linalg.LinAlgError:
            return np.array([np.inf])


def _closed_loop_modes_batch(out, Gam, M1, M1_re, M2, resolved, rows) -> np.ndarray:
    """:func:`_closed_loop_modes` of ``rows`` at once: (len(rows), n) eigenvalues.

    ``M1_re`` for the rows whose ``Gam`` is in the input-free parametrisation (``resolved``),
    ``M1`` for the others. The same LAPACK calls matrix by matrix (so the same numbers as row
    by row); where a batched call fails (a singular ``Phi``, non-finite entries) the rows are
    done one at a time, as before.
    """
    n = out.Phi.shape[1]
    if rows.size == 0:
        return np.zeros((0, n), complex)
    M1r = np.where(resolved[rows, None, None], M1_re[rows], M1[rows])
    Ph = out.Phi[rows]
    with np.errstate(all="ignore"):
        try:
            F1 = (M1r @ Ph + M2[rows] @ Gam[rows]) @ np.linalg.inv(Ph)
            lam = np.linalg.eigvals(F1)
            return lam.astype(complex, copy=False)
        except np.linalg.LinAlgError:
            pass
    lam = np.full((rows.size, n), np.inf, complex)
    for j, r in enumerate(rows):
        lr = _closed_loop_modes(out, Gam, M1_re if resolved[r] else M1, M2, r)
        lam[j, : lr.size] = lr
    return lam


def closed_form_gamma(Phi, M1, M2, kappa, mu, eps, rank=None) -> np.ndarray | None:
    """A ``Gamma`` for the given ``Phi`` in closed form (elimination lemma), or None.

    With ``Q = M1 Phi + Phi M1' + kappa Phi + (mu + eps) I``, ``R`` an orthonormal basis of the
    range of ``M2 = E N`` and ``N_`` of its complement, ``Gamma = (R' M2)^+ X`` with ``X =
    -(R' Q R / 2 + mu / 2 I) R' - R' Q N_ N_'`` makes eq. ``thm4`` (with its margin) read
    ``blkdiag(-mu I, N_' Q N_)`` in the basis ``[R, N_]``: negative definite wherever the SDP's
    own ``Gamma`` made it so (the unactuated block ``N_' Q N_`` does not depend on ``Gamma``),
    with the smallest input the block structure allows (no extra damping beyond ``mu``).
    One subsystem of :func:`closed_form_gamma_batch` (the same numbers).
    """
    G, ok = closed_form_gamma_batch(
        Phi[None], M1[None], M2[None], np.array([kappa], float), np.array([mu], float), eps, rank
    )
    return G[0] if ok[0] else None


def closed_form_gamma_batch(
    Phi: np.ndarray,
    M1: np.ndarray,
    M2: np.ndarray,
    kappa: np.ndarray,
    mu: np.ndarray,
    eps: float,
    rank: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closed_form_gamma` of a stack of subsystems at once.

    Parameters
    ----------
    Phi : ndarray, shape (S, n, n)
    M1 : ndarray, shape (S, n, n)
    M2 : ndarray, shape (S, n, r)
    kappa, mu : ndarray, shape (S,)
    eps : float
    rank : int, optional

    Returns
    -------
    Gamma : ndarray, shape (S, r, n)
        NaN where :func:`closed_form_gamma` returns None.
    ok : ndarray of bool, shape (S,)

    Each matrix goes through the same LAPACK and matmul calls whatever else is in the stack,
    so a subsystem's numbers do not depend on its shard (nor on being alone:
    :func:`closed_form_gamma` is this function on a stack of one).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> M1, M2 = rng.standard_normal((3, 2, 2)), rng.standard_normal((3, 2, 1))
    >>> Phi = np.broadcast_to(np.eye(2), (3, 2, 2))
    >>> G, ok = closed_form_gamma_batch(Phi, M1, M2, np.ones(3), np.ones(3), 1e-6, rank=1)
    >>> G.shape, bool(ok.all())
    ((3, 1, 2), True)
    >>> one = closed_form_gamma(Phi[1], M1[1], M2[1], 1.0, 1.0, 1e-6, rank=1)
    >>> bool(np.array_equal(G[1], one))
    True
    """
    S, n, r = M2.shape
    G = np.full((S, r, n), np.nan)
    ok = np.zeros(S, bool)
    if S == 0 or r == 0:
        return G, ok
    with np.errstate(all="ignore"):
        fin = np.isfinite(M2).all(axis=(1, 2))
        Uu = np.zeros((S, n, n))
        s = np.zeros((S, min(n, r)))
        if fin.any():
            Uu[fin], s[fin], _ = np.linalg.svd(M2[fin])
        fin &= np.isfinite(s).all(axis=1) & (s[:, 0] > 0)
        rk = (s > 1e-9 * s[:, :1]).sum(axis=1)
        if rank is not None:  # at most m_i inputs: further directions of E N are noise
            rk = np.minimum(rk, int(rank))
        eye = np.eye(n)
        for k in np.unique(rk[fin]):
            rows = np.flatnonzero(fin & (rk == k))
            R, Nn = Uu[rows][:, :, :k], Uu[rows][:, :, k:]
            Rt, Nt = np.swapaxes(R, 1, 2), np.swapaxes(Nn, 1, 2)
            Q = M1[rows] @ Phi[rows]
            Q = Q + np.swapaxes(Q, 1, 2) + kappa[rows, None, None] * Phi[rows]
            Q = Q + (mu[rows] + eps)[:, None, None] * eye
            X = -(0.5 * (Rt @ Q @ R) + 0.5 * mu[rows, None, None] * np.eye(k)) @ Rt
            X = X - (Rt @ Q @ Nn) @ Nt
            G[rows] = np.linalg.pinv(Rt @ M2[rows]) @ X
            ok[rows] = np.isfinite(G[rows]).all(axis=(1, 2))
    return G, ok


def fully_actuated_optimum(M1, M2, kappa, mu, eps, omega):
    """The optimum of ``max_alpha1`` with the LMI region when ``E N`` has rank n, or None.

    Every ``W = M1 Phi + M2 Gamma`` is then reachable (``Gamma = M2^+ (W - M1 Phi)``). Any
    feasible point has a mode with ``Re lambda <= -(kappa + (mu + eps) / t) / 2`` (trace of eq.
    ``thm4`` with ``Phi <= t I``) and the disk needs ``Re lambda >= -omega``, so ``t >= t* =
    (mu + eps) / (2 omega - kappa)``; ``Phi = t* I``, ``W = -omega Phi`` (every mode at
    ``-omega``, on the disk's edge; eq. ``thm4`` holds with its margin ``eps`` exactly, and
    ``cond(Phi) = 1``) attains it.

    Examples
    --------
    >>> Phi, G = fully_actuated_optimum(np.zeros((2, 2)), np.eye(2), 1.0, 1.0, 0.0, 10.0)
    >>> float(Phi[0, 0])  # (mu + eps) / (2 omega - kappa) = 1 / 19
    0.05263157894736842
    >>> np.round(G @ np.linalg.inv(Phi), 12)  # F_1 = (M1 Phi + M2 Gamma) Phi^-1 = -omega I
    array([[-10.,   0.],
           [  0., -10.]])
    """
    n = M1.shape[0]
    if not (np.isfinite(omega) and 2.0 * omega > kappa) or M2.shape[1] < n:
        return None
    t = max((mu + eps) / (2.0 * omega - kappa), eps)
    Phi = t * np.eye(n)
    G = np.linalg.pinv(M2) @ (-omega * Phi - M1 @ Phi)
    if not np.isfinite(G).all() or np.abs(M2 @ G + M1 @ Phi + omega * Phi).max() > 1e-9 * (
        omega * t
    ):
        return None  # not full row rank after all
    return Phi, G


#: factors on ``design.cond_cap`` tried where the capped SDP is infeasible (max_alpha1)
CAP_RELAX = (1.0, 1e2, 1e4)


def _usable_passes(
    out,
    Gam,
    M1,
    M2,
    M2s,
    nscale,
    kappa,
    mu,
    settings,
    *,
    n,
    m,
    Q,
    always,
    M1_re,
    resolved,
    skip=None,
    reduced_solve=None,
):
    """Beyond the paper's single solve: relax the cap on ``cond(Phi)``, then the LMI region.

    1. ``max_alpha1`` caps ``cond(Phi)`` (``design.cond_cap``); where that makes the SDP
       infeasible (long chains of integrators need ill-conditioned Lyapunov matrices), the cap
       is raised by ``CAP_RELAX`` (Theorem 2 itself has no cap).
    2. ``ISSSettings.spectral_rule``: where the closed loop leaves the region (or always), solve
       again inside it, relaxing the cap likewise; rows the region makes infeasible get
       ``gain_excessive``.
    """
    caps = (
        [settings.cond_cap * f for f in CAP_RELAX]
        if settings.objective == "max_alpha1"
        else [settings.cond_cap]
    )
    omega = settings.omega
    spectral = np.isfinite(omega)
    S = out.status.shape[0]
    # index of the first cap worth trying with the region: the region's feasible set lies
    # inside the paper's, so a cap at which the paper's SDP is infeasible is infeasible with
    # the region too (those solves are skipped)
    start = np.zeros(S, np.int64)
    if not always:
        rows = np.flatnonzero(out.status == int(Status.SDP_INFEASIBLE))
        for j, cap in enumerate(caps[1:], start=1):
            if rows.size == 0:
                break
            tried = rows
            rows, _ = _resolve(
                rows,
                out,
                Gam,
                M1_re,
                M2s,
                nscale,
                kappa,
                mu,
                settings,
                n=n,
                m=m,
                Q=Q,
                cond_cap=cap,
                omega=np.inf,
                resolved=resolved,
                reduced_solve=reduced_solve,
            )
            start[np.setdiff1d(tried, rows)] = j
        start[rows] = len(caps)  # infeasible at every cap: so is the region
    if not spectral:
        return
    fast = np.full(S, np.nan)
    skip = np.zeros(S, bool) if skip is None else skip
    need = []
    for r in np.flatnonzero(skip):
        sol = fully_actuated_optimum(M1_re[r], M2[r], kappa[r], mu[r], settings.lmi_margin, omega)
        if sol is None:
            need.append(int(r))
            continue
        out.Phi[r], Gam[r] = sol
        out.status[r] = int(Status.CERTIFIED)
        out.solver_status[r] = "region:closed_form"
        resolved[r] = True
    if always:  # the region from the start (rows solved in closed form above excepted)
        need = [r for r in range(S) if not (skip[r] and resolved[r])]
    first_failed = (out.status == int(Status.SDP_FAILED)) & (not always) & ~skip
    if not always:
        # the paper's SDP stalled (inaccurate): the region often conditions it, try it too
        need += [int(r) for r in np.flatnonzero(first_failed)]
        cert = np.flatnonzero(out.status == int(Status.CERTIFIED))
        # Gam of a row re-solved above belongs to the input-free particular solution
        lam_all = _closed_loop_modes_batch(out, Gam, M1, M1_re, M2, resolved, cert)
        fast[cert] = np.abs(lam_all).max(axis=1, initial=0.0)
        inside = in_region(lam_all, omega).all(axis=1)
        # the paper's optimum fixes Phi, not Gamma: the closed-form Gamma of the same Phi
        # (elimination lemma; input-free particular solution, so no skew part beyond the open
        # loop's) is a paper optimum too and often gives a slower loop (all rows at once)
        out_rows = cert[~inside]
        g, g_ok = closed_form_gamma_batch(
            out.Phi[out_rows], M1_re[out_rows], M2[out_rows], kappa[out_rows], mu[out_rows],
            settings.lmi_margin, rank=m,
        )  # fmt: skip
        trial = Gam.copy()
        trial[out_rows[g_ok]] = g[g_ok]
        lam2 = _closed_loop_modes_batch(out, trial, M1, M1_re, M2, np.ones(S, bool), out_rows[g_ok])
        good = np.zeros(out_rows.size, bool)
        good[g_ok] = np.isfinite(lam2).all(axis=1) & in_region(lam2, omega).all(axis=1)
        for r in out_rows[good]:
            Gam[r] = trial[r]
            out.solver_status[r] += "+gamma:closed_form"
            resolved[r] = True  # Y in the input-free parametrisation
        need += [int(r) for r in out_rows[~good]]
    pending = np.asarray(need, dtype=np.int64)
    rows = pending[:0]
    labels: list[str] = []
    for j, cap in enumerate(caps):
        # rows still unsolved plus those whose first feasible cap is this one
        rows = np.concatenate([rows, pending[start[pending] == j]])
        if rows.size == 0:
            continue
        rows, labels = _resolve(
            rows,
            out,
            Gam,
            M1_re,
            M2s,
            nscale,
            kappa,
            mu,
            settings,
            n=n,
            m=m,
            Q=Q,
            cond_cap=cap,
            omega=omega,
            resolved=resolved,
        )
    for r, status in zip(rows, labels, strict=True):
        if first_failed[r]:  # it was not certified before the region either
            out.messages[r] += f" (and with the LMI region: {status})"
            continue
        out.status[r] = int(Status.GAIN_EXCESSIVE)
        if np.isfinite(fast[r]):
            seen = (
                f"the paper's SDP gives a data-based closed loop F_1 with modes outside the "
                f"disk |lambda + w/2| <= w/2 (fastest |lambda|={fast[r]:.3g} rad/s)"
            )
        elif skip[r]:
            seen = (
                "every direction is actuated (rank E N = n), so the paper's SDP has its "
                "optimum at Phi = lmi_margin I, whose closed loop is faster than the disk "
                "|lambda + w/2| <= w/2"
            )
        else:
            seen = "design.spectral_rule=always"

        out.messages[r] = (
            f"{seen}, w = design.step_fraction / design.step = {settings.step_fraction:g} / "
            f"{settings.step:g} s = {omega:.4g} rad/s, and the SDP with that region is {status} "
            f"(cond(Phi) cap up to {caps[-1]:g}); {HINTS[Status.GAIN_EXCESSIVE]}"
        )
