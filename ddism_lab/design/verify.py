"""A-posteriori checks of every certificate with the numbers the solver returned.

Clarabel's tolerances can leave the LMI's largest eigenvalue at +1e-10 and the equalities
off by ``cond(Delta)`` times the tolerance; nothing is called certified until these checks,
done in plain numpy with the returned ``Phi, Y, G_2, B_i, C_i, Theta_i``, pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.ism import ISMDesign
from ddism_lab.design.iss import ISSCertificate

__all__ = ["VerifySettings", "verify_subsystem", "CHECKS"]

CHECKS = (
    "phi_min_eig",
    "lmi_max_eig",
    "res_thm1",
    "res_thm2",
    "res_thm3",
    "cb_min_eig",
    "theta_slack",
)


@dataclass(frozen=True)
class VerifySettings:
    """Tolerances of the a-posteriori checks.

    Parameters
    ----------
    eq_tol : float
        Relative tolerance on the equalities thm1-thm3.
    """

    eq_tol: float = 1e-6


def verify_subsystem(
    Delta: np.ndarray,
    E: np.ndarray,
    cert: ISSCertificate,
    ism: ISMDesign | None,
    settings: VerifySettings,
) -> tuple[bool, str, dict[str, float]]:
    """Re-check Theorem 2 and Lemma 3 for one subsystem.

    Returns ``(ok, message, checks)`` where ``checks`` holds

    - ``phi_min_eig``: ``lambda_min(Phi)`` (must be > 0),
    - ``lmi_max_eig``: ``lambda_max(Y'E' + E Y + mu I + kappa Phi)`` (must be < 0, eq. thm4),
    - ``res_thm1..3``: max-abs residuals ``|E G2|``, ``|Delta G2 - [0;I]|`` (absolute: they bound
      the error of the nonlinearity cancellation, ``B K2 + A [0;I] = E G2 - A (Delta G2 - [0;I])``)
      and ``|Delta Y - [Phi;0]| / |Phi|`` (must be <= ``eq_tol``),
    - ``cb_min_eig``: ``lambda_min(sym(C B))`` (must be > 0),
    - ``theta_slack``: ``Theta - Gamma ||CB|| / lambda_min(sym(CB))`` (must be > 0, eq. Theta).
    """
    checks = dict.fromkeys(CHECKS, float("nan"))
    if cert.Phi is None:
        return False, "no certificate to verify", checks
    n = E.shape[0]
    z = Delta.shape[0]
    Phi, Y, G = cert.Phi, cert.Y, cert.G
    G2 = G[:, n:]
    checks["phi_min_eig"] = float(np.linalg.eigvalsh(Phi)[0])
    L = Y.T @ E.T + E @ Y + cert.mu * np.eye(n) + cert.kappa * Phi
    checks["lmi_max_eig"] = float(np.linalg.eigvalsh(0.5 * (L + L.T))[-1])
    J = np.vstack([np.zeros((n, z - n)), np.eye(z - n)])
    # absolute residuals: the closed loop's cancellation error is B K2 + A J = E G2 - A (Delta G2 - J)
    checks["res_thm1"] = float(np.abs(E @ G2).max(initial=0.0))
    checks["res_thm2"] = float(np.abs(Delta @ G2 - J).max(initial=0.0))
    checks["res_thm3"] = float(
        np.abs(Delta @ Y - np.vstack([Phi, np.zeros((z - n, n))])).max() / np.abs(Phi).max()
    )
    problems = []
    if not checks["phi_min_eig"] > 0:
        problems.append(f"Phi not positive definite (lambda_min={checks['phi_min_eig']:.3g})")
    if not checks["lmi_max_eig"] < 0:
        problems.append(f"LMI thm4 violated (lambda_max={checks['lmi_max_eig']:.3g} >= 0)")
    for k in ("res_thm1", "res_thm2", "res_thm3"):
        if not checks[k] <= settings.eq_tol:
            problems.append(f"{k[4:]} residual {checks[k]:.3g} > verify.eq_tol={settings.eq_tol:g}")
    if ism is not None:
        checks["cb_min_eig"] = ism.CB_min_eig
        checks["theta_slack"] = ism.Theta - ism.theta_bound
        if not ism.CB_min_eig > 0:
            problems.append(f"C_i B_i not positive definite (lambda_min={ism.CB_min_eig:.3g})")
        if not ism.Theta > ism.theta_bound:
            problems.append(
                f"Theta_i={ism.Theta:.6g} does not exceed the bound {ism.theta_bound:.6g}"
            )
    return (not problems), "; ".join(problems), checks
