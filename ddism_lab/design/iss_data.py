"""Data-side linear algebra of Theorem 2: ``Delta``/``E``, the data checks, ``G_2``, refinement.

- :func:`data_matrices`: ``Delta = Z(X)`` (eq. ``PD``) and ``E = X^+ - D W`` (eq. ``data_ct``);
- :func:`check_data_batch` / :func:`check_data`: richness (Remark 3) and consistency (Lemma 1);
- :func:`solve_g2`: least-squares ``G_2`` of eqs. ``thm1``, ``thm2``;
- :func:`refine_gains`: iterative refinement of ``G = [G_1, G_2]`` in the data's (extended)
  precision.

Split out of :mod:`ddism_lab.design.iss`, which re-exports every name.
"""

from __future__ import annotations

import contextlib

import numpy as np

from ddism_lab.design.iss_settings import ISSSettings
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "data_matrices",
    "check_data_batch",
    "check_data",
    "solve_g2",
    "refine_gains",
    "pinv_from_svd",
]


def pinv_from_svd(u: np.ndarray, s: np.ndarray, vt: np.ndarray, rcond: float = 1e-15) -> np.ndarray:
    """``np.linalg.pinv`` from the thin SVD ``u, s, vt = np.linalg.svd(a, full_matrices=False)``.

    The same operations as numpy's ``pinv(a, rcond)`` after its own SVD, so the same numbers
    (bit for bit); lets the design reuse one factorisation where it needs both the SVD of a
    matrix (checks) and its pseudo-inverse (least squares). Works on stacks.

    Examples
    --------
    >>> a = np.arange(6.0).reshape(2, 3)
    >>> bool((pinv_from_svd(*np.linalg.svd(a, full_matrices=False)) == np.linalg.pinv(a)).all())
    True
    """
    rc = np.asarray(rcond)
    s = np.array(s, copy=True)
    cutoff = rc[..., None] * np.amax(s, axis=-1, keepdims=True)
    large = s > cutoff
    s = np.divide(1, s, where=large, out=s)
    s[~large] = 0
    return np.matmul(np.swapaxes(vt, -1, -2), np.multiply(s[..., None], np.swapaxes(u, -1, -2)))


def data_matrices(
    dictionary, X: np.ndarray, Xdot: np.ndarray, DW: np.ndarray, *, keep_precision: bool = False
):
    """``Delta = Z(X)`` (z x T, eq. ``PD``) and ``E = X^+ - D W`` (n x T) for a batch.

    Accepts a shard: ``X`` (S, n, T) gives ``Delta`` (S, z, T) and ``E`` (S, n, T). With
    extended-precision derivative samples (``Xdot`` in ``np.longdouble``, ``data.precision``)
    both are formed in ``np.longdouble`` and returned so if ``keep_precision``, else as float64.
    """
    dt = np.result_type(Xdot.dtype, np.float64)
    Delta = np.swapaxes(dictionary.transform(np.swapaxes(X.astype(dt, copy=False), -1, -2)), -1, -2)
    E = Xdot - DW
    if not keep_precision:
        Delta, E = Delta.astype(float, copy=False), E.astype(float, copy=False)
    return Delta, E


