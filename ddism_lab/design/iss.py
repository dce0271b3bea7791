"""Theorem 2: data-driven ISS Lyapunov function and controller, via cvxpy + Clarabel.

For one nominal subsystem with data ``Delta_i`` (eq. ``PD``), ``X_i^+`` and ``D_i W_i``
(eqs. ``data_ct``), write ``E_i = X_i^+ - D_i W_i``. Theorem 2 (eq. ``thm-iss``) asks for
``G_2``, ``Y`` and ``Phi > 0`` with

    E G_2 = 0                                   (thm1)
    Delta G_2 = [0; I]                          (thm2)
    Delta Y = [Phi; 0]                          (thm3)
    Y' E' + E Y + mu I <= -kappa Phi            (thm4)

and gives ``P = Phi^-1``, ``K = U [Y P, G_2]``, ``alpha1 = lambda_min(P)``,
``alpha2 = lambda_max(P)``, ``rho = ||D_i||^2 / mu``.

Two formulations are offered:

``literal``
    the equalities above inside the conic problem, as written in the paper;
``eliminated``
    ``G_2`` by least squares on the stacked system ``[Delta; E] G_2 = [[0; I]; 0]`` (it enters
    no inequality) and ``Y = Delta^+ [Phi; 0] + N Gamma`` with ``N`` a basis of
    ``null(Delta)``: the conic problem then has ``n(n+1)/2 + (T-z) n + 1`` variables and the
    equalities hold to the accuracy of a dense least-squares solve instead of the conic
    solver's tolerance amplified by ``cond(Delta)`` (see NUMERICS.md).

At the size of bigger subsystems (issue 19; direct interface, ``n >= 4``, no ``gain_weight``)
the eliminated problem's first solve drops ``Gamma`` too: by the elimination lemma eq. ``thm4``
is solvable in ``Gamma`` iff its block on the unactuated directions (the complement of the range
of ``E N``) is negative definite, so the SDP is solved in ``Phi`` alone
(:func:`~ddism_lab.design.direct.solve_reduced`, same optimum) and ``Gamma`` follows in closed
form (:func:`~ddism_lab.design.iss_region.closed_form_gamma`). Fully actuated data (rank
``E N = n``) with the LMI region get that problem's optimum in closed form
(:func:`~ddism_lab.design.iss_region.fully_actuated_optimum`). The returned point is rescaled,
``(Phi, Y) -> s (Phi, Y)``, where the solver's tolerance left eq. ``thm4`` short of its margin
(exact: the LMI is affine with the constant ``mu I``; ``K_i`` is unchanged).

Two objectives: ``feasibility`` (as written) and ``max_alpha1`` (maximise ``lambda_min(P)``,
i.e. minimise ``lambda_max(Phi)``, with ``lambda_max(Phi) <= cond_cap * lambda_min(Phi)``).
Both keep a strict margin ``thm4 + lmi_margin I <= 0``. Problems are DPP: compiled once per
shape and re-solved with new parameter values.

The module is split along its seams; every name stays importable from here:
:mod:`~ddism_lab.design.iss_settings` (settings, certificate), :mod:`~ddism_lab.design.iss_problem`
(the cvxpy problem), :mod:`~ddism_lab.design.iss_data` (data matrices, checks, ``G_2``,
refinement), :mod:`~ddism_lab.design.iss_region` (cap relaxation, LMI region); this module keeps
the batched solve :func:`solve_iss_batch` and :func:`design_iss_certificate`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ddism_lab.design.direct import assemble_batch, solve_assembled, solve_reduced
from ddism_lab.design.iss_data import (
    _row_rel,
    check_data,
    check_data_batch,
    data_matrices,
    pinv_from_svd,
    refine_gains,
    solve_g2,
)
from ddism_lab.design.iss_region import (
    CAP_RELAX,
    _closed_loop_modes,
    _resolve,
    _usable_passes,
    closed_form_gamma,
    in_region,
)
from ddism_lab.design.iss_settings import (
    DEFAULT_SIM_DT,
    FORMULATIONS,
    INTERFACES,
    OBJECTIVES,
    SPECTRAL_RULES,
    ISSCertificate,
    ISSSettings,
    ISSSettingsError,
    design_step,
)
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "ISSSettings",
    "ISSCertificate",
    "ISSProblem",  # noqa: F822 - lazy (module __getattr__)
    "get_problem",  # noqa: F822 - lazy (module __getattr__)
    "data_matrices",
    "check_data",
    "solve_g2",
    "refine_gains",
    "design_iss_certificate",
    "FORMULATIONS",
    "OBJECTIVES",
    "SPECTRAL_RULES",
    "design_step",
    "in_region",
    "pinv_from_svd",
]

#: relative singular-value threshold for the range of ``E N`` (the actuated directions)
_RANGE_TOL = 1e-9
#: from this many states on, the paper's SDP is solved with Gamma eliminated (direct
#: interface): below it the full problem costs well under a millisecond
_REDUCE_MIN_N = 4
# the solver statuses (cvxpy's names; the direct interface reports the same strings)
_OPTIMAL, _INFEASIBLE, _INFEASIBLE_INACCURATE = "optimal", "infeasible", "infeasible_inaccurate"
_OPTIMAL_INACCURATE = "optimal_inaccurate"
#: largest violation of eq. thm4 (relative to mu) that _rescale restores (the alpha's shrink by
#: 1 / (1 - this) at most); the solver's tolerance is relative to the data's scale, which for
#: ill-conditioned Lyapunov matrices (cond 1e6) reaches 1e-2 mu
_RESCALE_MAX = 0.1
#: names of :mod:`ddism_lab.design.iss_problem` importable from here, loaded on first use: the
#: cvxpy form (and cvxpy's 0.8 s import) is needed only with ``design.interface=cvxpy``
_LAZY = ("ISSProblem", "get_problem", "_CACHE")


def __getattr__(name: str):
    if name in _LAZY:
        from ddism_lab.design import iss_problem

        return getattr(iss_problem, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# names of the split modules that stay importable from here (not used in this module)
_REEXPORTS = (
    _closed_loop_modes,
    _resolve,
    _row_rel,
    CAP_RELAX,
    DEFAULT_SIM_DT,
    INTERFACES,
    ISSSettingsError,
    check_data,
    check_data_batch,
    data_matrices,
    refine_gains,
    pinv_from_svd,
)


@dataclass
class ISSBatch:
    """Theorem-2 results for a stack of subsystems (leading axis S)."""

    status: np.ndarray
    messages: list[str]
    Phi: np.ndarray
    Y: np.ndarray
    G: np.ndarray
    P: np.ndarray
    K: np.ndarray
    alpha1: np.ndarray
    alpha2: np.ndarray
    rho: np.ndarray
    solver_status: list[str]
    t_sdp: np.ndarray
    #: the pseudo-inverse of the row-scaled ``[Delta; E]`` (``solve_g2``), for ``refine_gains``
    g2_pinv: np.ndarray | None = None


def _nullspace_data(Delta: np.ndarray, E: np.ndarray, n: int, svd=None):
    """``Delta^+[:, :n]``, ``null(Delta)``, ``M1 = E Delta^+[:, :n]``, ``M2 = E N`` (stacked).

    ``svd``: ``np.linalg.svd(Delta)`` if already at hand.
    """
    S, z, T = Delta.shape
    Uz, sv, Vt = np.linalg.svd(Delta) if svd is None else svd  # Vt (S, T, T)
    Dp = np.swapaxes(Vt[:, :z], 1, 2) @ np.swapaxes(Uz / sv[:, None, :], 1, 2)  # (S, T, z)
    Nul = np.swapaxes(Vt[:, z:], 1, 2)  # (S, T, T - z)
    Dpn = Dp[:, :, :n]
    return Dpn, Nul, E @ Dpn, E @ Nul


def _lmi_max(Phi, Gam, M1, M2, kappa, mu) -> float:
    """``lambda_max`` of eq. ``thm4``'s ``W + W' + kappa Phi + mu I``, ``W = M1 Phi + M2 Gamma``."""
    W = M1 @ Phi + M2 @ Gam
    L = W + W.T + kappa * Phi + mu * np.eye(Phi.shape[0])
    with np.errstate(all="ignore"):
        try:
            return float(np.linalg.eigvalsh(0.5 * (L + L.T))[-1])
        except np.linalg.LinAlgError:
            return float("inf")


def _rescale(out, E, kappa, mu, ok, margin: float, Gam=None) -> None:
    """Restore the LMI margin of eq. ``thm4`` lost to the solver's tolerance, exactly.

    ``L(Phi, Y) = E Y + Y' E' + kappa Phi + mu I`` is affine with a constant ``mu I``, so for
    ``s > 1`` ``L(s Phi, s Y) = s L(Phi, Y) - (s - 1) mu I`` (eq. ``thm3`` is linear and stays
    exact). Where the returned point has ``lambda_max(L) = l > -margin`` (and ``l < 0.1 mu``,
    :data:`_RESCALE_MAX`), ``s = (mu + margin) / (mu - l)`` gives ``lambda_max(L(s Phi, s Y)) <= -margin``. ``G_1 = Y P``
    and hence ``K_i`` and the closed loop are unchanged; ``alpha1, alpha2`` scale by ``1 / s``
    (``s - 1`` is of the order of the solver's tolerance). Verification still re-checks it.
    """
    rows = np.flatnonzero(ok)
    if rows.size == 0:
        return
    Ph, Yr = out.Phi[rows], out.Y[rows]
    EY = E[rows] @ Yr
    n = Ph.shape[1]
    L = EY + np.swapaxes(EY, 1, 2) + kappa[rows, None, None] * Ph
    L = 0.5 * (L + np.swapaxes(L, 1, 2)) + mu[rows, None, None] * np.eye(n)
    with np.errstate(all="ignore"):
        lam = np.linalg.eigvalsh(L)[:, -1]
    mr = mu[rows]
    fix = np.isfinite(lam) & (lam > -margin) & (lam < _RESCALE_MAX * mr)
    if not fix.any():
        return
    # a little above the exact factor: the re-check evaluates E Y in a different order
    sc = (mr[fix] + 2.0 * margin) / (mr[fix] - lam[fix])
    r = rows[fix]
    out.Phi[r] *= sc[:, None, None]
    out.Y[r] *= sc[:, None, None]
    if Gam is not None:
        Gam[r] *= sc[:, None, None]


def _paper_leaves_region(M2: np.ndarray, kappa, mu, settings: ISSSettings, m: int) -> np.ndarray:
    """Rows whose paper SDP (``max_alpha1``) provably has no optimum inside the LMI region.

    Where ``E N`` has rank ``n`` (every direction actuated), eq. ``thm4`` holds for every
    ``Phi`` with a suitable ``Gamma`` (elimination lemma), so the optimum of ``max_alpha1`` is
    ``t* = eps`` (``Phi = eps I``). With ``Phi <= t* I`` eq. ``thm4`` gives ``tr F_1 <=
    -n (kappa + (mu + eps) / t*) / 2``, so some mode has ``|lambda| >= (kappa + (mu + eps) /
    eps) / 2``; beyond ``omega`` no optimum lies in the disk and the region's SDP is solved
    directly (the paper's solve would be discarded).
    """
    S, n, r = M2.shape
    if r < n or m < n:  # fewer inputs than states: a full-rank E N is the data's noise
        return np.zeros(S, bool)
    sv = np.linalg.svd(M2, compute_uv=False)
    full = sv[:, n - 1] > _RANGE_TOL * sv[:, 0]
    eps = settings.lmi_margin
    bound = 0.5 * (np.asarray(kappa, float) + (np.asarray(mu, float) + eps) / eps)
    return full & (bound > settings.omega * (1 + 1e-3))


def solve_iss_batch(
    Delta: np.ndarray,
    E: np.ndarray,
    U: np.ndarray,
    *,
    n: int,
    kappa: np.ndarray,
    mu: np.ndarray,
    D_norm: np.ndarray,
    settings: ISSSettings,
    delta_svd=None,
) -> ISSBatch:
    """Theorem 2 (eq. ``thm-iss``) for a stack of subsystems; never raises on bad data.

    Linear algebra (pseudo-inverses, null spaces, ``G_2``, ``P``, ``K``) is vectorised over the
    stack; only the conic solves loop. See :func:`design_iss_certificate` for one subsystem.
    ``delta_svd``: ``np.linalg.svd(Delta)`` (full matrices) if already at hand.
    """
    S, z, T = Delta.shape
    m = U.shape[1]
    kappa = np.broadcast_to(np.asarray(kappa, float), (S,))
    mu = np.broadcast_to(np.asarray(mu, float), (S,))
    out = ISSBatch(
        status=np.full(S, int(Status.SDP_FAILED), np.int8),
        messages=[""] * S,
        Phi=np.full((S, n, n), np.nan),
        Y=np.full((S, T, n), np.nan),
        G=np.full((S, T, z), np.nan),
        P=np.full((S, n, n), np.nan),
        K=np.full((S, m, z), np.nan),
        alpha1=np.full(S, np.nan),
        alpha2=np.full(S, np.nan),
        rho=np.asarray(D_norm, float) ** 2 / mu,
        solver_status=[""] * S,
        t_sdp=np.zeros(S),
    )
    if S == 0:
        return out
    t0 = time.perf_counter()
    if settings.formulation == "eliminated":
        Dpn, Nul, M1, M2 = _nullspace_data(Delta, E, n, delta_svd)
        if settings.robust and M2.shape[2] > m:
            # E N = B U N exactly for noise-free data (rank <= m); with noisy data the extra
            # singular directions are noise that the SDP would use as fake actuation (huge
            # Gamma). Keep the m dominant input directions of E N: Y = Delta^+[Phi; 0] + N V_m G'
            _, _, Vt2 = np.linalg.svd(M2, full_matrices=False)
            Vm = np.swapaxes(Vt2[:, :m], 1, 2)  # (S, r, m)
            Nul, M2 = Nul @ Vm, M2 @ Vm
        elif M2.shape[2] > 1 and not settings.gain_weight > 0:
            # only the row space of E N enters the LMIs (E N Gamma); directions of Gamma in its
            # numerical null space change neither eq. thm4 nor K = U Y P (E N = B U N), so the
            # SDP keeps the min(n, T - z) right singular directions, those below _RANGE_TOL
            # zeroed per row (inert: unit-scaled they would act as fake inputs): its size no
            # longer grows with T - z, and each row's problem is its own whatever the shard
            # (not with gain_weight, whose block U N Gamma was tuned on all of N: measured,
            # one subsystem of tests/test_mixed.py then ends at |K_1| = 9e3 instead of 2e2)
            _, sv2, Vt2 = np.linalg.svd(M2, full_matrices=False)
            live = sv2 > _RANGE_TOL * sv2[:, :1]
            if sv2.shape[1] < M2.shape[2] or not live.all():
                Vk = np.swapaxes(Vt2, 1, 2) * live[:, None, :]
                Nul, M2 = Nul @ Vk, M2 @ Vk
        # the retries (_usable_passes) use, if asked, a change of variables (same feasible
        # set): the particular solution of eq. thm3 with no input, U Y_0 = 0, i.e. Y_0 =
        # (I - N (U N)^+ U) Delta^+ [Phi; 0]. Then M1 = E Y_0 Phi^-1 is the open loop's linear
        # block (A_lin for noise-free data) instead of E Delta^+[:, :n], which carries
        # U Delta^+ and is huge when cond(Delta) is: the conic solver then works on data of
        # the plant's own scale. The first solve stays the paper's (minimum-norm Delta^+)
        Dpn_re, M1_re = Dpn, M1
        if settings.input_free_particular:
            UN = U @ Nul
            Dpn_re = Dpn - Nul @ (np.linalg.pinv(UN, rcond=1e-12) @ (U @ Dpn))
            M1_re = E @ Dpn_re
        # unit columns for E N: Gamma is rescaled back (better conditioned SDP when the input
        # nearly lies in the row space of Delta)
        nscale = np.maximum(np.linalg.norm(M2, axis=1), 1e-300)  # (S, r)
        M2s = M2 / nscale[:, None, :]
        G2, _, out.g2_pinv = solve_g2(Delta, E, n, return_pinv=True)
    T_eff = z + M2s.shape[2] if settings.formulation == "eliminated" else T
    prob = None
    solver_errors: tuple[type[BaseException], ...] = (ValueError, ArithmeticError, RuntimeError)
    if settings.interface == "cvxpy":
        import cvxpy as cp

        from ddism_lab.design.iss_problem import get_problem

        prob = get_problem(settings, n, z, T_eff)
        solver_errors += (cp.error.SolverError,)
    gain = settings.gain_weight > 0 and settings.interface == "direct"

    def gain_blocks(Dp):  # U Y = U Dp Phi + U N Gamma (with Gamma's column scaling)
        Q1, Q2 = U @ Dp, (U @ Nul) / nscale[:, None, :]
        # the block is scaled to unit size (beta' = beta / g^2, weight * g^2): the raw U Y
        # can be 1e4 times Phi, which stalls the interior-point method
        gscale = np.maximum(
            np.linalg.norm(np.concatenate([Q1, Q2], axis=2), 2, axis=(1, 2)), 1e-300
        )
        return Q1 / gscale[:, None, None], Q2 / gscale[:, None, None]

    # the paper's SDP with Gamma eliminated (direct interface, from n = _REDUCE_MIN_N on)
    reduce = (
        settings.interface == "direct"
        and settings.formulation == "eliminated"
        and not gain
        and n >= _REDUCE_MIN_N
    )
    reduced_solve = None
    if reduce:
        U2, s2, _ = np.linalg.svd(M2)
        # E N = B U N has rank <= m_i: directions beyond the m dominant ones are the data's
        # noise, never inputs (with noise-free data the threshold alone decides)
        rk = np.minimum((s2 > _RANGE_TOL * np.maximum(s2[:, :1], 1e-300)).sum(axis=1), m)

        def reduced_solve(r: int, cap: float):
            status, Ph = solve_reduced(
                M1_re[r],
                U2[r][:, rk[r] :],
                kappa=kappa[r],
                mu=mu[r],
                lmi_margin=settings.lmi_margin,
                cond_cap=cap,
                objective=settings.objective,
                max_iter=settings.max_iter,
            )
            if Ph is None:
                return status, None, None
            Ph = 0.5 * (Ph + Ph.T)
            g = closed_form_gamma(Ph, M1_re[r], M2[r], kappa[r], mu[r], settings.lmi_margin, rank=m)
            return status, Ph, g

    if settings.interface == "direct" and not reduce:
        Q1 = Q2 = None
        if gain:
            Q1, Q2 = gain_blocks(Dpn)
        A_all, b_all = assemble_batch(
            M1,
            M2s,
            kappa,
            mu,
            lmi_margin=settings.lmi_margin,
            cond_cap=settings.cond_cap,
            objective=settings.objective,
            Q1=Q1,
            Q2=Q2,
        )
    t_setup = (time.perf_counter() - t0) / S
    Gam = np.zeros((S, Nul.shape[2] if settings.formulation == "eliminated" else T - z, n))
    resolved = np.zeros(S, bool)  # rows whose Gam is in the input-free parametrisation
    cf_ok = settings.formulation == "eliminated" and not gain
    omega = settings.omega
    spectral = settings.formulation == "eliminated" and np.isfinite(omega)
    always = spectral and settings.spectral_rule == "always"
    skip = np.zeros(S, bool)
    if spectral and not gain and settings.objective == "max_alpha1":
        skip = _paper_leaves_region(M2, kappa, mu, settings, m)
    for r in range(0 if always else S):
        if skip[r]:
            continue
        ts = time.perf_counter()
        try:
            if settings.formulation == "literal":
                status, sol = prob.solve(
                    kappa=kappa[r], mu=mu[r], max_iter=settings.max_iter, Delta=Delta[r], E=E[r]
                )
            elif reduce:
                status, Phi_r, Gam_r = reduced_solve(r, settings.cond_cap)
                sol = {"Phi": Phi_r, "Gamma": Gam_r}
            elif settings.interface == "direct":
                status, Phi_r, Gam_r = solve_assembled(
                    A_all[r],
                    b_all[r],
                    n,
                    M2s.shape[2],
                    settings.objective,
                    settings.max_iter,
                    m=m if gain else 0,
                    gain_weight=settings.gain_weight if gain else 0.0,
                )
                sol = {"Phi": Phi_r, "Gamma": Gam_r}
            else:
                status, sol = prob.solve(
                    kappa=kappa[r], mu=mu[r], max_iter=settings.max_iter, M1=M1[r], M2=M2s[r]
                )
        except solver_errors as exc:
            out.messages[r] = f"solver error: {exc}; {HINTS[Status.SDP_FAILED]}"
            out.t_sdp[r] = time.perf_counter() - ts + t_setup
            continue
        out.t_sdp[r] = time.perf_counter() - ts + t_setup
        out.solver_status[r] = str(status)
        if status in (_INFEASIBLE, _INFEASIBLE_INACCURATE):
            out.status[r] = int(Status.SDP_INFEASIBLE)
            out.messages[r] = f"solver status {status}; {HINTS[Status.SDP_INFEASIBLE]}"
            continue
        if status == _OPTIMAL_INACCURATE and sol["Phi"] is not None and cf_ok:
            # an almost-solved point: its Phi with the closed-form Gamma (elimination lemma)
            # is kept when eq. thm4 then holds to within what _rescale restores exactly
            Ph = 0.5 * (sol["Phi"] + sol["Phi"].T)
            g = closed_form_gamma(Ph, M1_re[r], M2[r], kappa[r], mu[r], settings.lmi_margin, rank=m)
            if g is not None and _lmi_max(Ph, g, M1_re[r], M2[r], kappa[r], mu[r]) < (
                _RESCALE_MAX * mu[r]
            ):
                out.Phi[r], Gam[r], resolved[r] = Ph, g, True
                out.status[r] = int(Status.CERTIFIED)
                out.solver_status[r] += "+gamma:closed_form"
                continue
        if status != _OPTIMAL or sol["Phi"] is None:
            out.messages[r] = f"solver status {status}; {HINTS[Status.SDP_FAILED]}"
            continue
        out.Phi[r] = 0.5 * (sol["Phi"] + sol["Phi"].T)
        out.status[r] = int(Status.CERTIFIED)
        if reduce:
            if sol["Gamma"] is None:
                out.status[r] = int(Status.SDP_FAILED)
                out.messages[r] = "no closed-form Gamma; " + HINTS[Status.SDP_FAILED]
                continue
            Gam[r], resolved[r] = sol["Gamma"], True  # M1_re parametrisation, unscaled
        elif settings.formulation == "eliminated":
            Gam[r] = sol["Gamma"] / nscale[r][:, None]
        else:
            out.Y[r], out.G[r, :, n:] = sol["Y"], sol["G2"]
    if settings.formulation == "eliminated":
        # the passes' own solves add their time row by row (_resolve); the rest of their work
        # (closed-form Gamma, closed-loop modes) is shared by the stack like the set-up
        t_pass, t_solves = time.perf_counter(), float(out.t_sdp.sum())
        _usable_passes(
            out,
            Gam,
            M1,
            M2,
            M2s,
            nscale,
            kappa,
            mu,
            settings,
            n=n,
            m=m,
            Q=gain_blocks(Dpn_re) if gain else None,
            always=always,
            skip=skip,
            reduced_solve=reduced_solve,
            M1_re=M1_re,
            resolved=resolved,
        )
        Dpn = np.where(resolved[:, None, None], Dpn_re, Dpn)  # each row's own parametrization
        t_pass = time.perf_counter() - t_pass - (float(out.t_sdp.sum()) - t_solves)
        out.t_sdp += max(t_pass, 0.0) / S
    t1 = time.perf_counter()
    ok = out.status == int(Status.CERTIFIED)
    if settings.formulation == "eliminated":
        out.Y = np.where(ok[:, None, None], Dpn @ np.nan_to_num(out.Phi) + Nul @ Gam, np.nan)
        out.G[:, :, n:] = G2
    _rescale(
        out,
        E,
        kappa,
        mu,
        ok,
        settings.lmi_margin,
        Gam if settings.formulation == "eliminated" else None,
    )
    with np.errstate(all="ignore"):
        det_ok = ok & (np.abs(np.linalg.det(np.nan_to_num(out.Phi))) > 0)
        P = np.full((S, n, n), np.nan)
        if det_ok.any():
            P[det_ok] = np.linalg.inv(out.Phi[det_ok])
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
    for r in np.flatnonzero(ok & ~det_ok):
        out.status[r] = int(Status.SDP_FAILED)
        out.messages[r] = "returned Phi is singular; " + HINTS[Status.SDP_FAILED]
    ok = det_ok
    out.P = P
    out.G[:, :, :n] = out.Y @ P  # G = [G1 G2], G1 = Y P (proof of Theorem 2)
    if settings.formulation == "eliminated" and ok.any():
        # the same G1 = Delta^+[:, :n] + N Gamma P without forming Y P: Delta^+[:, :n] Phi P
        # carries cond(Phi) (1e6 for the 10-state chains) times the rounding of the large
        # Delta^+ (cond(Delta) 1e7), which left Delta G1 = [I; 0] off by 1e-3 and let the
        # refinement (refine_gains) move the closed loop out of eq. thm4
        out.G[ok, :, :n] = Dpn[ok] + Nul[ok] @ (Gam[ok] @ P[ok])
    out.K = U @ out.G  # K = U [Y P, G2]
    ev = np.full((S, n), np.nan)
    if ok.any():
        ev[ok] = np.linalg.eigvalsh(P[ok])
    out.alpha1, out.alpha2 = ev[:, 0], ev[:, -1]
    out.t_sdp += (time.perf_counter() - t1) / S
    return out


def design_iss_certificate(
    Delta: np.ndarray,
    E: np.ndarray,
    U: np.ndarray,
    *,
    n: int,
    kappa: float,
    mu: float,
    D_norm: float,
    settings: ISSSettings,
) -> ISSCertificate:
    """Solve Theorem 2 (eq. ``thm-iss``) for one subsystem; never raises on bad data.

    Parameters
    ----------
    Delta : ndarray, shape (z, T)
        Dictionary evaluated on the excited states (eq. ``PD``).
    E : ndarray, shape (n, T)
        ``X^+ - D W``.
    U : ndarray, shape (m, T)
        Excited inputs.
    n : int
        States.
    kappa, mu : float
        Decay rate ``kappa_i`` and Young's-inequality weight ``mu_i`` (both > 0).
    D_norm : float
        ``||D_i||`` (full internal-input matrix).
    settings : ISSSettings
        Formulation, objective, margins.

    Returns
    -------
    ISSCertificate
        ``P, Phi, K = U [Y P, G_2], G = [Y P, G_2], Y, alpha1, alpha2, rho`` and the status.
    """
    b = solve_iss_batch(
        Delta[None],
        E[None],
        U[None],
        n=n,
        kappa=np.array([kappa]),
        mu=np.array([mu]),
        D_norm=np.array([D_norm]),
        settings=settings,
    )
    st = Status(int(b.status[0]))
    cert = ISSCertificate(
        status=st,
        message=b.messages[0],
        kappa=float(kappa),
        mu=float(mu),
        rho=float(b.rho[0]),
        solver_status=b.solver_status[0],
        timings={"sdp": float(b.t_sdp[0])},
    )
    if st == Status.CERTIFIED:
        cert.P, cert.Phi, cert.Y, cert.G, cert.K = b.P[0], b.Phi[0], b.Y[0], b.G[0], b.K[0]
        cert.alpha1, cert.alpha2 = float(b.alpha1[0]), float(b.alpha2[0])
    return cert
