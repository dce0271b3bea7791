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


@lru_cache(maxsize=8)
def _settings(max_iter: int) -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.max_iter = int(max_iter)
    return s


@lru_cache(maxsize=32)
def _structure(n: int, r: int, objective: str):
    """Constant parts of the conic problem for a shape: (A template, b, q, cones, pattern)."""
    Eb = _bases(n)
    kphi = Eb.shape[0]
    nv = kphi + r * n + 1
    d = kphi
    sI = svec(np.eye(n))
    sE = svec(Eb).T  # (d, kphi)
    n_blocks = 4 if objective == "max_alpha1" else 2
    rows = n_blocks * d + (0 if objective == "max_alpha1" else 1)
    A = np.zeros((rows, nv))
    b = np.zeros(rows)
    # block 0 (thm4) is data-dependent; filled per solve
    # block 1: Phi - eps I in PSD -> s = svec(Phi) - eps svec(I)
    A[d : 2 * d, :kphi] = -sE
    if objective == "max_alpha1":
        A[2 * d : 3 * d, :kphi] = sE  # t I - Phi in PSD
        A[2 * d : 3 * d, -1] = -sI
        A[3 * d : 4 * d, :kphi] = -sE  # Phi - (t / cap) I in PSD (t column set per solve)
    else:
        A[-1, -1] = 1.0  # feasibility: t pinned to 0 by a zero cone
    q = np.zeros(nv)
    if objective == "max_alpha1":
        q[-1] = 1.0
    cones = [clarabel.PSDTriangleConeT(n) for _ in range(n_blocks)]
    if objective != "max_alpha1":
        cones.append(clarabel.ZeroConeT(1))
    indices = np.tile(np.arange(rows, dtype=np.int64), nv)
    indptr = np.arange(0, rows * nv + 1, rows, dtype=np.int64)
    P = sp.csc_matrix((nv, nv))
    return A, b, q, cones, indices, indptr, P, sI, kphi, d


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
    A0, b0, q, cones, indices, indptr, P, sI, kphi, d = _structure(n, r, objective)
    Eb = _bases(n)
    eps = float(lmi_margin)
    A = A0.copy()
    b = b0.copy()
    # thm4: s = -L(x) in PSD, L(x) = L0 + sum_k x_k L_k -> A_k = svec(L_k), b = -svec(L0)
    ME = M1 @ Eb
    A[:d, :kphi] = svec(ME + np.swapaxes(ME, -1, -2) + kappa * Eb).T
    if r:
        # Gamma entry (p, q): M2 e_p e_q' + e_q e_p' M2'
        Lg = np.zeros((r, n, n, n))
        for p in range(r):
            for qq in range(n):
                Lg[p, qq, :, qq] += M2[:, p]
                Lg[p, qq, qq, :] += M2[:, p]
        A[:d, kphi : kphi + r * n] = svec(Lg.reshape(r * n, n, n)).T
    b[:d] = -(mu + eps) * sI
    b[d : 2 * d] = -eps * sI
    if objective == "max_alpha1":
        A[3 * d : 4 * d, -1] = sI / float(cond_cap)
    Acsc = sp.csc_matrix((A.ravel(order="F"), indices, indptr), shape=A.shape)
    solver = clarabel.DefaultSolver(P, q, Acsc, b, cones, _settings(int(max_iter)))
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
