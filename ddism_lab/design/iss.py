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

from ddism_lab.design.direct import assemble_batch, solve_assembled
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "ISSSettings",
    "ISSCertificate",
    "ISSProblem",
    "get_problem",
    "data_matrices",
    "check_data",
    "solve_g2",
    "refine_gains",
    "design_iss_certificate",
    "FORMULATIONS",
    "OBJECTIVES",
    "SPECTRAL_RULES",
    "design_step",
    "in_region",
]

FORMULATIONS = ("eliminated", "literal")
INTERFACES = ("cvxpy", "direct")
OBJECTIVES = ("max_alpha1", "feasibility")
SPECTRAL_RULES = ("auto", "always", "off")


from ddism_lab.errors import ISSSettingsError  # noqa: E402 - defined in ddism_lab.errors

#: the simulator's default step (conf/sim/default.yaml), used when the sim group gives none
DEFAULT_SIM_DT = 1e-4


def design_step(design: dict, sim: dict | None) -> float:
    """The step ``h`` the design must suit: ``design.step``, else ``max(sim.dt, sim.control_period)``.

    The designer learns it through its settings (``ISSSettings.step``), never from the plant.

    Examples
    --------
    >>> design_step({}, {"dt": 1e-4, "control_period": 1e-3})
    0.001
    >>> design_step({"step": 0.01}, {"dt": 1e-4})
    0.01
    >>> design_step({}, None)  # no sim group: the simulator's default step
    0.0001
    """
    explicit = design.get("step")
    if explicit is not None:
        return float(explicit)
    sim = sim or {}
    dt = sim.get("dt")
    dt = DEFAULT_SIM_DT if dt is None else float(dt)
    cp_ = sim.get("control_period")
    return max(dt, float(cp_)) if cp_ is not None else dt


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
    robust : bool
        Beyond the paper (noisy data, eliminated formulation): restrict the null-space
        coordinates of ``Y`` to the ``m_i`` dominant singular directions of ``E N`` (for
        noise-free data ``E N = B U N`` has rank ``m_i``; the other directions are noise the SDP
        would otherwise use as actuation, e.g. in unactuated rows).
    interface : {"cvxpy", "direct"}
        ``cvxpy``: the DPP-compiled cvxpy problem; ``direct``: the same eliminated problem
        assembled in conic form by hand and passed straight to Clarabel (no cvxpy overhead;
        eliminated formulation only).
    gain_weight : float
        Beyond the paper: ``> 0`` adds ``gain_weight * beta`` to the objective with the LMI
        ``[[beta I_m, U Y], [(U Y)', Phi]] >= 0``, i.e. ``K_1 Phi K_1' <= beta I`` for the linear
        gain ``K_1 = U Y P`` (Schur complement; ``U Y`` is affine in ``Phi`` and the null-space
        coordinates). ``max_alpha1`` alone leaves the skew part of the closed loop free; with
        ``m_i >= 2`` that gave gains of 1e4 and poles near ``-17 +- 3000j`` on a 3-state,
        2-input ring, which this bounds. ``design.interface=direct`` only; 0 is the paper's SDP.
        An explicit override: the default path bounds the closed-loop spectrum instead
        (``spectral_rule``), which also bounds ``K_1``.
    input_free_particular : bool
        Eliminated formulation, in the retries beyond the paper's solve (raised cap, LMI
        region): write ``Y = Y_0(Phi) + N Gamma`` with the particular solution of eq. ``thm3``
        that uses no input (``U Y_0 = 0``) rather than the minimum-norm ``Delta^+ [Phi; 0]``
        of the first solve: a change of the free coordinates ``Gamma`` (same feasible set, same
        certificate) that keeps the SDP's data at the plant's scale when ``cond(Delta)`` is
        large. ``False``: the minimum-norm solution throughout.
    step : float
        The step ``h`` (s) at which the closed loop will run: ``max(sim.dt,
        sim.control_period)``, given to the designer through its settings (never the plant);
        0 = unknown (no spectral bound; the diagnostics are then NaN).
    step_fraction : float
        ``nu``: the fastest data-based closed-loop mode may reach ``|lambda| <= nu / h``.
    spectral_rule : {"auto", "always", "off"}
        Beyond the paper, for usable certificates. The nominal closed loop under ``u* = K_i
        Z(x)`` is exactly linear, ``x' = F_1 x`` with ``F_1 = E G_1 = E Y P`` (the nonlinear
        columns cancel, eq. ``lemma_closed``), so its fastest mode and the explicit-Euler
        stability of the step are data-based numbers. ``auto``: solve the paper's SDP; where
        ``max |lambda(F_1)| > nu / h``, solve it again with the LMI region
        ``[[r Phi, q Phi + E Y], [(q Phi + E Y)', r Phi]] >= 0``, ``q = r = nu / (2 h)``
        (every eigenvalue of ``F_1`` in the disk of centre ``-q`` and radius ``r``; linear in
        ``Phi`` and ``Gamma``, so Theorem 2's LMIs stay exact and the certificate is the
        paper's). A subsystem the region makes infeasible gets ``gain_excessive``. ``always``:
        the region from the start; ``off``: the paper's SDP alone (diagnostics still reported).
        Eliminated formulation only (the literal one is reported, not bounded).
    data_bound : float
        Data whose states exceed ``|x| <= data_bound`` are ``data_unbounded`` (the open loop
        escaped during collection: finite but numerically useless data); Algorithm 1 then
        collects again with shorter experiments and a smaller excitation.
    """

    formulation: str = "eliminated"
    objective: str = "max_alpha1"
    lmi_margin: float = 1e-6
    cond_cap: float = 100.0
    rank_tol: float = 1e-13
    residual_tol: float = 1e-6
    max_iter: int = 200
    interface: str = "cvxpy"
    robust: bool = False
    gain_weight: float = 0.0
    input_free_particular: bool = True
    step: float = 0.0
    step_fraction: float = 0.2
    spectral_rule: str = "auto"
    data_bound: float = 1e6

    @property
    def omega(self) -> float:
        """Largest admissible ``|lambda(F_1)|`` (``nu / h``), ``inf`` when unbounded."""
        if self.spectral_rule == "off" or not self.step > 0:
            return float("inf")
        return self.step_fraction / self.step

    def __post_init__(self) -> None:
        if self.spectral_rule not in SPECTRAL_RULES:
            raise ISSSettingsError(
                f"design.spectral_rule={self.spectral_rule!r}; choose one of {SPECTRAL_RULES}"
            )
        if not (np.isfinite(self.step) and self.step >= 0):
            raise ISSSettingsError(f"design.step must be >= 0 (s; 0 = unknown), got {self.step!r}")
        if not (np.isfinite(self.step_fraction) and 0 < self.step_fraction <= 2):
            raise ISSSettingsError(
                f"design.step_fraction must be in (0, 2] (explicit Euler is stable for "
                f"|1 + h lambda| < 1), got {self.step_fraction!r}"
            )
        if not (np.isfinite(self.gain_weight) and self.gain_weight >= 0):
            raise ISSSettingsError(f"design.gain_weight must be >= 0, got {self.gain_weight!r}")
        if self.gain_weight > 0 and self.interface != "direct":
            raise ISSSettingsError(
                "design.gain_weight > 0 needs design.interface=direct (the hand-assembled SDP)"
            )
        if self.interface not in INTERFACES:
            raise ISSSettingsError(
                f"design.interface={self.interface!r}; choose one of {INTERFACES}"
            )
        if self.robust and self.formulation != "eliminated":
            raise ISSSettingsError("design.robust=true needs design.formulation=eliminated")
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
    pinvA = np.linalg.pinv(A64 * scale, rcond=1e-15)  # (S, T, z + n): G_2 columns
    if U is None:
        pinvD = np.linalg.pinv(A64[:, :z], rcond=1e-15)  # (S, T, z): G_1 columns
    else:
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
) -> tuple[np.ndarray, list[str], dict[str, np.ndarray]]:
    """Richness (Remark 3) and consistency (Lemma 1) of a shard's data, vectorised.

    Parameters
    ----------
    Delta, Deltabar : ndarray, shape (S, z, T)
    U : ndarray, shape (S, m, T)
    E, Ebar : ndarray, shape (S, n, T)
        ``X^+ - D W`` and its zero-input twin.
    settings : ISSSettings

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
        _, _, Vt = np.linalg.svd(safe(M), full_matrices=False)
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


def solve_g2(Delta: np.ndarray, E: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``G_2`` of ``[Delta; E] G_2 = [[0; I]; 0]`` (thm1, thm2).

    Works on one subsystem (z, T) or a stack (S, z, T); returns ``G_2`` and the max-abs
    residual (per subsystem for a stack).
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
    return (G2[0], res[0]) if single else (G2, res)


@dataclass
class ISSBatch:
    """Theorem-2 results for a stack of subsystems (leading axis S)."""

    status: np.ndarray
    messages: list[str]
    Phi: np.ndarray
    Y: np.ndarray
    G: np.ndarray
    P: np.ndarray
    K: np.ndarray
    alpha1: np.ndarray
    alpha2: np.ndarray
    rho: np.ndarray
    solver_status: list[str]
    t_sdp: np.ndarray


def _nullspace_data(Delta: np.ndarray, E: np.ndarray, n: int):
    """``Delta^+[:, :n]``, ``null(Delta)``, ``M1 = E Delta^+[:, :n]``, ``M2 = E N`` (stacked)."""
    S, z, T = Delta.shape
    Uz, sv, Vt = np.linalg.svd(Delta)  # Vt (S, T, T)
    Dp = np.swapaxes(Vt[:, :z], 1, 2) @ np.swapaxes(Uz / sv[:, None, :], 1, 2)  # (S, T, z)
    Nul = np.swapaxes(Vt[:, z:], 1, 2)  # (S, T, T - z)
    Dpn = Dp[:, :, :n]
    return Dpn, Nul, E @ Dpn, E @ Nul


def in_region(lam: np.ndarray, omega: float, rtol: float = 1e-3) -> np.ndarray:
    """Whether eigenvalues lie in the disk of centre ``-omega/2`` and radius ``omega/2``.

    The LMI region of ``ISSSettings.spectral_rule``: ``|lambda| <= omega`` and, for the step
    ``h = nu / omega``, ``|1 + h lambda| <= 1`` (explicit Euler stable; lightly damped fast
    oscillations are outside). ``rtol`` relative to ``omega`` absorbs the solver's tolerance.

    Examples
    --------
    >>> in_region(np.array([-1.0, -3 + 921j]), 2000.0)
    array([ True, False])
    """
    return np.abs(np.asarray(lam) + 0.5 * omega) <= 0.5 * omega * (1 + rtol)


def _resolve(
    rows, out, Gam, M1, M2s, nscale, kappa, mu, settings, *, n, m, Q, cond_cap, omega, resolved
):
    """Theorem 2 again for ``rows`` (cap ``cond_cap``, LMI region of ``omega`` if finite).

    Rows solved are written into ``out`` / ``Gam`` as certified (pending verification);
    returns the rows still unsolved and their solver labels.
    """
    gain = Q is not None
    disk = np.isfinite(omega)
    A_d, b_d = assemble_batch(
        M1[rows],
        M2s[rows],
        kappa[rows],
        mu[rows],
        lmi_margin=settings.lmi_margin,
        cond_cap=cond_cap,
        objective=settings.objective,
        Q1=Q[0][rows] if gain else None,
        Q2=Q[1][rows] if gain else None,
        disk=np.full(len(rows), omega) if disk else None,
    )
    left, labels = [], []
    for j, r in enumerate(rows):
        ts = time.perf_counter()
        try:
            status, Phi_r, Gam_r = solve_assembled(
                A_d[j],
                b_d[j],
                n,
                M2s.shape[2],
                settings.objective,
                settings.max_iter,
                m=m if gain else 0,
                gain_weight=settings.gain_weight if gain else 0.0,
                disk=disk,
            )
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            status, Phi_r = f"solver error ({exc})", None
        out.t_sdp[r] += time.perf_counter() - ts
        tag = f"cap={cond_cap:g}" + (",region" if disk else "")
        out.solver_status[r] = f"{out.solver_status[r]}+{tag}:{status}".lstrip("+")
        if status in ("optimal", "optimal_inaccurate") and Phi_r is not None:
            out.Phi[r] = 0.5 * (Phi_r + Phi_r.T)
            Gam[r] = Gam_r / nscale[r][:, None]
            out.status[r] = int(Status.CERTIFIED)
            out.messages[r] = ""
            resolved[r] = True
        else:
            left.append(r)
            labels.append(status)
    return np.asarray(left, dtype=np.int64), labels


def _closed_loop_modes(out, Gam, M1, M2, r) -> np.ndarray:
    """Eigenvalues of the data-based ``F_1 = E Y P = (M1 Phi + M2 Gamma) Phi^-1``."""
    with np.errstate(all="ignore"):
        try:
            F1 = (M1[r] @ out.Phi[r] + M2[r] @ Gam[r]) @ np.linalg.inv(out.Phi[r])
            return np.linalg.eigvals(F1)
        except np.linalg.LinAlgError:
            return np.array([np.inf])


#: factors on ``design.cond_cap`` tried where the capped SDP is infeasible (max_alpha1)
CAP_RELAX = (1.0, 1e2, 1e4)


def _usable_passes(
    out, Gam, M1, M2, M2s, nscale, kappa, mu, settings, *, n, m, Q, always, M1_re, resolved
):
    """Beyond the paper's single solve: relax the cap on ``cond(Phi)``, then the LMI region.

    1. ``max_alpha1`` caps ``cond(Phi)`` (``design.cond_cap``); where that makes the SDP
       infeasible (long chains of integrators need ill-conditioned Lyapunov matrices), the cap
       is raised by ``CAP_RELAX`` (Theorem 2 itself has no cap).
    2. ``ISSSettings.spectral_rule``: where the closed loop leaves the region (or always), solve
       again inside it, relaxing the cap likewise; rows the region makes infeasible get
       ``gain_excessive``.
    """
    caps = (
        [settings.cond_cap * f for f in CAP_RELAX]
        if settings.objective == "max_alpha1"
        else [settings.cond_cap]
    )
    omega = settings.omega
    spectral = np.isfinite(omega)
    S = out.status.shape[0]
    if not always:
        rows = np.flatnonzero(out.status == int(Status.SDP_INFEASIBLE))
        for cap in caps[1:]:
            if rows.size == 0:
                break
            rows, _ = _resolve(
                rows,
                out,
                Gam,
                M1_re,
                M2s,
                nscale,
                kappa,
                mu,
                settings,
                n=n,
                m=m,
                Q=Q,
                cond_cap=cap,
                omega=np.inf,
                resolved=resolved,
            )
    if not spectral:
        return
    fast = np.full(S, np.nan)
    need = list(range(S)) if always else []
    first_failed = (out.status == int(Status.SDP_FAILED)) & (not always)
    if not always:
        # the paper's SDP stalled (inaccurate): the region often conditions it, try it too
        need += [int(r) for r in np.flatnonzero(first_failed)]
        for r in np.flatnonzero(out.status == int(Status.CERTIFIED)):
            lam = _closed_loop_modes(out, Gam, M1, M2, r)
            fast[r] = np.abs(lam).max()
            if not in_region(lam, omega).all():
                need.append(r)
    rows = np.asarray(need, dtype=np.int64)
    labels: list[str] = []
    for cap in caps:
        if rows.size == 0:
            return
        rows, labels = _resolve(
            rows,
            out,
            Gam,
            M1_re,
            M2s,
            nscale,
            kappa,
            mu,
            settings,
            n=n,
            m=m,
            Q=Q,
            cond_cap=cap,
            omega=omega,
            resolved=resolved,
        )
    for r, status in zip(rows, labels, strict=True):
        if first_failed[r]:  # it was not certified before the region either
            out.messages[r] += f" (and with the LMI region: {status})"
            continue
        out.status[r] = int(Status.GAIN_EXCESSIVE)
        seen = (
            f"the paper's SDP gives a data-based closed loop F_1 with modes outside the disk "
            f"|lambda + w/2| <= w/2 (fastest |lambda|={fast[r]:.3g} rad/s)"
            if np.isfinite(fast[r])
            else "design.spectral_rule=always"
        )
        out.messages[r] = (
            f"{seen}, w = design.step_fraction / design.step = {settings.step_fraction:g} / "
            f"{settings.step:g} s = {omega:.4g} rad/s, and the SDP with that region is {status} "
            f"(cond(Phi) cap up to {caps[-1]:g}); {HINTS[Status.GAIN_EXCESSIVE]}"
        )


def solve_iss_batch(
    Delta: np.ndarray,
    E: np.ndarray,
    U: np.ndarray,
    *,
    n: int,
    kappa: np.ndarray,
    mu: np.ndarray,
    D_norm: np.ndarray,
    settings: ISSSettings,
) -> ISSBatch:
    """Theorem 2 (eq. ``thm-iss``) for a stack of subsystems; never raises on bad data.

    Linear algebra (pseudo-inverses, null spaces, ``G_2``, ``P``, ``K``) is vectorised over the
    stack; only the conic solves loop. See :func:`design_iss_certificate` for one subsystem.
    """
    S, z, T = Delta.shape
    m = U.shape[1]
    kappa = np.broadcast_to(np.asarray(kappa, float), (S,))
    mu = np.broadcast_to(np.asarray(mu, float), (S,))
    out = ISSBatch(
        status=np.full(S, int(Status.SDP_FAILED), np.int8),
        messages=[""] * S,
        Phi=np.full((S, n, n), np.nan),
        Y=np.full((S, T, n), np.nan),
        G=np.full((S, T, z), np.nan),
        P=np.full((S, n, n), np.nan),
        K=np.full((S, m, z), np.nan),
        alpha1=np.full(S, np.nan),
        alpha2=np.full(S, np.nan),
        rho=np.asarray(D_norm, float) ** 2 / mu,
        solver_status=[""] * S,
        t_sdp=np.zeros(S),
    )
    if S == 0:
        return out
    t0 = time.perf_counter()
    if settings.formulation == "eliminated":
        Dpn, Nul, M1, M2 = _nullspace_data(Delta, E, n)
        if settings.robust and M2.shape[2] > m:
            # E N = B U N exactly for noise-free data (rank <= m); with noisy data the extra
            # singular directions are noise that the SDP would use as fake actuation (huge
            # Gamma). Keep the m dominant input directions of E N: Y = Delta^+[Phi; 0] + N V_m G'
            _, _, Vt2 = np.linalg.svd(M2, full_matrices=False)
            Vm = np.swapaxes(Vt2[:, :m], 1, 2)  # (S, r, m)
            Nul, M2 = Nul @ Vm, M2 @ Vm
        # the retries (_usable_passes) use, if asked, a change of variables (same feasible
        # set): the particular solution of eq. thm3 with no input, U Y_0 = 0, i.e. Y_0 =
        # (I - N (U N)^+ U) Delta^+ [Phi; 0]. Then M1 = E Y_0 Phi^-1 is the open loop's linear
        # block (A_lin for noise-free data) instead of E Delta^+[:, :n], which carries
        # U Delta^+ and is huge when cond(Delta) is: the conic solver then works on data of
        # the plant's own scale. The first solve stays the paper's (minimum-norm Delta^+)
        Dpn_re, M1_re = Dpn, M1
        if settings.input_free_particular:
            UN = U @ Nul
            Dpn_re = Dpn - Nul @ (np.linalg.pinv(UN, rcond=1e-12) @ (U @ Dpn))
            M1_re = E @ Dpn_re
        # unit columns for E N: Gamma is rescaled back (better conditioned SDP when the input
        # nearly lies in the row space of Delta)
        nscale = np.maximum(np.linalg.norm(M2, axis=1), 1e-300)  # (S, r)
        M2s = M2 / nscale[:, None, :]
        G2, _ = solve_g2(Delta, E, n)
    T_eff = z + M2s.shape[2] if settings.formulation == "eliminated" else T
    prob = get_problem(settings, n, z, T_eff) if settings.interface == "cvxpy" else None
    gain = settings.gain_weight > 0 and settings.interface == "direct"

    def gain_blocks(Dp):  # U Y = U Dp Phi + U N Gamma (with Gamma's column scaling)
        Q1, Q2 = U @ Dp, (U @ Nul) / nscale[:, None, :]
        # the block is scaled to unit size (beta' = beta / g^2, weight * g^2): the raw U Y
        # can be 1e4 times Phi, which stalls the interior-point method
        gscale = np.maximum(
            np.linalg.norm(np.concatenate([Q1, Q2], axis=2), 2, axis=(1, 2)), 1e-300
        )
        return Q1 / gscale[:, None, None], Q2 / gscale[:, None, None]

    if settings.interface == "direct":
        Q1 = Q2 = None
        if gain:
            Q1, Q2 = gain_blocks(Dpn)
        A_all, b_all = assemble_batch(
            M1,
            M2s,
            kappa,
            mu,
            lmi_margin=settings.lmi_margin,
            cond_cap=settings.cond_cap,
            objective=settings.objective,
            Q1=Q1,
            Q2=Q2,
        )
    t_setup = (time.perf_counter() - t0) / S
    Gam = np.zeros((S, Nul.shape[2] if settings.formulation == "eliminated" else T - z, n))
    omega = settings.omega
    spectral = settings.formulation == "eliminated" and np.isfinite(omega)
    always = spectral and settings.spectral_rule == "always"
    for r in range(0 if always else S):
        ts = time.perf_counter()
        try:
            if settings.formulation == "literal":
                status, sol = prob.solve(
                    kappa=kappa[r], mu=mu[r], max_iter=settings.max_iter, Delta=Delta[r], E=E[r]
                )
            elif settings.interface == "direct":
                status, Phi_r, Gam_r = solve_assembled(
                    A_all[r],
                    b_all[r],
                    n,
                    M2s.shape[2],
                    settings.objective,
                    settings.max_iter,
                    m=m if gain else 0,
                    gain_weight=settings.gain_weight if gain else 0.0,
                )
                sol = {"Phi": Phi_r, "Gamma": Gam_r}
            else:
                status, sol = prob.solve(
                    kappa=kappa[r], mu=mu[r], max_iter=settings.max_iter, M1=M1[r], M2=M2s[r]
                )
        except (cp.error.SolverError, ValueError, ArithmeticError, RuntimeError) as exc:
            out.messages[r] = f"solver error: {exc}; {HINTS[Status.SDP_FAILED]}"
            out.t_sdp[r] = time.perf_counter() - ts + t_setup
            continue
        out.t_sdp[r] = time.perf_counter() - ts + t_setup
        out.solver_status[r] = str(status)
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            out.status[r] = int(Status.SDP_INFEASIBLE)
            out.messages[r] = f"solver status {status}; {HINTS[Status.SDP_INFEASIBLE]}"
            continue
        if status != cp.OPTIMAL or sol["Phi"] is None:
            out.messages[r] = f"solver status {status}; {HINTS[Status.SDP_FAILED]}"
            continue
        out.Phi[r] = 0.5 * (sol["Phi"] + sol["Phi"].T)
        out.status[r] = int(Status.CERTIFIED)
        if settings.formulation == "eliminated":
            Gam[r] = sol["Gamma"] / nscale[r][:, None]
        else:
            out.Y[r], out.G[r, :, n:] = sol["Y"], sol["G2"]
    if settings.formulation == "eliminated":
        resolved = np.zeros(S, bool)
        _usable_passes(
            out,
            Gam,
            M1,
            M2,
            M2s,
            nscale,
            kappa,
            mu,
            settings,
            n=n,
            m=m,
            Q=gain_blocks(Dpn_re) if gain else None,
            always=always,
            M1_re=M1_re,
            resolved=resolved,
        )
        Dpn = np.where(resolved[:, None, None], Dpn_re, Dpn)  # each row's own parametrization
    t1 = time.perf_counter()
    ok = out.status == int(Status.CERTIFIED)
    if settings.formulation == "eliminated":
        out.Y = np.where(ok[:, None, None], Dpn @ np.nan_to_num(out.Phi) + Nul @ Gam, np.nan)
        out.G[:, :, n:] = G2
    with np.errstate(all="ignore"):
        det_ok = ok & (np.abs(np.linalg.det(np.nan_to_num(out.Phi))) > 0)
        P = np.full((S, n, n), np.nan)
        if det_ok.any():
            P[det_ok] = np.linalg.inv(out.Phi[det_ok])
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
    for r in np.flatnonzero(ok & ~det_ok):
        out.status[r] = int(Status.SDP_FAILED)
        out.messages[r] = "returned Phi is singular; " + HINTS[Status.SDP_FAILED]
    ok = det_ok
    out.P = P
    out.G[:, :, :n] = out.Y @ P  # G = [G1 G2], G1 = Y P (proof of Theorem 2)
    out.K = U @ out.G  # K = U [Y P, G2]
    ev = np.full((S, n), np.nan)
    if ok.any():
        ev[ok] = np.linalg.eigvalsh(P[ok])
    out.alpha1, out.alpha2 = ev[:, 0], ev[:, -1]
    out.t_sdp += (time.perf_counter() - t1) / S
    return out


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
    b = solve_iss_batch(
        Delta[None],
        E[None],
        U[None],
        n=n,
        kappa=np.array([kappa]),
        mu=np.array([mu]),
        D_norm=np.array([D_norm]),
        settings=settings,
    )
    st = Status(int(b.status[0]))
    cert = ISSCertificate(
        status=st,
        message=b.messages[0],
        kappa=float(kappa),
        mu=float(mu),
        rho=float(b.rho[0]),
        solver_status=b.solver_status[0],
        timings={"sdp": float(b.t_sdp[0])},
    )
    if st == Status.CERTIFIED:
        cert.P, cert.Phi, cert.Y, cert.G, cert.K = b.P[0], b.Phi[0], b.Y[0], b.G[0], b.K[0]
        cert.alpha1, cert.alpha2 = float(b.alpha1[0]), float(b.alpha2[0])
    return cert
