"""The DPP-compiled cvxpy form of Theorem 2 (eqs. ``thm1``-``thm4``), cached per shape.

Both formulations of :mod:`ddism_lab.design.iss` (``literal``: the paper's equalities inside
the conic problem; ``eliminated``: ``Y = Delta^+ [Phi; 0] + N Gamma``) and both objectives
(``feasibility``, ``max_alpha1``). Split out of :mod:`ddism_lab.design.iss`, which re-exports
every name.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np

from ddism_lab.design.iss_settings import ISSSettings

__all__ = ["ISSProblem", "get_problem"]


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
