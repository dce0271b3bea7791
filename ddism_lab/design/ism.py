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
    b_estimator : {"lemma", "joint"}
        ``lemma``: eq. ``lemma_B`` (the paper), checked against the joint least squares of both
        trajectories; ``joint`` (beyond the paper, for noisy data): the joint least-squares
        estimate itself (both trajectories in one regression), the disagreement only reported.
    """

    c_rule: str = "fixed"
    C: tuple[tuple[float, ...], ...] | None = ((1.0, 1.0),)
    theta_margin: float = 0.005
    boundary_layer: float = 0.0
    b_estimator: str = "lemma"

    def __post_init__(self) -> None:
        if self.b_estimator not in ("lemma", "joint"):
            raise ISMSettingsError(
                f"ism.b_estimator={self.b_estimator!r}; choose one of ('lemma', 'joint')"
            )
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
    res_B: float = float("nan")


def estimate_B(
    Delta: np.ndarray, Deltabar: np.ndarray, E: np.ndarray, Ebar: np.ndarray, U: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Data-based ``B_i`` (eq. ``lemma_B``) with ``Q_i`` from eq. ``lemma_eq2``.

    ``E = X^+ - D W`` and ``Ebar = bar X^+ - D bar W``. Works on one subsystem or a stack
    (leading axis S). Returns ``(B_hat, relative max-abs residual of Delta = Delta_bar Q)``.
    """
    Q = np.linalg.pinv(Deltabar, rcond=1e-15) @ Delta  # Delta = Delta_bar Q (min-norm Q)
    res_Q = np.abs(Deltabar @ Q - Delta).max(axis=(-1, -2)) / np.maximum(
        np.abs(Delta).max(axis=(-1, -2)), 1e-300
    )
    Ut = np.swapaxes(U, -1, -2)
    Upinv = Ut @ np.linalg.inv(U @ Ut)  # right pseudo-inverse U^dagger
    return (E - Ebar @ Q) @ Upinv, res_Q


def choose_C(B_hat: np.ndarray, settings: ISMSettings) -> np.ndarray:
    """``C_i`` by the configured rule (one ``B_hat`` (n, m) or a stack (S, n, m))."""
    n, m = B_hat.shape[-2:]
    if settings.c_rule == "fixed":
        C = np.asarray(settings.C, dtype=float)
        if C.shape != (m, n):
            raise ISMSettingsError(
                f"ism.C has shape {C.shape} but the subsystem needs (m, n) = ({m}, {n})"
            )
        return np.broadcast_to(C, (*B_hat.shape[:-2], m, n)).copy()
    Bt = np.swapaxes(B_hat, -1, -2)
    if settings.c_rule == "pseudo_inverse":
        return np.linalg.solve(Bt @ B_hat, Bt)
    return Bt.copy()


@dataclass
class ISMBatch:
    """ISM design of a stack of subsystems (leading axis S)."""

    status: np.ndarray
    messages: list[str]
    B_hat: np.ndarray
    C: np.ndarray
    CB: np.ndarray
    Theta: np.ndarray
    theta_bound: np.ndarray
    CB_min_eig: np.ndarray
    res_Q: np.ndarray
    res_B: np.ndarray
    check_B: bool = True


def joint_B(
    Delta: np.ndarray, Deltabar: np.ndarray, E: np.ndarray, Ebar: np.ndarray, U: np.ndarray
) -> np.ndarray:
    """Independent check of ``B_i``: least squares on both trajectories at once.

    ``[E, Ebar] = [A B] [[Delta, Deltabar], [U, 0]]`` holds for the true ``A, B`` (proof of
    Lemma 1), so its least-squares solution must agree with eq. ``lemma_B``; a disagreement
    exposes an estimate spoiled by an ill-conditioned ``bar Delta`` (stacked input).
    """
    m = U.shape[-2]
    Z = np.concatenate(
        [
            np.concatenate([Delta, Deltabar], axis=-1),
            np.concatenate([U, np.zeros_like(U)], axis=-1),
        ],
        axis=-2,
    )
    AB = np.concatenate([E, Ebar], axis=-1) @ np.linalg.pinv(Z, rcond=1e-15)
    return AB[..., -m:]


def design_ism_batch(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    gamma_bound: np.ndarray,
    settings: ISMSettings,
) -> ISMBatch:
    """Lemma 3 for a stack: ``B_i`` estimate, ``C_i`` with ``C_i B_i > 0``, ``Theta_i``."""
    S, n = E.shape[:2]
    m = U.shape[1]
    status = np.full(S, int(Status.CERTIFIED), np.int8)
    msgs = [""] * S
    with np.errstate(all="ignore"):
        try:
            B_hat, res_Q = estimate_B(Delta, Deltabar, E, Ebar, U)
            C = choose_C(B_hat, settings)
        except np.linalg.LinAlgError as exc:
            nan = np.full(S, np.nan)
            return ISMBatch(
                np.full(S, int(Status.ISM_FAILED), np.int8),
                [f"B estimate failed: {exc}"] * S,
                np.full((S, n, m), np.nan),
                np.full((S, m, n), np.nan),
                np.full((S, m, m), np.nan),
                nan,
                nan.copy(),
                nan.copy(),
                nan.copy(),
                nan.copy(),
            )
        Bj = joint_B(Delta, Deltabar, E, Ebar, U)
        res_B = np.abs(B_hat - Bj).max(axis=(1, 2)) / np.maximum(
            np.abs(Bj).max(axis=(1, 2)), 1e-300
        )
        if settings.b_estimator == "joint":
            B_hat = Bj
            C = choose_C(B_hat, settings)
        CB = C @ B_hat
        finite = np.isfinite(CB).reshape(S, -1).all(axis=1)
        sym = 0.5 * (CB + np.swapaxes(CB, 1, 2))
        lam_min = np.full(S, np.nan)
        norm = np.full(S, np.nan)
        if finite.any():
            lam_min[finite] = np.linalg.eigvalsh(sym[finite])[:, 0]
            norm[finite] = np.linalg.norm(CB[finite], ord=2, axis=(1, 2))
        bad = ~(lam_min > 0)
        bound = np.where(bad, np.nan, np.asarray(gamma_bound, float) * norm / lam_min)
    for r in np.flatnonzero(bad):
        status[r] = int(Status.ISM_FAILED)
        msgs[r] = f"lambda_min(sym(C_i B_i))={lam_min[r]:.3g} <= 0; {HINTS[Status.ISM_FAILED]}"
    theta = (1.0 + settings.theta_margin) * bound
    return ISMBatch(
        status,
        msgs,
        B_hat,
        C,
        CB,
        theta,
        bound,
        lam_min,
        res_Q,
        res_B,
        check_B=settings.b_estimator == "lemma",
    )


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
    b = design_ism_batch(
        Delta[None],
        Deltabar[None],
        E[None],
        Ebar[None],
        U[None],
        np.array([gamma_bound]),
        settings,
    )
    return ISMDesign(
        Status(int(b.status[0])),
        b.messages[0],
        b.B_hat[0],
        b.C[0],
        b.CB[0],
        float(b.Theta[0]),
        float(b.theta_bound[0]),
        float(b.CB_min_eig[0]),
        float(b.res_Q[0]),
    )
