"""Automatic choice of ``kappa_i`` that maximises the network's small-gain margin.

The margin of Theorem 3 is ``min_j (-Xi_j)`` with (eq. ``comp con``)

    -Xi_j = kappa_j - c_j / alpha1_j(kappa_j),      c_j = sum_{i receives x_j} rho_i,

where ``rho_i = ||D_i||^2 / mu_i`` does not depend on any ``kappa`` and ``alpha1_j`` depends on
``kappa_j`` only through subsystem ``j``'s own SDP. The search therefore decouples: each
``kappa_j`` maximises its own ``-Xi_j`` given ``c_j``, and the network margin is the minimum of
the per-subsystem optima. ``alpha1(kappa)`` is sampled on a grid from the SDP of a few
subsystems of a class (the most conservative value is kept); the final design re-solves and
re-verifies every subsystem with its chosen ``kappa_j``, so the reported margin is the one
actually certified. :func:`alpha1_search` samples the same curve only where the network
margin's search needs it (``design.kappa_fallback``). ``mu_i`` is left alone: scaling
``(Phi_i, Y_i, mu_i)`` together leaves ``rho_i / alpha1_i`` unchanged for uniform ``mu``
(NUMERICS.md), so it is a normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.iss import ISSSettings, data_matrices, solve_iss_batch

__all__ = [
    "KappaCurve",
    "alpha1_curve",
    "alpha1_sampler",
    "alpha1_search",
    "choose_kappa",
    "DEFAULT_GRID",
]

DEFAULT_GRID = np.geomspace(0.01, 30.0, 61)


@dataclass
class KappaCurve:
    """``alpha1`` achievable by Theorem 2 as a function of ``kappa`` (for ``mu = 1``)."""

    kappa: np.ndarray
    alpha1: np.ndarray

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"kappa": self.kappa.tolist(), "alpha1": self.alpha1.tolist()}


def alpha1_sampler(dataset, dictionary, settings: ISSSettings, *, mu: float = 1.0):
    """``alpha1(kappa, rows)``: Theorem 2's optimum for the dataset's subsystems ``rows``.

    The data matrices are built once; each call solves the SDP (eq. ``thm-iss``) of ``rows``
    at ``kappa`` and returns their ``alpha1`` (NaN where infeasible), shape ``(len(rows),)``.
    """
    Delta, E = data_matrices(dictionary, dataset.X, dataset.Xdot, dataset.DW())
    # data that left the float range (a trajectory that blew up) have no SDP: NaN
    finite = np.isfinite(Delta).all(axis=(1, 2)) & np.isfinite(E).all(axis=(1, 2))
    finite &= np.isfinite(dataset.U).all(axis=(1, 2))

    def alpha1(kappa: float, rows) -> np.ndarray:
        rows = np.atleast_1d(np.asarray(rows, np.int64))
        out = np.full(rows.size, np.nan)
        good = finite[rows]
        r = rows[good]
        if r.size == 0:
            return out
        try:
            b = solve_iss_batch(
                Delta[r],
                E[r],
                dataset.U[r],
                n=dataset.n_states,
                kappa=np.full(r.size, float(kappa)),
                mu=np.full(r.size, float(mu)),
                D_norm=np.asarray(dataset.D_norm)[r],
                settings=settings,
            )
        except (np.linalg.LinAlgError, ValueError, ArithmeticError):
            return out  # degenerate data (e.g. rank-deficient to the SVD's limits): no SDP
        out[good] = b.alpha1
        return out

    return alpha1


def _min_alpha1(a: np.ndarray) -> float:
    return float(np.nanmin(a)) if np.isfinite(a).any() else float("nan")


def alpha1_curve(
    dataset, dictionary, settings: ISSSettings, *, grid: np.ndarray = DEFAULT_GRID, mu: float = 1.0
) -> KappaCurve:
    """Sample ``alpha1(kappa)`` on ``grid`` from the SDPs of the subsystems in ``dataset``.

    The minimum over the dataset's subsystems is kept (NaN where every one is infeasible).
    """
    alpha1 = alpha1_sampler(dataset, dictionary, settings, mu=mu)
    rows = np.arange(dataset.n_subsystems)
    out = np.array([_min_alpha1(alpha1(kap, rows)) for kap in grid])
    return KappaCurve(np.asarray(grid, float), out)


def alpha1_search(
    alpha1,
    n_samples: int,
    inflow: np.ndarray,
    *,
    grid: np.ndarray = DEFAULT_GRID,
    lead: int = 0,
    coarse: int = 6,
    confirm: bool = True,
) -> KappaCurve:
    """``alpha1(kappa)`` where the search for the network margin needs it (NaN elsewhere).

    :func:`alpha1_curve` solves every sample's SDP at every grid point; this searches the
    bottleneck margin ``kappa - max(inflow) / alpha1(kappa)`` (eq. ``comp con``) with the data of
    one sample (``lead``, e.g. the one with the smallest ``alpha1`` at the configured kappa):
    every ``coarse``-th grid point upwards, stopping at the first infeasible one (eq. ``thm4``'s
    feasible set only shrinks as ``kappa`` grows) or after two falls of the margin, then a
    ternary search among the grid points next to the best one. The points
    :func:`choose_kappa` then picks are solved with every sample and hold their minimum, as in
    :func:`alpha1_curve` (repeated until every chosen point is such a point). The result is
    the exhaustive curve's choice wherever the margin is unimodal on the grid.

    Parameters
    ----------
    alpha1 : callable
        ``alpha1(kappa, rows)`` (:func:`alpha1_sampler`).
    n_samples : int
        Rows of the sampler.
    inflow : ndarray, shape (N,)
        ``sum_{i receives x_j} rho_i`` per subsystem of the network.
    grid : ndarray
        Increasing ``kappa`` values (the result's points).
    lead : int
        The sample whose data drive the search.
    coarse : int
        Stride of the first pass.
    confirm : bool
        Solve the chosen points with every sample (False: the samples are known to share the
        lead's curve, e.g. exact data, whose optimum does not depend on the data).

    Examples
    --------
    >>> true = lambda k: np.where(k < 2.0, 1.0 / (1.0 + k), np.nan)  # infeasible from 2 on
    >>> f = lambda k, rows: np.full(np.size(rows), true(k))
    >>> c = alpha1_search(f, 3, np.array([0.1]), grid=np.linspace(0.1, 3.0, 30), coarse=4)
    >>> int(np.isfinite(c.alpha1).sum()) < 30  # not every point was solved
    True
    >>> round(float(choose_kappa(c, np.array([0.1]))[0]), 2)  # the exhaustive grid's choice
    1.9
    """
    grid = np.asarray(grid, float)
    c_max = float(np.max(inflow)) if np.size(inflow) else 0.0
    lead_a1: dict[int, float] = {}
    full: dict[int, float] = {}
    others = np.array([r for r in range(n_samples) if r != lead and confirm], np.int64)

    def margin(i: int) -> float:
        if i not in lead_a1:
            lead_a1[i] = float(alpha1(grid[i], [lead])[0])
        a = lead_a1[i]
        return float(grid[i] - c_max / a) if np.isfinite(a) and a > 0 else -np.inf

    # coarse pass upwards
    limit, falls, prev = grid.size, 0, -np.inf
    points = list(range(0, grid.size, coarse))
    if points[-1] != grid.size - 1:
        points.append(grid.size - 1)
    for i in points:
        g = margin(i)
        if not np.isfinite(g):
            limit = i  # infeasible here, hence at every larger kappa
            break
        falls = falls + 1 if g < prev else 0
        prev = g
        if falls >= 2:
            break
    tried = [i for i in lead_a1 if i < limit]
    if tried:
        best = max(tried, key=lambda i: (margin(i), -i))
        lo, hi = max(best - coarse + 1, 0), min(best + coarse - 1, limit - 1)
        while hi - lo > 2:  # ternary search on the integers of [lo, hi]
            m1, m2 = lo + (hi - lo) // 3, hi - (hi - lo) // 3
            if margin(m1) < margin(m2):
                lo = m1 + 1
            else:
                hi = m2
        for i in range(lo, hi + 1):
            margin(i)

    def curve() -> KappaCurve:
        a = np.full(grid.size, np.nan)
        for i, v in lead_a1.items():
            a[i] = full.get(i, v)
        return KappaCurve(grid.copy(), a)

    for _ in range(len(lead_a1) + 1):
        c = curve()
        if not (np.isfinite(c.alpha1) & (c.alpha1 > 0)).any():
            return c
        chosen = np.unique(np.searchsorted(grid, choose_kappa(c, np.asarray(inflow, float))))
        todo = [int(i) for i in chosen if int(i) not in full]
        if not todo:
            return c
        for i in todo:
            a = alpha1(grid[i], others) if others.size else np.array([])
            full[i] = _min_alpha1(np.concatenate([[lead_a1[i]], a]))
    return curve()


def choose_kappa(curve: KappaCurve, inflow: np.ndarray, *, mu: float = 1.0) -> np.ndarray:
    """Per-subsystem ``kappa_j`` for the largest network margin, with the mildest gains.

    First the network margin ``m* = min_j max_kappa (kappa - inflow_j / alpha1(kappa))`` is
    found; then every subsystem takes the *smallest* grid ``kappa`` whose own margin reaches
    ``m*`` (a subsystem that sends to nobody needs no more than ``kappa = m*``): the minimum is
    unchanged while gains stay small and ``alpha1`` large, away from the SDP's feasibility edge.
    ``inflow_j = sum_{i receives x_j} rho_i``; ``alpha1`` scales like ``1 / mu``.

    Examples
    --------
    >>> c = KappaCurve(np.array([0.5, 1.0, 2.0]), np.array([0.3, 0.2, 0.1]))
    >>> choose_kappa(c, np.array([0.0, 0.15])).tolist()
    [0.5, 2.0]
    """
    ok = np.isfinite(curve.alpha1) & (curve.alpha1 > 0)
    if not ok.any():
        raise ValueError("no kappa on the grid gives a feasible Theorem-2 SDP")
    kap = curve.kappa[ok]
    a1 = curve.alpha1[ok] / mu
    order = np.argsort(kap)
    kap, a1 = kap[order], a1[order]
    inflow = np.asarray(inflow, float)
    # per distinct inflow value (networks have few), to keep memory O(N + grid)
    values, inverse = np.unique(inflow, return_inverse=True)
    margin = kap[None, :] - values[:, None] / a1[None, :]
    best = margin.max(axis=1)
    m_star = best.min()
    first = np.argmax(margin >= m_star - 1e-12, axis=1)
    return kap[first][inverse]
