"""The eliminated Theorem-2 SDP in hand-assembled conic form, passed straight to Clarabel.

Same problem as :class:`ddism_lab.design.iss.ISSProblem` with ``formulation="eliminated"``
(variables ``Phi`` (symmetric), ``Gamma`` ((T - z) x n) and ``t``; constraints
``-(M1 Phi + Phi M1' + M2 Gamma + Gamma' M2' + kappa Phi + (mu + eps) I) >= 0`` (thm4),
``Phi >= eps I`` and, for ``max_alpha1``, ``t I >= Phi >= (t / cond_cap) I``), without cvxpy's
per-solve canonicalisation overhead. Clarabel's PSD triangle cone takes the upper triangle in
column-major order with off-diagonal entries scaled by sqrt(2).
"""

from __future__ import annotations

from functools import lru_cache

import clarabel
import numpy as np
import scipy.sparse as sp

__all__ = ["svec", "solve_eliminated_direct"]

_SQRT2 = np.sqrt(2.0)


@lru_cache(maxsize=32)
def _triu(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows, cols = [], []
    for c in range(n):
        for r in range(c + 1):
            rows.append(r)
            cols.append(c)
    r, c = np.array(rows), np.array(cols)
    return r, c, np.where(r == c, 1.0, _SQRT2)


def svec(S: np.ndarray) -> np.ndarray:
    """Scaled upper-triangle vectorisation of symmetric ``S`` (..., n, n) -> (..., n(n+1)/2).

    Examples
    --------
    >>> svec(np.array([[1.0, 2.0], [2.0, 3.0]])).round(4)
    array([1.    , 2.8284, 3.    ])
    """
    n = S.shape[-1]
    r, c, w = _triu(n)
    return S[..., r, c] * w


@lru_cache(maxsize=32)
def _bases(n: int) -> np.ndarray:
    """Symmetric basis matrices E_k for the upper-triangle entries of Phi, (k, n, n)."""
    r, c, _ = _triu(n)
    E = np.zeros((r.size, n, n))
    E[np.arange(r.size), r, c] = 1.0
    E[np.arange(r.size), c, r] = 1.0
    return E


def _settings(max_iter: int) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = int(max_iter)
    return s


def solve_eliminated_direct(
    M1: np.ndarray,
    M2: np.ndarray,
    *,
    kappa: float,
    mu: float,
    lmi_margin: float,
    cond_cap: float,
    objective: str,
    max_iter: int = 200,
) -> tuple[str, np.ndarray | None, np.ndarray | None]:
    """Solve the eliminated Theorem-2 SDP; returns ``(status, Phi, Gamma)``.

    ``status`` is ``"optimal"``, ``"infeasible"`` or another lower-case Clarabel status.
    """
    n = M1.shape[0]
    r = M2.shape[1]
    Eb = _bases(n)  # (kphi, n, n)
    kphi = Eb.shape[0]
    nv = kphi + r * n + 1
    eps = float(lmi_margin)
    I = np.eye(n)
    sI = svec(I)
    # thm4: s = -L(x) in PSD, with L(x) = L0 + sum_k x_k L_k -> A_k = svec(L_k), b = -svec(L0)
    Lphi = M1 @ Eb + np.swapaxes(M1 @ Eb, -1, -2) + kappa * Eb  # (kphi, n, n)
    Fg = np.zeros((r * n, r, n))
    Fg[np.arange(r * n), np.repeat(np.arange(r), n), np.tile(np.arange(n), r)] = 1.0
    Lg = M2 @ Fg  # (r n, n, n)
    Lg = Lg + np.swapaxes(Lg, -1, -2)
    d = kphi
    A_lmi = np.zeros((d, nv))
    A_lmi[:, :kphi] = svec(Lphi).T
    if r:
        A_lmi[:, kphi : kphi + r * n] = svec(Lg).T
    b_lmi = -(mu + eps) * sI
    # Phi - eps I in PSD: s = svec(Phi) - eps svec(I) = b - A x
    A_pos = np.zeros((d, nv))
    A_pos[:, :kphi] = -svec(Eb).T
    b_pos = -eps * sI
    blocks_A, blocks_b, cones = [A_lmi, A_pos], [b_lmi, b_pos], [d, d]
    q = np.zeros(nv)
    if objective == "max_alpha1":
        # t I - Phi in PSD
        A_up = np.zeros((d, nv))
        A_up[:, :kphi] = svec(Eb).T
        A_up[:, -1] = -sI
        # Phi - (t / cap) I in PSD
        A_lo = np.zeros((d, nv))
        A_lo[:, :kphi] = -svec(Eb).T
        A_lo[:, -1] = sI / float(cond_cap)
        blocks_A += [A_up, A_lo]
        blocks_b += [np.zeros(d), np.zeros(d)]
        cones += [d, d]
        q[-1] = 1.0
    else:
        # feasibility: pin t to 0 with a zero cone so the variable count stays fixed
        blocks_A.append(np.eye(1, nv, nv - 1))
        blocks_b.append(np.zeros(1))
    A = sp.csc_matrix(np.vstack(blocks_A))
    b = np.concatenate(blocks_b)
    cone_objs = [clarabel.PSDTriangleConeT(n) for _ in cones]
    if objective != "max_alpha1":
        cone_objs.append(clarabel.ZeroConeT(1))
    P = sp.csc_matrix((nv, nv))
    solver = clarabel.DefaultSolver(P, q, A, b, cone_objs, _settings(max_iter))
    sol = solver.solve()
    status = str(sol.status)
    label = {
        "Solved": "optimal",
        "PrimalInfeasible": "infeasible",
        "DualInfeasible": "unbounded",
        "AlmostSolved": "optimal_inaccurate",
        "AlmostPrimalInfeasible": "infeasible_inaccurate",
    }.get(status, status.lower())
    if label != "optimal":
        return label, None, None
    x = np.asarray(sol.x)
    r_idx, c_idx, _ = _triu(n)
    Phi = np.zeros((n, n))
    Phi[r_idx, c_idx] = x[:kphi]
    Phi[c_idx, r_idx] = x[:kphi]
    Gam = x[kphi : kphi + r * n].reshape(r, n)
    return "optimal", Phi, Gam
