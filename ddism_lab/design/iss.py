"""Theorem 2: data-driven ISS Lyapunov function and controller, via cvxpy + Clarabel.

For one nominal subsystem with data ``Delta_i`` (eq. ``PD``), ``X_i^+`` and ``D_i W_i``
(eqs. ``data_ct``), write ``E_i = X_i^+ - D_i W_i``. Theorem 2 (eq. ``thm-iss``) asks for
``G_2``, ``Y`` and ``Phi > 0`` with

    E G_2 = 0                                   (thm1)
    Delta G_2 = [0; I]                          (thm2)
    Delta Y = [Phi; 0]                          (thm3)
    Y' E' + E Y + mu I <= -kappa Phi            (thm4)

and gives ``P = Phi^-1``, ``K = U [Y P, G_2]``, ``alpha1 = lambda_min(P)``,
``alpha2 = lambda_max(P)``, ``rho = ||D_i||^2 / mu``.

Two formulations are offered:

``literal``
    the equalities above inside the conic problem, as written in the paper;
``eliminated``
    ``G_2`` by least squares on the stacked system ``[Delta; E] G_2 = [[0; I]; 0]`` (it enters
    no inequality) and ``Y = Delta^+ [Phi; 0] + N Gamma`` with ``N`` a basis of
    ``null(Delta)``: the conic problem then has ``n(n+1)/2 + (T-z) n + 1`` variables and the
    equalities hold to the accuracy of a dense least-squares solve instead of the conic
    solver's tolerance amplified by ``cond(Delta)`` (see NUMERICS.md).

Two objectives: ``feasibility`` (as written) and ``max_alpha1`` (maximise ``lambda_min(P)``,
i.e. minimise ``lambda_max(Phi)``, with ``lambda_max(Phi) <= cond_cap * lambda_min(Phi)``).
Both keep a strict margin ``thm4 + lmi_margin I <= 0``. Problems are DPP: compiled once per
shape and re-solved with new parameter values.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from ddism_lab.design.direct import solve_eliminated_direct
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "ISSSettings",
    "ISSCertificate",
    "ISSProblem",
    "get_problem",
    "data_matrices",
    "check_data",
    "solve_g2",
    "design_iss_certificate",
    "FORMULATIONS",
    "OBJECTIVES",
]

FORMULATIONS = ("eliminated", "literal")
INTERFACES = ("cvxpy", "direct")
OBJECTIVES = ("max_alpha1", "feasibility")


class ISSSettingsError(ValueError):
    """Invalid Theorem-2 settings."""


@dataclass(frozen=True)
class ISSSettings:
    """Settings of the Theorem-2 SDP (the ``design`` config group).

    Parameters
    ----------
    formulation : {"eliminated", "literal"}
    objective : {"max_alpha1", "feasibility"}
    lmi_margin : float
        Strict margin ``eps``: the SDP imposes ``thm4 + eps I <= 0`` and ``Phi >= eps I``.
    cond_cap : float
        Cap on ``cond(Phi)`` for ``max_alpha1``.
    rank_tol : float
        Relative singular-value threshold for the rank of ``Delta_i``.
    residual_tol : float
        Relative tolerance on the data equations (Lemma 1) and the SDP equalities.
    max_iter : int
        Clarabel iteration limit.
    interface : {"cvxpy", "direct"}
        ``cvxpy``: the DPP-compiled cvxpy problem; ``direct``: the same eliminated problem
        assembled in conic form by hand and passed straight to Clarabel (no cvxpy overhead;
        eliminated formulation only).
    """

    formulation: str = "eliminated"
    objective: str = "max_alpha1"
    lmi_margin: float = 1e-6
    cond_cap: float = 100.0
    rank_tol: float = 1e-13
    residual_tol: float = 1e-6
    max_iter: int = 200
    interface: str = "cvxpy"

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise ISSSettingsError(
                f"design.interface={self.interface!r}; choose one of {INTERFACES}"
            )
        if self.interface == "direct" and self.formulation != "eliminated":
            raise ISSSettingsError(
                "design.interface=direct supports design.formulation=eliminated only; "
                "use design.interface=cvxpy for the literal formulation"
            )
        if self.formulation not in FORMULATIONS:
            raise ISSSettingsError(
                f"design.formulation={self.formulation!r}; choose one of {FORMULATIONS}"
            )
        if self.objective not in OBJECTIVES:
            raise ISSSettingsError(
                f"design.objective={self.objective!r}; choose one of {OBJECTIVES}"
            )
        if not self.lmi_margin > 0:
            raise ISSSettingsError(f"design.lmi_margin must be > 0, got {self.lmi_margin!r}")
        if not self.cond_cap > 1:
            raise ISSSettingsError(f"design.cond_cap must be > 1, got {self.cond_cap!r}")
        if not self.residual_tol > 0:
            raise ISSSettingsError(f"design.residual_tol must be > 0, got {self.residual_tol!r}")


@dataclass
class ISSCertificate:
    """Result of Theorem 2 for one subsystem (numbers as returned, then re-checked)."""

    status: Status
    message: str = ""
    P: np.ndarray | None = None
    Phi: np.ndarray | None = None
    K: np.ndarray | None = None
    G: np.ndarray | None = None
    Y: np.ndarray | None = None
    alpha1: float = float("nan")
    alpha2: float = float("nan")
    rho: float = float("nan")
    kappa: float = float("nan")
    mu: float = float("nan")
    solver_status: str = ""
    timings: dict = field(default_factory=dict)


class ISSProblem:
    """A DPP-compiled Theorem-2 problem for one shape, re-solved per subsystem.

    Parameters
    ----------
    formulation, objective : str
        See :class:`ISSSettings`.
    n : int
        States ``n_i``.
    z : int
        Dictionary size ``z_i``.
    T : int
        Samples.
    lmi_margin, cond_cap : float
        See :class:`ISSSettings`.
    """

    def __init__(
        self,
        formulation: str,
        objective: str,
        n: int,
        z: int,
        T: int,
        lmi_margin: float,
        cond_cap: float,
    ) -> None:
        self.formulation, self.objective = formulation, objective
        self.n, self.z, self.T = n, z, T
        self.kappa = cp.Parameter(nonneg=True, name="kappa")
        self.mu = cp.Parameter(nonneg=True, name="mu")
        self.Phi = cp.Variable((n, n), symmetric=True, name="Phi")
        eps = float(lmi_margin)
        In = np.eye(n)
        cons = []
        if formulation == "eliminated":
            r = T - z
            self.M1 = cp.Parameter((n, n), name="M1")  # E Delta^+[:, :n]
            self.Gam = cp.Variable((r, n), name="Gamma") if r > 0 else None
            EY = self.M1 @ self.Phi
            if r > 0:
                self.M2 = cp.Parameter((n, r), name="M2")  # E N
                EY = EY + self.M2 @ self.Gam
        else:
            self.Delta = cp.Parameter((z, T), name="Delta")
            self.E = cp.Parameter((n, T), name="E")
            self.G2 = cp.Variable((T, z - n), name="G2")
            self.Yv = cp.Variable((T, n), name="Y")
            J = np.vstack([np.zeros((n, z - n)), np.eye(z - n)])
            cons += [
                self.E @ self.G2 == 0,  # thm1
                self.Delta @ self.G2 == J,  # thm2
                self.Delta @ self.Yv == cp.vstack([self.Phi, np.zeros((z - n, n))]),  # thm3
            ]
            EY = self.E @ self.Yv
        lmi = EY + EY.T + self.kappa * self.Phi + (self.mu + eps) * In  # thm4 with margin
        cons.append(lmi << 0)
        cons.append(self.Phi >> eps * In)
        if objective == "max_alpha1":
            self.t = cp.Variable(name="t")
            cons += [self.Phi << self.t * In, self.Phi >> (self.t / float(cond_cap)) * In]
            obj = cp.Minimize(self.t)
        else:
            obj = cp.Minimize(0)
        self.problem = cp.Problem(obj, cons)

    def is_dpp(self) -> bool:
        """Whether the problem follows the DPP rules (compiled once, re-solved cheaply)."""
        return self.problem.is_dpp()

    def solve(self, *, kappa: float, mu: float, max_iter: int = 200, **data) -> tuple[str, dict]:
        """Set parameters and solve; returns (cvxpy status, variable values)."""
        self.kappa.value = float(kappa)
        self.mu.value = float(mu)
        if self.formulation == "eliminated":
            self.M1.value = data["M1"]
            if self.Gam is not None:
                self.M2.value = data["M2"]
        else:
            self.Delta.value = data["Delta"]
            self.E.value = data["E"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.problem.solve(solver=cp.CLARABEL, max_iter=int(max_iter))
        out = {"Phi": self.Phi.value}
        if self.formulation == "eliminated":
            out["Gamma"] = self.Gam.value if self.Gam is not None else np.zeros((0, self.n))
        else:
            out["G2"], out["Y"] = self.G2.value, self.Yv.value
        return self.problem.status, out


_CACHE: dict[tuple, ISSProblem] = {}


def get_problem(settings: ISSSettings, n: int, z: int, T: int) -> ISSProblem:
    """The compiled problem for this shape, built once per process."""
    # the eliminated problem only depends on n and the null-space dimension T - z
    shape = (n, T - z) if settings.formulation == "eliminated" else (n, z, T)
    key = (settings.formulation, settings.objective, shape, settings.lmi_margin, settings.cond_cap)
    prob = _CACHE.get(key)
    if prob is None:
        prob = ISSProblem(
            settings.formulation,
            settings.objective,
            n,
            z,
            T,
            settings.lmi_margin,
            settings.cond_cap,
        )
        _CACHE[key] = prob
    return prob


def data_matrices(dictionary, X: np.ndarray, Xdot: np.ndarray, DW: np.ndarray):
    """``Delta = Z(X)`` (z x T, eq. ``PD``) and ``E = X^+ - D W`` (n x T) for a batch.

    Accepts a shard: ``X`` (S, n, T) gives ``Delta`` (S, z, T) and ``E`` (S, n, T).
    """
    Delta = np.swapaxes(dictionary.transform(np.swapaxes(X, -1, -2)), -1, -2)
    return Delta, Xdot - DW


def _rel(res: np.ndarray, ref: np.ndarray) -> float:
    den = max(float(np.linalg.norm(ref)), 1e-300)
    return float(np.linalg.norm(res)) / den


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
    z, T = Delta.shape
    m = U.shape[0]
    diag: dict = {"cond_delta": float("nan"), "cond_delta_bar": float("nan")}
    arrays = {"Delta": Delta, "Delta_bar": Deltabar, "U": U, "E": E, "E_bar": Ebar}
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            return (
                Status.DATA_INVALID,
                f"{name} contains NaN or inf; {HINTS[Status.DATA_INVALID]}",
                diag,
            )
    if T <= z:
        return (
            Status.DATA_NOT_RICH,
            f"T={T} samples but the dictionary has z_i={z} terms: Remark 3 needs T > z_i; "
            f"set data.T >= {z + 1}",
            diag,
        )
    for name, a in (("Delta", Delta), ("Delta_bar", Deltabar), ("U", U)):
        s = np.linalg.svd(a, compute_uv=False)
        rows = a.shape[0]
        cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
        if name != "U":
            diag["cond_delta" if name == "Delta" else "cond_delta_bar"] = cond
        if s[0] == 0 or s[-1] <= settings.rank_tol * s[0]:
            rank = int(np.sum(s > settings.rank_tol * max(s[0], 1e-300)))
            return (
                Status.DATA_NOT_RICH,
                f"{name} has rank {rank} < {rows} (not full row rank, cond={cond:.3g}); "
                f"{HINTS[Status.DATA_NOT_RICH]}",
                diag,
            )
    # Lemma 1 consistency: E = [A B][Delta; U] and E_bar = A Delta_bar must hold for some A, B.
    # Only testable when there are more samples than unknowns (T > z + m, resp. T > z).
    DU = np.vstack([Delta, U])
    coef, *_ = np.linalg.lstsq(DU.T, E.T, rcond=None)
    diag["res_data"] = _rel(E - (DU.T @ coef).T, E)
    coefb, *_ = np.linalg.lstsq(Deltabar.T, Ebar.T, rcond=None)
    diag["res_data_bar"] = _rel(Ebar - (Deltabar.T @ coefb).T, Ebar)
    diag["identifiable"] = bool(T > z + m)
    worst = max(diag["res_data"], diag["res_data_bar"])
    if worst > settings.residual_tol:
        return (
            Status.MODEL_MISMATCH,
            f"data equations residual {worst:.3g} > design.residual_tol={settings.residual_tol:g}; "
            f"{HINTS[Status.MODEL_MISMATCH]}",
            diag,
        )
    return Status.CERTIFIED, "", diag


def solve_g2(Delta: np.ndarray, E: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """Least-squares ``G_2`` of ``[Delta; E] G_2 = [[0; I]; 0]`` (thm1, thm2); returns residual."""
    z, T = Delta.shape
    J = np.vstack([np.zeros((n, z - n)), np.eye(z - n), np.zeros((n, z - n))])
    A = np.vstack([Delta, E])
    # row scaling keeps the least-squares problem balanced between the two blocks
    scale = 1.0 / np.maximum(np.linalg.norm(A, axis=1), 1e-300)
    G2, *_ = np.linalg.lstsq(A * scale[:, None], J * scale[:, None], rcond=None)
    res = float(np.abs(A @ G2 - J).max())
    return G2, res


def design_iss_certificate(
    Delta: np.ndarray,
    E: np.ndarray,
    U: np.ndarray,
    *,
    n: int,
    kappa: float,
    mu: float,
    D_norm: float,
    settings: ISSSettings,
) -> ISSCertificate:
    """Solve Theorem 2 (eq. ``thm-iss``) for one subsystem; never raises on bad data.

    Parameters
    ----------
    Delta : ndarray, shape (z, T)
        Dictionary evaluated on the excited states (eq. ``PD``).
    E : ndarray, shape (n, T)
        ``X^+ - D W``.
    U : ndarray, shape (m, T)
        Excited inputs.
    n : int
        States.
    kappa, mu : float
        Decay rate ``kappa_i`` and Young's-inequality weight ``mu_i`` (both > 0).
    D_norm : float
        ``||D_i||`` (full internal-input matrix).
    settings : ISSSettings
        Formulation, objective, margins.

    Returns
    -------
    ISSCertificate
        ``P, Phi, K = U [Y P, G_2], G = [Y P, G_2], Y, alpha1, alpha2, rho`` and the status.
    """
    t0 = time.perf_counter()
    z, T = Delta.shape
    cert = ISSCertificate(status=Status.SDP_FAILED, kappa=float(kappa), mu=float(mu))
    cert.rho = float(D_norm) ** 2 / float(mu)
    prob = get_problem(settings, n, z, T) if settings.interface == "cvxpy" else None
    t1 = time.perf_counter()
    try:
        if settings.formulation == "eliminated":
            Uz, s, Vt = np.linalg.svd(Delta)
            Dp = Vt[:z].T @ (Uz / s).T  # Delta^+ (T x z)
            Nul = Vt[z:].T  # basis of null(Delta), T x (T - z)
            M1 = E @ Dp[:, :n]
            M2 = E @ Nul
            # scale the null-space directions to unit columns: Gamma is rescaled back below
            # (the SDP is better conditioned when E N is weak, i.e. the input nearly lies in
            # the row space of Delta)
            nscale = np.maximum(np.linalg.norm(M2, axis=0), 1e-300)
            if settings.interface == "direct":
                status, Phi_d, Gam_d = solve_eliminated_direct(
                    M1,
                    M2 / nscale,
                    kappa=kappa,
                    mu=mu,
                    lmi_margin=settings.lmi_margin,
                    cond_cap=settings.cond_cap,
                    objective=settings.objective,
                    max_iter=settings.max_iter,
                )
                sol = {"Phi": Phi_d, "Gamma": Gam_d}
            else:
                status, sol = prob.solve(
                    kappa=kappa, mu=mu, max_iter=settings.max_iter, M1=M1, M2=M2 / nscale
                )
            if sol.get("Gamma") is not None:
                sol["Gamma"] = sol["Gamma"] / nscale[:, None]
        else:
            status, sol = prob.solve(
                kappa=kappa, mu=mu, max_iter=settings.max_iter, Delta=Delta, E=E
            )
    except (cp.error.SolverError, ValueError, ArithmeticError, RuntimeError) as exc:
        cert.message = f"solver error: {exc}; {HINTS[Status.SDP_FAILED]}"
        cert.timings = {"sdp": time.perf_counter() - t1}
        return cert
    cert.solver_status = str(status)
    cert.timings = {"sdp": time.perf_counter() - t1, "setup": t1 - t0}
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        cert.status = Status.SDP_INFEASIBLE
        cert.message = f"solver status {status}; {HINTS[Status.SDP_INFEASIBLE]}"
        return cert
    if status != cp.OPTIMAL or sol["Phi"] is None:
        cert.message = f"solver status {status}; {HINTS[Status.SDP_FAILED]}"
        return cert
    Phi = 0.5 * (sol["Phi"] + sol["Phi"].T)
    if settings.formulation == "eliminated":
        G2, _ = solve_g2(Delta, E, n)
        Y = Dp[:, :n] @ Phi + Nul @ sol["Gamma"]
    else:
        G2, Y = sol["G2"], sol["Y"]
    try:
        P = np.linalg.inv(Phi)
    except np.linalg.LinAlgError:
        cert.message = "returned Phi is singular; " + HINTS[Status.SDP_FAILED]
        return cert
    P = 0.5 * (P + P.T)
    ev = np.linalg.eigvalsh(P)
    G = np.hstack([Y @ P, G2])  # G = [G1 G2], G1 = Y P (proof of Theorem 2)
    cert.status = Status.CERTIFIED
    cert.P, cert.Phi, cert.Y, cert.G = P, Phi, Y, G
    cert.K = U @ G  # K = U [Y P, G2]
    cert.alpha1, cert.alpha2 = float(ev[0]), float(ev[-1])
    cert.timings["total"] = time.perf_counter() - t0
    return cert
