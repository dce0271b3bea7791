"""Settings and result types of Theorem 2 (eq. ``thm-iss``): the ``design`` config group.

:class:`ISSSettings` is validated once (a clear :class:`~ddism_lab.errors.ISSSettingsError`
naming the key) and passed as a typed object; :class:`ISSCertificate` is one subsystem's result.
Split out of :mod:`ddism_lab.design.iss`, which re-exports every name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddism_lab.design.status import Status
from ddism_lab.errors import ISSSettingsError

__all__ = [
    "ISSSettings",
    "ISSCertificate",
    "ISSSettingsError",
    "FORMULATIONS",
    "INTERFACES",
    "OBJECTIVES",
    "SPECTRAL_RULES",
    "DEFAULT_SIM_DT",
    "design_step",
]

FORMULATIONS = ("eliminated", "literal")
INTERFACES = ("cvxpy", "direct")
OBJECTIVES = ("max_alpha1", "feasibility")
SPECTRAL_RULES = ("auto", "always", "off")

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
