"""A-posteriori checks of every certificate with the numbers the solver returned.

Clarabel's tolerances can leave the LMI's largest eigenvalue at +1e-10 and the equalities
off by ``cond(Delta)`` times the tolerance; nothing is called certified until these checks,
done in plain numpy with the returned ``Phi, Y, G_2, B_i, C_i, Theta_i``, pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.ism import ISMBatch, ISMDesign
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
    "res_B",
)


@dataclass(frozen=True)
class VerifySettings:
    """Tolerances of the a-posteriori checks.

    Parameters
    ----------
    eq_tol : float
        Tolerance on the equalities thm1-thm3 (they bound the cancellation error of ``K_i``).
    b_tol : float
        Tolerance on the relative disagreement of the ``B_i`` estimate with its check
        (``B_i`` only enters ``C_i B_i`` and ``Theta_i``, which carry a margin).
    """

    eq_tol: float = 1e-8
    b_tol: float = 1e-6


def verify_batch(
    Delta: np.ndarray,
    E: np.ndarray,
    Phi: np.ndarray,
    Y: np.ndarray,
    G: np.ndarray,
    kappa: np.ndarray,
    mu: np.ndarray,
    ism: ISMBatch | None,
    settings: VerifySettings,
) -> tuple[np.ndarray, list[str], dict[str, np.ndarray]]:
    """Re-check Theorem 2 and Lemma 3 for a stack of subsystems with the returned numbers.

    Returns ``(ok (S,), messages, checks)`` where ``checks`` holds (S,) arrays of

    - ``phi_min_eig``: ``lambda_min(Phi)`` (must be > 0),
    - ``lmi_max_eig``: ``lambda_max(Y'E' + E Y + mu I + kappa Phi)`` (must be < 0, eq. thm4),
    - ``res_thm1..3``: max-abs residuals ``|E G2|``, ``|Delta G2 - [0;I]|`` (absolute: they bound
      the error of the nonlinearity cancellation, ``B K2 + A [0;I] = E G2 - A (Delta G2 - [0;I])``)
      and ``|Delta Y - [Phi;0]| / |Phi|`` (must be <= ``eq_tol``),
    - ``cb_min_eig``: ``lambda_min(sym(C B))`` (must be > 0),
    - ``theta_slack``: ``Theta - Gamma ||CB|| / lambda_min(sym(CB))`` (must be > 0, eq. Theta),
    - ``res_B``: relative disagreement of the eq. ``lemma_B`` estimate with the joint
      least-squares ``B`` of both trajectories (must be <= ``b_tol``).
    """
    S, n = E.shape[:2]
    z = Delta.shape[1]
    checks = {k: np.full(S, np.nan) for k in CHECKS}
    ok = np.isfinite(Phi).reshape(S, -1).all(axis=1) & np.isfinite(Y).reshape(S, -1).all(axis=1)
    ok &= np.isfinite(G).reshape(S, -1).all(axis=1)
    msgs = ["no certificate to verify"] * S
    if not ok.any():
        return np.zeros(S, bool), msgs, checks
    w = np.flatnonzero(ok)
    De, Ee, Ph, Yw, G2 = Delta[w], E[w], Phi[w], Y[w], G[w][:, :, n:]
    I = np.eye(n)
    checks["phi_min_eig"][w] = np.linalg.eigvalsh(Ph)[:, 0]
    EY = Ee @ Yw
    L = EY + np.swapaxes(EY, 1, 2) + mu[w, None, None] * I + kappa[w, None, None] * Ph
    L = np.asarray(0.5 * (L + np.swapaxes(L, 1, 2)), float)  # longdouble data: eig in float64
    checks["lmi_max_eig"][w] = np.linalg.eigvalsh(L)[:, -1]
    J = np.concatenate([np.zeros((n, z - n)), np.eye(z - n)])
    checks["res_thm1"][w] = np.abs(Ee @ G2).reshape(w.size, -1).max(axis=1, initial=0.0)
    checks["res_thm2"][w] = np.abs(De @ G2 - J).reshape(w.size, -1).max(axis=1, initial=0.0)
    Phi0 = np.concatenate([Ph, np.zeros((w.size, z - n, n))], axis=1)
    checks["res_thm3"][w] = np.abs(De @ Yw - Phi0).reshape(w.size, -1).max(axis=1) / np.abs(
        Ph
    ).reshape(w.size, -1).max(axis=1)
    if ism is not None:
        checks["cb_min_eig"] = np.asarray(ism.CB_min_eig, float).copy()
        checks["theta_slack"] = np.asarray(ism.Theta - ism.theta_bound, float)
        checks["res_B"] = np.asarray(ism.res_B, float).copy()
    out = np.zeros(S, bool)
    with np.errstate(invalid="ignore"):
        good = (checks["phi_min_eig"] > 0) & (checks["lmi_max_eig"] < 0)
        for k in ("res_thm1", "res_thm2", "res_thm3"):
            good &= checks[k] <= settings.eq_tol
        if ism is not None:
            good &= (checks["cb_min_eig"] > 0) & (checks["theta_slack"] > 0)
            if ism.check_B:
                good &= checks["res_B"] <= settings.b_tol
    passed = w[good[w]]
    out[passed] = True
    for r in passed:
        msgs[r] = ""
    for r in w[~good[w]]:  # the failures, named one by one
        problems = []
        c = {k: v[r] for k, v in checks.items()}
        if not c["phi_min_eig"] > 0:
            problems.append(f"Phi not positive definite (lambda_min={c['phi_min_eig']:.3g})")
        if not c["lmi_max_eig"] < 0:
            problems.append(f"LMI thm4 violated (lambda_max={c['lmi_max_eig']:.3g} >= 0)")
        for k in ("res_thm1", "res_thm2", "res_thm3"):
            if not c[k] <= settings.eq_tol:
                problems.append(f"{k[4:]} residual {c[k]:.3g} > verify.eq_tol={settings.eq_tol:g}")
        if ism is not None:
            if not c["cb_min_eig"] > 0:
                problems.append(f"C_i B_i not positive definite (lambda_min={c['cb_min_eig']:.3g})")
            if ism.check_B and not c["res_B"] <= settings.b_tol:
                problems.append(
                    f"B_i estimate (eq. lemma_B) disagrees with the joint least-squares check by "
                    f"{c['res_B']:.3g} > design.b_tol={settings.b_tol:g}"
                )
            if not c["theta_slack"] > 0:
                problems.append(
                    f"Theta_i={ism.Theta[r]:.6g} does not exceed the bound {ism.theta_bound[r]:.6g}"
                )
        out[r] = not problems
        msgs[r] = "; ".join(problems)
    return out, msgs, checks


def verify_subsystem(
    Delta: np.ndarray,
    E: np.ndarray,
    cert: ISSCertificate,
    ism: ISMDesign | None,
    settings: VerifySettings,
) -> tuple[bool, str, dict[str, float]]:
    """Re-check one subsystem; see :func:`verify_batch` for the checks."""
    if cert.Phi is None:
        return False, "no certificate to verify", dict.fromkeys(CHECKS, float("nan"))
    ib = None
    if ism is not None:
        ib = ISMBatch(
            np.array([int(ism.status)]),
            [ism.message],
            ism.B_hat[None],
            ism.C[None],
            ism.CB[None],
            np.array([ism.Theta]),
            np.array([ism.theta_bound]),
            np.array([ism.CB_min_eig]),
            np.array([ism.res_Q]),
        )
    ok, msgs, checks = verify_batch(
        Delta[None],
        E[None],
        cert.Phi[None],
        cert.Y[None],
        cert.G[None],
        np.array([cert.kappa]),
        np.array([cert.mu]),
        ib,
        settings,
    )
    return bool(ok[0]), msgs[0], {k: float(v[0]) for k, v in checks.items()}
