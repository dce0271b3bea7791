"""Automatic choice of ``kappa_i`` that maximises the network's small-gain margin.

The margin of Theorem 3 is ``min_j (-Xi_j)`` with (eq. ``comp con``)

    -Xi_j = kappa_j - c_j / alpha1_j(kappa_j),      c_j = sum_{i receives x_j} rho_i,

where ``rho_i = ||D_i||^2 / mu_i`` does not depend on any ``kappa`` and ``alpha1_j`` depends on
``kappa_j`` only through subsystem ``j``'s own SDP. The search therefore decouples: each
``kappa_j`` maximises its own ``-Xi_j`` given ``c_j``, and the network margin is the minimum of
the per-subsystem optima. ``alpha1(kappa)`` is sampled on a grid from the SDP of a few
subsystems of a class (the most conservative value is kept); the final design re-solves and
re-verifies every subsystem with its chosen ``kappa_j``, so the reported margin is the one
actually certified. ``mu_i`` is left alone: scaling ``(Phi_i, Y_i, mu_i)`` together leaves
``rho_i / alpha1_i`` unchanged for uniform ``mu`` (NUMERICS.md), so it is a normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.iss import ISSSettings, data_matrices, solve_iss_batch

__all__ = ["KappaCurve", "alpha1_curve", "choose_kappa", "DEFAULT_GRID"]

DEFAULT_GRID = np.geomspace(0.01, 30.0, 61)


@dataclass
class KappaCurve:
    """``alpha1`` achievable by Theorem 2 as a function of ``kappa`` (for ``mu = 1``)."""

    kappa: np.ndarray
    alpha1: np.ndarray

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"kappa": self.kappa.tolist(), "alpha1": self.alpha1.tolist()}


def alpha1_curve(
    dataset, dictionary, settings: ISSSettings, *, grid: np.ndarray = DEFAULT_GRID, mu: float = 1.0
) -> KappaCurve:
    """Sample ``alpha1(kappa)`` on ``grid`` from the SDPs of the subsystems in ``dataset``.

    The minimum over the dataset's subsystems is kept (NaN where every one is infeasible).
    """
    Delta, E = data_matrices(dictionary, dataset.X, dataset.Xdot, dataset.DW())
    S = dataset.n_subsystems
    out = np.full(grid.size, np.nan)
    for k, kap in enumerate(grid):
        b = solve_iss_batch(
            Delta,
            E,
            dataset.U,
            n=dataset.n_states,
            kappa=np.full(S, kap),
            mu=np.full(S, mu),
            D_norm=dataset.D_norm,
            settings=settings,
        )
        if np.isfinite(b.alpha1).any():
            out[k] = np.nanmin(b.alpha1)
    return KappaCurve(np.asarray(grid, float), out)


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
