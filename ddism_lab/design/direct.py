"""The eliminated Theorem-2 SDP in hand-assembled conic form, passed straight to Clarabel.

Same problem as :class:`ddism_lab.design.iss.ISSProblem` with ``formulation="eliminated"``
(variables ``Phi`` (symmetric), ``Gamma`` ((T - z) x n) and ``t``; constraints
``-(M1 Phi + Phi M1' + M2 Gamma + Gamma' M2' + kappa Phi + (mu + eps) I) >= 0`` (thm4),
``Phi >= eps I`` and, for ``max_alpha1``, ``t I >= Phi >= (t / cond_cap) I``), without cvxpy's
per-solve canonicalisation overhead. With ``gain_weight > 0`` (beyond the paper) one more
variable ``beta`` and the block ``[[beta I_m, W], [W', Phi]] >= 0`` with ``W = U Y = Q1 Phi +
Q2 Gamma`` bound the linear gain ``K_1 = W P``: ``K_1 Phi K_1' <= beta I``, and
``gain_weight * beta`` is added to the objective (see ``ISSSettings.gain_weight``).
Clarabel's PSD triangle cone takes the upper triangle in column-major order with off-diagonal
entries scaled by sqrt(2).
"""

from __future__ import annotations

from functools import lru_cache

import clarabel
import numpy as np
import scipy.sparse as sp

__all__ = ["svec", "solve_eliminated_direct", "solve_reduced"]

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
    # 2x2 .. nxn PSD blocks have nothing to decompose; skipping the analysis halves setup time
    s.chordal_decomposition_enable = False
    return s


