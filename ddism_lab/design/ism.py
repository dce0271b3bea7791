"""Lemmas 1 and 3: data-based ``B_i``, sliding variable and the ISM gain ``Theta_i``.

With ``Q_i`` solving ``Delta_i = bar Delta_i Q_i`` (eq. ``lemma_eq2``) the input matrix is
(eq. ``lemma_B``)

    B_i = (X^+ - (bar X^+ - D bar W) Q - D W) U^+,    U^+ = U' (U U')^-1.

The sliding variable is ``sigma = C x + zeta`` (eq. ``integral sliding variable``) with the
data-based transient function (eq. ``transient_new``)

    zeta' = -C ((X^+ - D W) G Z(x) + D w),    zeta(0) = -C x(0),

and the unit-vector law ``u_ISM = -Theta sigma / |sigma|`` (eq. ``ISM_U``; ``sign`` for m = 1).
Lemma 3 (eq. ``Theta``) asks ``Theta > Gamma lambda_max(CB) / lambda_min(CB)``. For a
non-symmetric ``C B`` (m > 1) the proof's two bounds are ``sigma' CB sigma >=
lambda_min(sym(CB)) |sigma|^2`` and ``|gamma' (CB)' sigma| <= ||CB|| Gamma |sigma|``, so we use
``||CB|| / lambda_min(sym(CB))``, which equals the paper's ratio when ``CB`` is symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.status import HINTS, Status

__all__ = ["ISMSettings", "ISMDesign", "estimate_B", "choose_C", "design_ism", "C_RULES"]

C_RULES = ("fixed", "pseudo_inverse", "transpose")


class ISMSettingsError(ValueError):
    """Invalid ISM settings."""


@dataclass(frozen=True)
class ISMSettings:
    """Settings of the ISM design (the ``ism`` config group).

    Parameters
    ----------
    c_rule : {"fixed", "pseudo_inverse", "transpose"}
        ``fixed`` uses ``C`` as given (the paper's ``[1 1]``); ``pseudo_inverse`` uses
        ``C = (B'B)^-1 B'`` of the estimate (``C B = I``); ``transpose`` uses ``C = B'``.
    C : list of list of float or None
        The fixed ``C_i`` (m x n).
    theta_margin : float
        Relative margin over the bound of eq. ``Theta`` (0.005 gives the paper's 20.1 for 20).
    boundary_layer : float
        Width of the optional boundary layer (0 = the paper's discontinuous law).
    """

    c_rule: str = "fixed"
    C: tuple[tuple[float, ...], ...] | None = ((1.0, 1.0),)
    theta_margin: float = 0.005
    boundary_layer: float = 0.0

    def __post_init__(self) -> None:
        if self.c_rule not in C_RULES:
            raise ISMSettingsError(f"ism.c_rule={self.c_rule!r}; choose one of {C_RULES}")
        if self.c_rule == "fixed" and self.C is None:
            raise ISMSettingsError("ism.c_rule=fixed needs ism.C (an m x n matrix)")
        if not (np.isfinite(self.theta_margin) and self.theta_margin > 0):
            raise ISMSettingsError(
                f"ism.theta_margin must be > 0 (Theta must strictly exceed the bound of eq. "
                f"Theta), got {self.theta_margin!r}"
            )
        if self.boundary_layer < 0:
            raise ISMSettingsError(f"ism.boundary_layer must be >= 0, got {self.boundary_layer!r}")


@dataclass
class ISMDesign:
    """ISM design of one subsystem."""

    status: Status
    message: str
    B_hat: np.ndarray
    C: np.ndarray
    CB: np.ndarray
    Theta: float
    theta_bound: float
    CB_min_eig: float
    res_Q: float


def estimate_B(
    Delta: np.ndarray, Deltabar: np.ndarray, E: np.ndarray, Ebar: np.ndarray, U: np.ndarray
) -> tuple[np.ndarray, float]:
    """Data-based ``B_i`` (eq. ``lemma_B``) with ``Q_i`` from eq. ``lemma_eq2``.

    ``E = X^+ - D W`` and ``Ebar = bar X^+ - D bar W``. Returns ``(B_hat, residual of Q)``.
    """
    Q, *_ = np.linalg.lstsq(Deltabar, Delta, rcond=None)  # Delta = Delta_bar Q
    res_Q = float(np.abs(Deltabar @ Q - Delta).max() / max(np.abs(Delta).max(), 1e-300))
    Upinv = U.T @ np.linalg.inv(U @ U.T)  # right pseudo-inverse U^dagger
    return (E - Ebar @ Q) @ Upinv, res_Q


def choose_C(B_hat: np.ndarray, settings: ISMSettings) -> np.ndarray:
    """``C_i`` by the configured rule."""
    n, m = B_hat.shape
    if settings.c_rule == "fixed":
        C = np.asarray(settings.C, dtype=float)
        if C.shape != (m, n):
            raise ISMSettingsError(
                f"ism.C has shape {C.shape} but the subsystem needs (m, n) = ({m}, {n})"
            )
        return C
    if settings.c_rule == "pseudo_inverse":
        return np.linalg.solve(B_hat.T @ B_hat, B_hat.T)
    return B_hat.T.copy()


def design_ism(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    gamma_bound: float,
    settings: ISMSettings,
) -> ISMDesign:
    """Lemma 3 for one subsystem: ``B_i`` estimate, ``C_i``, ``Theta_i`` (eq. ``Theta``)."""
    n, m = E.shape[0], U.shape[0]
    try:
        B_hat, res_Q = estimate_B(Delta, Deltabar, E, Ebar, U)
        C = choose_C(B_hat, settings)
    except np.linalg.LinAlgError as exc:
        nan = np.full((n, m), np.nan)
        return ISMDesign(
            Status.ISM_FAILED,
            f"B estimate failed: {exc}",
            nan,
            nan.T,
            np.full((m, m), np.nan),
            float("nan"),
            float("nan"),
            float("nan"),
            float("nan"),
        )
    CB = C @ B_hat
    lam_min = float(np.linalg.eigvalsh(0.5 * (CB + CB.T))[0])
    if not lam_min > 0:
        return ISMDesign(
            Status.ISM_FAILED,
            f"lambda_min(sym(C_i B_i))={lam_min:.3g} <= 0; {HINTS[Status.ISM_FAILED]}",
            B_hat,
            C,
            CB,
            float("nan"),
            float("nan"),
            lam_min,
            res_Q,
        )
    bound = float(gamma_bound) * float(np.linalg.norm(CB, 2)) / lam_min
    theta = (1.0 + settings.theta_margin) * bound
    return ISMDesign(Status.CERTIFIED, "", B_hat, C, CB, theta, bound, lam_min, res_Q)