def refine_gains(
    Delta: np.ndarray,
    E: np.ndarray,
    G: np.ndarray,
    n: int,
    iterations: int = 2,
    U: np.ndarray | None = None,
    *,
    pinvA: np.ndarray | None = None,
    pinvD: np.ndarray | None = None,
) -> np.ndarray:
    """Iterative refinement of ``G = [G_1, G_2]`` in the precision of ``Delta`` and ``E``.

    The SDP and the pseudo-inverses run in float64; this pushes the equalities the controller
    relies on down to the data's own rounding (``np.longdouble`` data, ``data.precision``):

    - ``Delta G_1 = [I; 0]`` (``G_1 = Y P`` with eq. ``thm3``, ``Delta Y = [Phi; 0]``),
    - ``Delta G_2 = [0; I]`` and ``E G_2 = 0`` (eqs. ``thm1``, ``thm2``: the cancellation).

    Each step adds the float64 least-squares correction of the residual computed in the data's
    precision, so the residuals fall from ~1e-16 ``|Delta||G|`` to ~1e-19 ``|Delta||G|``. Lemma 1's
    closed loop ``A + B K = E G + A (I - Delta G)`` then equals the data-based ``F = E G`` of eq.
    ``transient_new`` to that precision, which is what the sliding variable needs when ``Z(x)``
    is huge (``x1**2 = 2.5e11`` from the paper's ``[-5e5, 5e5]``). Changes of ``G_1`` are
    ~1e-16 relative: the LMI (verified afterwards with the refined numbers) keeps its margin.

    Parameters
    ----------
    Delta : ndarray, shape (S, z, T)
    E : ndarray, shape (S, n, T)
    G : ndarray, shape (S, T, z)
        Float64 gains from :func:`solve_iss_batch`.
    n : int
        States (the linear block of ``Z``).
    iterations : int
        Refinement steps (two reach the data's rounding).
    U : ndarray, shape (S, m, T), optional
        Inputs. Given, the ``G_1`` corrections solve ``[Delta; U] d = [R; 0]``: they leave
        ``K_1 = U G_1`` unchanged and move the closed loop ``E G_1`` by only ``A R`` (``R`` the
        residual), whereas the minimum-norm ``Delta^+ R`` moves it by ``E Delta^+ R``, which
        ``cond(Delta)`` can make larger than the LMI's margin.
    pinvA, pinvD : ndarray, optional
        The two pseudo-inverses if already at hand (the same numbers as computed here):
        ``pinvA`` (S, T, z + n) of the row-scaled ``[Delta; E]`` in float64 (``solve_g2``'s,
        ``return_pinv=True``), ``pinvD`` (S, T, z) the first ``z`` columns of the
        pseudo-inverse of ``[Delta; U]`` (``Delta`` if ``U`` is None).

    Returns
    -------
    ndarray, shape (S, T, z), in the dtype of ``Delta``
    """
    dt = np.result_type(Delta.dtype, np.float64)
    S, z, T = Delta.shape
    G = np.array(G, dtype=dt)
    if S == 0:
        return G
    A = np.concatenate([Delta, E.astype(dt, copy=False)], axis=1)  # (S, z + n, T)
    A64 = A.astype(float)
    scale = 1.0 / np.maximum(np.linalg.norm(A64, axis=2, keepdims=True), 1e-300)
    if pinvA is None:
        pinvA = np.linalg.pinv(A64 * scale, rcond=1e-15)  # (S, T, z + n): G_2 columns
    if pinvD is None and U is None:
        pinvD = np.linalg.pinv(A64[:, :z], rcond=1e-15)  # (S, T, z): G_1 columns
    elif pinvD is None:
        DU = np.concatenate([A64[:, :z], np.asarray(U, float)], axis=1)  # (S, z + m, T)
        pinvD = np.linalg.pinv(DU, rcond=1e-15)[:, :, :z]  # [Delta; U] d = [R; 0]
    J2 = np.zeros((z + n, z - n), dt)
    J2[n:z] = np.eye(z - n)
    J1 = np.zeros((z, n), dt)
    J1[:n] = np.eye(n)
    for _ in range(iterations):
        R2 = (J2 - A @ G[:, :, n:]) * scale
        G[:, :, n:] += pinvA @ R2.astype(float)
        R1 = J1 - Delta @ G[:, :, :n]
        G[:, :, :n] += pinvD @ R1.astype(float)
    return G