@lru_cache(maxsize=64)
def _structure(n: int, r: int, objective: str, m: int = 0, disk: bool = False):
    """Constant parts of the conic problem for a shape.

    Returns the dense template of ``A`` (data-independent blocks filled), the linear maps
    from ``vec(M1)`` and ``vec(M2)`` to the thm4 block, ``q``, the cones and ``svec(I)`` (the
    CSC pattern of ``A`` is :func:`_pattern`'s). At ``n = 2`` the 2 x 2 blocks go to Clarabel
    as second-order cones: ``rot`` maps the rows of :func:`assemble_batch`'s ``A`` and ``b``
    (svec order) to the cones' (the same problem; half the solve time on the paper's
    subsystems, 0.36 -> 0.19 ms per solve in Table I's runs, the same networks certified).
    ``m > 0`` adds the gain block (variable ``beta`` last); ``disk`` adds the spectral block
    ``[[Phi/2, Phi/2 + W/w], [(Phi/2 + W/w)', Phi/2]] >= 0`` (rows last, filled by
    :func:`assemble_batch`).
    """
    Eb = _bases(n)
    kphi = Eb.shape[0]
    nv = kphi + r * n + 1 + (1 if m else 0)
    d = kphi
    sI = svec(np.eye(n))
    sE = svec(Eb).T  # (d, kphi)
    n_blocks = 4 if objective == "max_alpha1" else 2
    rows0 = n_blocks * d + (0 if objective == "max_alpha1" else 1)
    dg = (m + n) * (m + n + 1) // 2 if m else 0
    dd = n * (2 * n + 1) if disk else 0
    rows = rows0 + dg + dd
    t_col = kphi + r * n
    A = np.zeros((rows, nv))
    A[:d, :kphi] = 0.0  # thm4 block: data-dependent
    A[d : 2 * d, :kphi] = -sE  # Phi - eps I in PSD
    if objective == "max_alpha1":
        A[2 * d : 3 * d, :kphi] = sE  # t I - Phi in PSD
        A[2 * d : 3 * d, t_col] = -sI
        A[3 * d : 4 * d, :kphi] = -sE  # Phi - (t / cap) I in PSD (t column set per solve)
    else:
        A[rows0 - 1, t_col] = 1.0  # feasibility: t pinned to 0 by a zero cone
    gain = None
    if m:
        # [[beta I_m, W], [W', Phi]] in PSD: the beta and Phi parts are constant; the W part
        # (rows a < m, columns m + c) is data-dependent and filled by assemble_batch
        gr, gc, gw = _triu(m + n)
        g_rows = rows0 + np.arange(dg)
        for k in range(dg):
            a, c = gr[k], gc[k]
            if c < m:
                if a == c:
                    A[g_rows[k], -1] = -1.0
            elif a >= m:
                A[g_rows[k], :kphi] = -gw[k] * Eb[:, a - m, c - m]
        w_sel = np.flatnonzero((gr < m) & (gc >= m))
        gain = {
            "rows": g_rows[w_sel],
            "a": gr[w_sel],
            "c": gc[w_sel] - m,
            "w": gw[w_sel],
        }
    # thm4 block is linear in M1 (through M1 E_k + E_k M1') and in M2 (through
    # M2 e_p e_q' + e_q e_p' M2'): precompute the maps vec(M) -> block entries
    T1 = np.zeros((d, kphi, n * n))
    for a in range(n):
        for c in range(n):
            Mb = np.zeros((n, n))
            Mb[a, c] = 1.0
            ME = Mb @ Eb
            T1[:, :, a * n + c] = svec(ME + np.swapaxes(ME, -1, -2)).T
    T2 = np.zeros((d, r * n, n * r))
    for p in range(r):
        for qq in range(n):
            for a in range(n):
                L = np.zeros((n, n))
                L[a, qq] += 1.0
                L[qq, a] += 1.0
                # coefficient of M2[a, p] in the column of Gamma[p, qq]
                T2[:, p * n + qq, a * r + p] = svec(L)
    q = np.zeros(nv)
    if objective == "max_alpha1":
        q[t_col] = 1.0
    cones = [clarabel.PSDTriangleConeT(n) for _ in range(n_blocks)]
    if objective != "max_alpha1":
        cones.append(clarabel.ZeroConeT(1))
    if m:
        cones.append(clarabel.PSDTriangleConeT(m + n))
    if disk:
        cones.append(clarabel.PSDTriangleConeT(2 * n))
    rot = None
    if n == 2:
        # a 2 x 2 block svec (a, sqrt2 b, c) is PSD iff ((a + c) / sqrt2, (a - c) / sqrt2,
        # sqrt2 b) is in the second-order cone: the same set and (up to a constant) the same
        # barrier, log(a c - b^2), so the same central path; Clarabel's SOC steps are cheaper
        rot = np.eye(rows)
        h = np.sqrt(0.5)
        R = np.array([[h, 0.0, h], [h, 0.0, -h], [0.0, 1.0, 0.0]])
        for k in range(n_blocks):
            rot[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = R
        cones[:n_blocks] = [clarabel.SecondOrderConeT(3) for _ in range(n_blocks)]
    P = sp.csc_matrix((nv, nv))
    return {
        "A": A,
        "T1": T1,
        "T2": T2,
        "sE": sE,
        "q": q,
        "cones": cones,
        "P": P,
        "sI": sI,
        "kphi": kphi,
        "d": d,
        "rows": rows,
        "nv": nv,
        "t_col": t_col,
        "gain": gain,
        "Eb": Eb,
        "disk_rows": np.arange(rows0 + dg, rows),
        "rot": rot,
    }


@lru_cache(maxsize=64)
def _pattern(n: int, r: int, objective: str, m: int = 0, disk: bool = False):
    """The CSC matrix of ``A``'s nonzero pattern for a shape, and where its entries sit in
    ``A.ravel(order="F")``.

    The pattern is that of :func:`assemble_batch` at generic data (random ``M1``, ``M2``,
    ``kappa``, ``mu``, gain and disk inputs): an entry nonzero there is nonzero for almost every
    subsystem; one that is zero there is zero for every subsystem (it is a constant of the
    formulation). A subsystem's own zeros stay explicit entries, so every subsystem of a shape
    gets the same KKT pattern. The matrix's data are overwritten before each solve (Clarabel
    copies the matrix into its own storage, so the reuse is safe).
    """
    rng = np.random.default_rng(0)
    A, _ = assemble_batch(
        rng.uniform(1.0, 2.0, (1, n, n)),
        rng.uniform(1.0, 2.0, (1, n, r)),
        np.array([0.7]),
        np.array([1.3]),
        lmi_margin=1e-3,
        cond_cap=1e3,
        objective=objective,
        Q1=rng.uniform(1.0, 2.0, (1, m, n)) if m else None,
        Q2=rng.uniform(1.0, 2.0, (1, m, r)) if m else None,
        disk=np.array([1.7]) if disk else None,
    )
    rot = _structure(n, r, objective, m, disk)["rot"]
    csc = sp.csc_matrix(A[0] if rot is None else rot @ A[0])
    csc.sort_indices()
    cols = np.repeat(np.arange(csc.shape[1]), np.diff(csc.indptr))
    pick = cols * csc.shape[0] + csc.indices  # column-major position of each stored entry
    return csc, pick


def assemble_batch(
    M1: np.ndarray,
    M2: np.ndarray,
    kappa: np.ndarray,
    mu: np.ndarray,
    *,
    lmi_margin: float,
    cond_cap: float,
    objective: str,
    Q1: np.ndarray | None = None,
    Q2: np.ndarray | None = None,
    disk: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Conic data ``A`` (S, rows, nv) and ``b`` (S, rows) for a stack of subsystems.

    ``Q1`` (S, m, n) and ``Q2`` (S, m, r), with ``U Y = Q1 Phi + Q2 Gamma``, add the gain block.
    ``disk`` (S,) of ``omega_i > 0`` adds the spectral block (eq. ``thm4``'s ``W = E Y = M1 Phi +
    M2 Gamma`` is ``F_1 Phi`` with ``F_1 = E Y P`` the data-based closed loop's linear block):
    ``[[r Phi, q Phi + W], [(q Phi + W)', r Phi]] >= 0`` with ``q = r = omega / 2`` puts every
    eigenvalue of ``F_1`` in the disk of centre ``-omega/2`` and radius ``omega/2``
    (Chilali-Gahinet LMI region, Lyapunov matrix ``Phi``), so ``|lambda| <= omega``; scaled by
    ``1 / omega``.
    """
    S, n, _ = M1.shape
    r = M2.shape[2]
    m = 0 if Q1 is None else Q1.shape[1]
    st = _structure(n, r, objective, m, disk is not None)
    d, kphi = st["d"], st["kphi"]
    A = np.broadcast_to(st["A"], (S, *st["A"].shape)).copy()
    A[:, :d, :kphi] = (
        np.einsum("dkj,sj->sdk", st["T1"], M1.reshape(S, -1))
        + np.asarray(kappa, float)[:, None, None] * st["sE"]
    )
    if r:
        A[:, :d, kphi : kphi + r * n] = np.einsum("dkj,sj->sdk", st["T2"], M2.reshape(S, -1))
    if objective == "max_alpha1":
        A[:, 3 * d : 4 * d, st["t_col"]] = st["sI"] / float(cond_cap)
    if m:
        g = st["gain"]
        # W[a, c] = sum_k (Q1 E_k)[a, c] phi_k + sum_p Q2[a, p] Gamma[p, c]
        Q1E = np.einsum("sab,kbc->sack", Q1, st["Eb"])  # (S, m, n, kphi)
        A[:, g["rows"], :kphi] = -g["w"][None, :, None] * Q1E[:, g["a"], g["c"], :]
        for p in range(r):
            A[:, g["rows"], kphi + p * n + g["c"]] = -g["w"][None, :] * Q2[:, g["a"], p]
    if disk is not None:
        Eb = st["Eb"]
        inv = 1.0 / np.asarray(disk, float)  # (S,)
        W = np.einsum("sab,kbc->skac", M1, Eb) * inv[:, None, None, None]  # (S, kphi, n, n)
        L = np.zeros((S, kphi + r * n, 2 * n, 2 * n))
        half = 0.5 * Eb[None]
        L[:, :kphi, :n, :n] = half
        L[:, :kphi, n:, n:] = half
        L[:, :kphi, :n, n:] = half + W
        L[:, :kphi, n:, :n] = np.swapaxes(half + W, -1, -2)
        for p in range(r):
            for qq in range(n):
                col = kphi + p * n + qq
                L[:, col, :n, n + qq] = M2[:, :, p] * inv[:, None]
                L[:, col, n + qq, :n] = M2[:, :, p] * inv[:, None]
        A[:, st["disk_rows"], : kphi + r * n] = -np.swapaxes(svec(L), 1, 2)
    b = np.zeros((S, st["rows"]))
    eps = float(lmi_margin)
    b[:, :d] = -(np.asarray(mu, float)[:, None] + eps) * st["sI"]
    b[:, d : 2 * d] = -eps * st["sI"]
    # each A[s] column-major (Fortran-contiguous), the order solve_assembled hands to the CSC
    # matrix: A[s].ravel(order="F") is then a view, not a copy per solve
    return np.swapaxes(np.ascontiguousarray(np.swapaxes(A, 1, 2)), 1, 2), b


_LABELS = {
    "Solved": "optimal",
    "PrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostSolved": "optimal_inaccurate",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
}


def solve_assembled(
    A: np.ndarray,
    b: np.ndarray,
    n: int,
    r: int,
    objective: str,
    max_iter: int = 200,
    *,
    m: int = 0,
    gain_weight: float = 0.0,
    disk: bool = False,
) -> tuple[str, np.ndarray | None, np.ndarray | None]:
    """Solve one assembled problem; returns ``(status, Phi, Gamma)``."""
    st = _structure(n, r, objective, m, disk)
    if n >= 4:
        # bigger subsystems: drop every zero of A (the structural ones, half of A, and those of
        # the plant, e.g. unactuated rows), so Clarabel factors a sparser KKT system
        Acsc = sp.csc_matrix(A)
    else:
        # small ones: the formulation's nonzero pattern, filled in place (cheaper than building
        # a CSC matrix per solve; Clarabel's KKT system then has a third of the dense pattern's
        # entries: 14 % faster per solve at n = 2, the same problem up to Clarabel's tolerances)
        Acsc, pick = _pattern(n, r, objective, m, disk)
        if st["rot"] is not None:  # 2 x 2 blocks as second-order cones (_structure)
            A, b = (st["rot"] @ A).T, st["rot"] @ b  # the transpose: column-major order
            Acsc.data[:] = A.ravel()[pick]
        else:
            Acsc.data[:] = A.ravel(order="F")[pick]
    q = st["q"]
    if m:
        q = q.copy()
        q[-1] = float(gain_weight)
    solver = clarabel.DefaultSolver(st["P"], q, Acsc, b, st["cones"], _settings(max_iter))
    sol = solver.solve()
    label = _LABELS.get(str(sol.status), str(sol.status).lower())
    # an almost-solved point is returned too (callers decide; every certificate is verified
    # afterwards with the returned numbers, design.verify)
    if label not in ("optimal", "optimal_inaccurate"):
        return label, None, None
    x = np.asarray(sol.x)
    kphi = st["kphi"]
    r_idx, c_idx, _ = _triu(n)
    Phi = np.zeros((n, n))
    Phi[r_idx, c_idx] = x[:kphi]
    Phi[c_idx, r_idx] = x[:kphi]
    return label, Phi, x[kphi : kphi + r * n].reshape(r, n)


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
    """Solve the eliminated Theorem-2 SDP for one subsystem; returns ``(status, Phi, Gamma)``.

    ``status`` is ``"optimal"``, ``"infeasible"`` or another lower-case Clarabel status.
    """
    A, b = assemble_batch(
        M1[None],
        M2[None],
        np.array([kappa]),
        np.array([mu]),
        lmi_margin=lmi_margin,
        cond_cap=cond_cap,
        objective=objective,
    )
    return solve_assembled(A[0], b[0], M1.shape[0], M2.shape[1], objective, max_iter)


def solve_reduced(
    M1: np.ndarray,
    Nn: np.ndarray,
    *,
    kappa: float,
    mu: float,
    lmi_margin: float,
    cond_cap: float,
    objective: str,
    max_iter: int = 200,
) -> tuple[str, np.ndarray | None]:
    """The paper's SDP with ``Gamma`` eliminated; returns ``(status, Phi)``.

    Elimination lemma: ``M1 Phi + Phi M1' + M2 Gamma + Gamma' M2' + kappa Phi + (mu + eps) I
    < 0`` has a solution ``Gamma`` if and only if ``N' (M1 Phi + Phi M1' + kappa Phi) N +
    (mu + eps) I < 0`` with ``N`` (``Nn``, n x k, orthonormal) spanning the complement of the
    range of ``M2`` (the unactuated directions). Same ``Phi`` feasible set and optimum, the
    eq. ``thm4`` block shrinks from n to k = n - rank(M2) and the ``(T - z) n`` coordinates of
    ``Gamma`` leave the problem; ``Gamma`` follows in closed form
    (:func:`ddism_lab.design.iss_region.closed_form_gamma`). For ``max_alpha1`` the two lower
    bounds ``Phi >= eps I`` and ``Phi >= (t / cond_cap) I`` are one block ``Phi >= s I`` with
    the scalars ``s >= eps``, ``s >= t / cond_cap`` (the same set, one n x n block less).
    """
    n = M1.shape[0]
    k = Nn.shape[1]
    Eb = _bases(n)
    kphi = Eb.shape[0]
    sE = svec(Eb).T  # (d, kphi): svec(Phi) = sE phi
    sI = svec(np.eye(n))
    d = sE.shape[0]
    eps = float(lmi_margin)
    blocks_A, blocks_b, cones = [], [], []
    alpha = objective == "max_alpha1"
    nv = kphi + (2 if alpha else 0)  # phi, then t and s
    if k:
        ME = M1[None] @ Eb + kappa * 0.5 * Eb  # (kphi, n, n): M1 E_j + kappa E_j / 2
        L = np.swapaxes(Nn, 0, 1)[None] @ (ME + np.swapaxes(ME, 1, 2)) @ Nn[None]
        A_red = np.zeros((k * (k + 1) // 2, nv))
        A_red[:, :kphi] = svec(L).T
        blocks_A.append(A_red)
        blocks_b.append(-(float(mu) + eps) * svec(np.eye(k)))
        cones.append(clarabel.PSDTriangleConeT(k))
    if alpha:
        t, sv = kphi, kphi + 1
        A1 = np.zeros((d, nv))  # t I - Phi in PSD
        A1[:, :kphi], A1[:, t] = sE, -sI
        A2 = np.zeros((d, nv))  # Phi - s I in PSD
        A2[:, :kphi], A2[:, sv] = -sE, sI
        A3 = np.zeros((2, nv))  # s - eps >= 0, s - t / cap >= 0
        A3[0, sv] = A3[1, sv] = -1.0
        A3[1, t] = 1.0 / float(cond_cap)
        blocks_A += [A1, A2, A3]
        blocks_b += [np.zeros(d), np.zeros(d), np.array([-eps, 0.0])]
        cones += [clarabel.PSDTriangleConeT(n), clarabel.PSDTriangleConeT(n)]
        cones.append(clarabel.NonnegativeConeT(2))
        q = np.zeros(nv)
        q[t] = 1.0
    else:
        A1 = np.zeros((d, nv))  # Phi - eps I in PSD
        A1[:, :kphi] = -sE
        blocks_A.append(A1)
        blocks_b.append(-eps * sI)
        cones.append(clarabel.PSDTriangleConeT(n))
        q = np.zeros(nv)
    A, b = np.vstack(blocks_A), np.concatenate(blocks_b)
    P = sp.csc_matrix((nv, nv))
    solver = clarabel.DefaultSolver(P, q, sp.csc_matrix(A), b, cones, _settings(max_iter))
    sol = solver.solve()
    label = _LABELS.get(str(sol.status), str(sol.status).lower())
    if label not in ("optimal", "optimal_inaccurate"):
        return label, None
    x = np.asarray(sol.x)
    r_idx, c_idx, _ = _triu(n)
    Phi = np.zeros((n, n))
    Phi[r_idx, c_idx] = x[:kphi]
    Phi[c_idx, r_idx] = x[:kphi]
    return label, Phi
