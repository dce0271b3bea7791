"""Per-subsystem status codes: a failure is reported, never raised, in batch work."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Status", "HINTS"]


class Status(IntEnum):
    """Outcome of one subsystem's design."""

    CERTIFIED = 0
    DATA_INVALID = 1
    DATA_NOT_RICH = 2
    MODEL_MISMATCH = 3
    SDP_INFEASIBLE = 4
    SDP_FAILED = 5
    VERIFICATION_FAILED = 6
    ISM_FAILED = 7
    WORKER_LOST = 8
    NOT_RUN = 9
    PRECISION_LIMITED = 10
    GAIN_EXCESSIVE = 11
    DATA_UNBOUNDED = 12

    @property
    def label(self) -> str:
        """Lower-case name used in tables."""
        return self.name.lower()


HINTS = {
    Status.DATA_INVALID: "the data contain NaN/inf or are constant; lower data.amplitude or "
    "data.x0_amplitude, or shorten data.T*data.tau so the open loop does not escape",
    Status.DATA_NOT_RICH: "increase data.T (T > z_i), the excitation amplitude, or change the seed",
    Status.MODEL_MISMATCH: "the data equations of Lemma 1 do not hold: the dictionary probably "
    "misses a term of the true dynamics; extend dictionary.terms",
    Status.SDP_INFEASIBLE: "the SDP of Theorem 2 is infeasible for these kappa_i, mu_i; "
    "lower design.kappa or collect richer data",
    Status.SDP_FAILED: "the solver did not return an accurate solution; try "
    "design.formulation=eliminated or richer data (lower cond(Delta))",
    Status.VERIFICATION_FAILED: "the returned numbers do not satisfy the certificate; "
    "increase design.lmi_margin or collect richer data",
    Status.ISM_FAILED: "C_i B_i is not positive definite; use ism.c_rule=pseudo_inverse",
    Status.WORKER_LOST: "the worker process running this shard died; rerun or lower parallel.n_jobs",
    Status.NOT_RUN: "not designed",
    Status.PRECISION_LIMITED: "the data's rounding, amplified by |G_i| and by Z(x) over the "
    "operating box ism.region, would push the sliding variable out of its band (Lemma 3); "
    "collect again (a longer data.T lowers |G_i|), use data.precision=extended, or lower ism.region",
    Status.GAIN_EXCESSIVE: "no certificate keeps the closed loop slow enough for the simulation "
    "step: collect again (new data), lower design.kappa, or run with a smaller sim.dt / "
    "sim.control_period (or a larger design.step_fraction)",
    Status.DATA_UNBOUNDED: "the open-loop data left the box data.state_bound (the plant escapes "
    "during collection); Algorithm 1 collects again with a shorter horizon and a smaller "
    "excitation; lower data.amplitude, data.x0_amplitude or data.tau",
}