def _row_rel(res: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per-subsystem ``||res||_F / ||ref||_F`` for stacks (S, a, b)."""
    num = np.sqrt(np.einsum("sij,sij->s", res, res))
    den = np.sqrt(np.einsum("sij,sij->s", ref, ref))
    return num / np.maximum(den, 1e-300)


def check_data_batch(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    U: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    settings: ISSSettings,
    factors: dict | None = None,
) -> tuple[np.ndarray, list[str], dict[str, np.ndarray]]:
    """Richness (Remark 3) and consistency (Lemma 1) of a shard's data, vectorised.

    Parameters
    ----------
    Delta, Deltabar : ndarray, shape (S, z, T)
    U : ndarray, shape (S, m, T)
    E, Ebar : ndarray, shape (S, n, T)
        ``X^+ - D W`` and its zero-input twin.
    settings : ISSSettings
    factors : dict, optional
        Receives the SVDs ``(u, s, vt)`` the checks take (rows with non-finite data: of
        zeros), for the design's later least squares (:func:`pinv_from_svd`): ``"Delta"``
        (full), ``"DU"`` of ``[Delta; U]`` and ``"Dbar"`` of ``Deltabar`` (thin). Given, the
        richness check reads the singular values of ``Delta`` and ``Deltabar`` from these
        factorisations (not from a values-only SVD: the same values up to LAPACK's rounding).

    Returns
    -------
    status : ndarray of int8, shape (S,)
    messages : list of str
    diagnostics : dict of (S,) arrays
        ``cond_delta``, ``cond_delta_bar``, ``res_data``, ``res_data_bar``.
    """
    S, z, T = Delta.shape
    status = np.full(S, int(Status.CERTIFIED), np.int8)
    msgs = [""] * S
    nan = np.full(S, np.nan)
    keys = (
        "cond_delta",
        "cond_delta_bar",
        "rank_delta",
        "rank_delta_bar",
        "res_data",
        "res_data_bar",
    )
    diag = {k: nan.copy() for k in keys}

    def fail(mask: np.ndarray, st: Status, text) -> None:
        for r in np.flatnonzero(mask & (status == int(Status.CERTIFIED))):
            status[r] = int(st)
            msgs[r] = text(r) if callable(text) else text

    arrays = {"Delta": Delta, "Delta_bar": Deltabar, "U": U, "E": E, "E_bar": Ebar}
    finite = np.ones(S, bool)
    for name, a in arrays.items():
        bad = ~np.isfinite(a).reshape(S, -1).all(axis=1)
        fail(bad, Status.DATA_INVALID, f"{name} contains NaN or inf; {HINTS[Status.DATA_INVALID]}")
        finite &= ~bad
    with np.errstate(invalid="ignore"):
        # the linear block of Z comes first: rows :n of Delta are the sampled states
        n_ = E.shape[1]
        big = np.fmax(
            np.abs(np.where(finite[:, None, None], Delta[:, :n_], 0)).reshape(S, -1).max(axis=1),
            np.abs(np.where(finite[:, None, None], Deltabar[:, :n_], 0)).reshape(S, -1).max(axis=1),
        )
    fail(
        finite & (big > settings.data_bound),
        Status.DATA_UNBOUNDED,
        lambda r: (
            f"the sampled states reach |x|={big[r]:.3g} > {settings.data_bound:g} (the open "
            f"loop escaped during collection); {HINTS[Status.DATA_UNBOUNDED]}"
        ),
    )
    finite &= ~(big > settings.data_bound)
    if T <= z:
        fail(
            np.ones(S, bool),
            Status.DATA_NOT_RICH,
            f"T={T} samples but the dictionary has z_i={z} terms: Remark 3 needs T > z_i; "
            f"set data.T >= {z + 1}",
        )
        return status, msgs, diag
    if not finite.any():
        return status, msgs, diag
    safe = lambda a: np.where(finite[:, None, None], a, 0.0)  # noqa: E731 - svd needs finite input
    for name, a in (("Delta", Delta), ("Delta_bar", Deltabar), ("U", U)):
        sv = None
        if factors is not None and name != "U":
            # the factorisations the design needs anyway (full SVD of Delta: null space and
            # Delta^+; thin SVD of bar Delta: the consistency residual and bar Delta^+)
            with contextlib.suppress(np.linalg.LinAlgError):
                f = np.linalg.svd(safe(a), full_matrices=name != "Delta_bar")
                factors["Delta" if name == "Delta" else "Dbar"] = f
                sv = f[1]
        if sv is None:
            sv = np.linalg.svd(safe(a), compute_uv=False)
        rows = a.shape[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
        deficient = (sv[:, 0] == 0) | (sv[:, -1] <= settings.rank_tol * sv[:, 0])
        rank = (sv > settings.rank_tol * np.maximum(sv[:, :1], 1e-300)).sum(axis=1)
        if name != "U":
            suffix = "" if name == "Delta" else "_bar"
            diag["cond_delta" + suffix] = np.where(finite, cond, np.nan)
            diag["rank_delta" + suffix] = np.where(finite, rank, np.nan)
        hint = HINTS[Status.DATA_NOT_RICH]
        if name == "Delta_bar":  # a longer zero-input record rarely helps (invariant sets)
            hint = (
                "the zero-input trajectory may lie on an invariant set (rank-deficient whatever "
                "T): Algorithm 1 collects several experiment pairs from new initial states "
                "(data.experiments); or raise data.x0_amplitude"
            )
        fail(
            deficient & finite,
            Status.DATA_NOT_RICH,
            lambda r, name=name, rows=rows, rank=rank, cond=cond, hint=hint: (
                f"{name} has rank {rank[r]} < {rows} (not full row rank, cond={cond[r]:.3g}); "
                f"{hint}"
            ),
        )
    # Lemma 1 consistency: E = [A B][Delta; U] and E_bar = A Delta_bar must hold for some A, B;
    # residual of projecting E on the row space (only informative when T > z + m, resp. T > z).
    for key, M, rhs in (
        ("res_data", np.concatenate([Delta, U], axis=1), E),
        ("res_data_bar", Deltabar, Ebar),
    ):
        name = "DU" if key == "res_data" else "Dbar"
        if factors is not None and name in factors:
            Uk, sk, Vt = factors[name]
        else:
            Uk, sk, Vt = np.linalg.svd(safe(M), full_matrices=False)
            if factors is not None:
                factors[name] = (Uk, sk, Vt)
        rhs = safe(rhs)
        proj = (rhs @ np.swapaxes(Vt, 1, 2)) @ Vt
        diag[key] = np.where(finite, _row_rel(rhs - proj, rhs), np.nan)
    worst = np.fmax(diag["res_data"], diag["res_data_bar"])
    fail(
        worst > settings.residual_tol,
        Status.MODEL_MISMATCH,
        lambda r: (
            f"data equations residual {worst[r]:.3g} > design.residual_tol="
            f"{settings.residual_tol:g}; {HINTS[Status.MODEL_MISMATCH]}"
        ),
    )
    return status, msgs, diag


def check_data(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    U: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    n: int,
    settings: ISSSettings,
) -> tuple[Status, str, dict]:
    """Richness (Remark 3) and consistency (Lemma 1) of one subsystem's data.

    Returns the status, a message, and diagnostics (condition numbers, residuals).
    """
    st, msgs, diag = check_data_batch(
        Delta[None], Deltabar[None], U[None], E[None], Ebar[None], settings
    )
    return Status(int(st[0])), msgs[0], {k: float(v[0]) for k, v in diag.items()}


def solve_g2(Delta: np.ndarray, E: np.ndarray, n: int, *, return_pinv: bool = False):
    """Least-squares ``G_2`` of ``[Delta; E] G_2 = [[0; I]; 0]`` (thm1, thm2).

    Works on one subsystem (z, T) or a stack (S, z, T); returns ``G_2`` and the max-abs
    residual (per subsystem for a stack), and with ``return_pinv`` the pseudo-inverse of the
    row-scaled ``[Delta; E]`` too (which :func:`refine_gains` reuses).
    """
    single = Delta.ndim == 2
    if single:
        Delta, E = Delta[None], E[None]
    S, z, T = Delta.shape
    J = np.concatenate([np.zeros((n, z - n)), np.eye(z - n), np.zeros((n, z - n))])
    A = np.concatenate([Delta, E], axis=1)
    # row scaling keeps the least-squares problem balanced between the two blocks
    scale = 1.0 / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    As = A * scale
    pinv = np.linalg.pinv(As, rcond=1e-15)
    G2 = pinv @ (J[None] * scale)
    # one step of iterative refinement recovers most of what cond(Delta) costs in accuracy
    G2 = G2 + pinv @ ((J[None] - A @ G2) * scale)
    res = np.abs(A @ G2 - J).reshape(S, -1).max(axis=1)
    out = (G2[0], res[0], pinv[0]) if single else (G2, res, pinv)
    return out if return_pinv else out[:2]
