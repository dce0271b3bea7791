"""Theorem 3: small-gain composition and the network's control Lyapunov function.

With ``H = diag(kappa_i)`` and ``rho_hat_ij = rho_i / alpha1_j`` over the edges that exist
(eq. ``new11``; subsystem ``i`` receives ``x_j``), the condition (eq. ``comp con``) is

    Xi_j = -kappa_j + sum_{i receives x_j} rho_i / alpha1_j < 0   for all j,

and then ``V(x) = sum_i x_i' P_i x_i`` (eq. ``New9``) is a CLF with ``kappa = -max_j Xi_j``,
``alpha1 = min alpha1_i``, ``alpha2 = max alpha2_i``. Everything is O(N + edges): ``rho_hat`` is
never formed densely.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NetworkCertificate", "NetworkCLF", "check_small_gain"]


@dataclass
class NetworkCertificate:
    """Outcome of Theorem 3 for a network."""

    certified: bool
    kappa: float
    alpha1: float
    alpha2: float
    Xi: np.ndarray
    binding: np.ndarray
    message: str

    def to_dict(self) -> dict:
        """JSON-able summary."""
        return {
            "certified": bool(self.certified),
            "kappa": float(self.kappa),
            "alpha1": float(self.alpha1),
            "alpha2": float(self.alpha2),
            "max_Xi": float(np.nanmax(self.Xi)) if np.isfinite(self.Xi).any() else float("nan"),
            "binding": [int(i) for i in self.binding],
            "message": self.message,
        }


def check_small_gain(
    interconnection,
    kappa: np.ndarray,
    rho: np.ndarray,
    alpha1: np.ndarray,
    alpha2: np.ndarray,
    ok: np.ndarray,
    *,
    n_binding: int = 5,
) -> NetworkCertificate:
    """Evaluate eq. ``comp con`` on the existing edges.

    Parameters
    ----------
    interconnection : Interconnection
        Provides ``out_sum`` (sum over the receivers of each sender).
    kappa, rho, alpha1, alpha2 : ndarray, shape (N,)
        Per-subsystem certificate numbers (NaN where a subsystem failed).
    ok : ndarray of bool, shape (N,)
        Which subsystems are certified and verified.
    n_binding : int
        How many of the subsystems with the largest ``Xi_j`` to name.

    Returns
    -------
    NetworkCertificate
    """
    kappa = np.asarray(kappa, float)
    ok = np.asarray(ok, bool)
    # failed subsystems contribute no rho (their Xi is undefined and reported as NaN)
    inflow = interconnection.out_sum(np.where(ok, rho, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        Xi = np.where(ok, -kappa + np.where(inflow > 0, inflow / alpha1, 0.0), np.nan)
    order = np.argsort(np.nan_to_num(-Xi, nan=-np.inf), kind="stable")
    binding = order[: min(n_binding, order.size)]
    n_failed = int((~ok).sum())
    if n_failed:
        return NetworkCertificate(
            False,
            float("nan"),
            float("nan"),
            float("nan"),
            Xi,
            binding,
            f"{n_failed} subsystem(s) have no verified certificate; composition not possible",
        )
    max_xi = float(np.max(Xi)) if Xi.size else -np.inf
    certified = bool(max_xi < 0)
    a1 = float(np.min(alpha1))
    a2 = float(np.max(alpha2))
    msg = (
        ""
        if certified
        else (
            f"small-gain condition fails: max Xi_j = {max_xi:.4g} >= 0 at subsystem(s) "
            f"{[int(i) for i in np.flatnonzero(Xi >= 0)[:10]]}; lower rho (larger mu_i) or raise kappa_i"
        )
    )
    return NetworkCertificate(certified, -max_xi, a1, a2, Xi, binding, msg)


class NetworkCLF:
    """The network's CLF ``V(x) = sum_i x_i' P_i x_i`` (eq. ``New9``) as an evaluable object.

    Parameters
    ----------
    P : ndarray, shape (N, n, n)
        Per-subsystem ``P_i``.

    Examples
    --------
    >>> V = NetworkCLF(np.stack([np.eye(2), 2 * np.eye(2)]))
    >>> float(V(np.array([[1.0, 0.0], [0.0, 1.0]])))
    3.0
    """

    def __init__(self, P: np.ndarray) -> None:
        self.P = np.asarray(P, float)

    def per_subsystem(self, X: np.ndarray) -> np.ndarray:
        """``V_i(x_i)`` for ``X`` of shape (..., N, n); returns (..., N)."""
        return np.einsum("...ni,nij,...nj->...n", X, self.P, X)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``V(x)`` for ``X`` of shape (..., N, n); returns (...)."""
        return self.per_subsystem(X).sum(-1)

    def bounds(self) -> tuple[float, float]:
        """``(alpha1, alpha2)`` with ``alpha1 |x|^2 <= V(x) <= alpha2 |x|^2``."""
        ev = np.linalg.eigvalsh(self.P)
        return float(ev[:, 0].min()), float(ev[:, -1].max())
