"""Algorithm 1's settings and its compact per-subsystem results (:class:`DesignBlock`).

Split out of :mod:`ddism_lab.design.algorithm`, which re-exports every name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddism_lab.design.ism import ISMSettings
from ddism_lab.design.iss import ISSSettings
from ddism_lab.design.status import Status
from ddism_lab.design.verify import CHECKS, VerifySettings

__all__ = ["DesignSettings", "DesignBlock", "STAGES", "SCALARS", "ARRAY_FIELDS"]

STAGES = ("data", "sdp", "ism", "verify")
SCALARS = (
    "alpha1",
    "alpha2",
    "rho",
    "kappa",
    "mu",
    "Theta",
    "theta_bound",
    "cond_delta",
    "cond_delta_bar",
    "rank_delta",
    "rank_delta_bar",
    "res_data",
    "res_data_bar",
    *CHECKS,
    "ism_margin",
    "mismatch_pred",
    "max_abs_K",
    "max_abs_K1",
    "fastest_mode",
    "euler_margin",
)


@dataclass(frozen=True)
class DesignSettings:
    """All design settings of Algorithm 1.

    Parameters
    ----------
    iss, ism, verify
        Theorem 2, Lemmas 1/3 and the a-posteriori checks.
    max_rounds : int
        Rounds of "collect again".
    T_growth : float
        Factor on ``T`` where a longer horizon is what the data need.
    T_min : int
        Smallest ``T`` Algorithm 1 starts from: ``z_i + m_i`` (Lemma 1's ``[Delta; U]`` needs
        full row rank, so ``T >= z_i + m_i``; the config sets it from the dictionary and the
        plant's inputs); round 0 uses ``max(data.T, T_min)``.
    max_experiments : int
        Cap on the experiment pairs a re-collection may stack (``data.experiments``).
    recollect_binding : bool
        All verified, Theorem 3 fails: collect the binding ones again (False: exact data, where
        it cannot help, and ``design.kappa_fallback`` follows).
    """

    iss: ISSSettings = field(default_factory=ISSSettings)
    ism: ISMSettings = field(default_factory=ISMSettings)
    verify: VerifySettings = field(default_factory=VerifySettings)
    max_rounds: int = 5
    T_growth: float = 2.0
    T_min: int = 0
    max_experiments: int = 64
    recollect_binding: bool = True


#: per-subsystem array fields of a DesignBlock (leading axis S), the index first
ARRAY_FIELDS = ("index", "status", "verified", "P", "K", "F", "B_hat", "C", "round", "T")


@dataclass
class DesignBlock:
    """Compact per-subsystem results for a set of subsystems (leading axis S)."""

    index: np.ndarray
    status: np.ndarray
    verified: np.ndarray
    messages: list[str]
    scalars: dict[str, np.ndarray]
    P: np.ndarray
    K: np.ndarray
    F: np.ndarray
    B_hat: np.ndarray
    C: np.ndarray
    round: np.ndarray
    T: np.ndarray
    timings: dict[str, np.ndarray]
    #: next-round designs made at once by the worker (:func:`collect_ahead`): ``(plan key, block)``
    ahead: list = field(default_factory=list)

    @classmethod
    def empty(cls, index: np.ndarray, n: int, m: int, z: int) -> DesignBlock:
        """A block of S not-yet-designed subsystems."""
        S = len(index)
        nan = np.nan
        return cls(
            index=np.asarray(index, np.int64),
            status=np.full(S, int(Status.NOT_RUN), np.int8),
            verified=np.zeros(S, bool),
            messages=[""] * S,
            scalars={k: np.full(S, nan) for k in SCALARS},
            P=np.full((S, n, n), nan),
            K=np.full((S, m, z), nan),
            F=np.full((S, n, z), nan),
            B_hat=np.full((S, n, m), nan),
            C=np.full((S, m, n), nan),
            round=np.zeros(S, np.int16),
            T=np.zeros(S, np.int32),
            timings={k: np.zeros(S) for k in STAGES},
        )

    def __len__(self) -> int:
        return len(self.index)

    @property
    def ok(self) -> np.ndarray:
        """Certified and verified."""
        return (self.status == int(Status.CERTIFIED)) & self.verified

    def update(self, rows: np.ndarray, other: DesignBlock) -> None:
        """Overwrite ``rows`` of this block with ``other`` (same length as ``rows``)."""
        rows = np.asarray(rows)
        for name in ARRAY_FIELDS[1:]:  # the index stays
            getattr(self, name)[rows] = getattr(other, name)
        for k in self.scalars:
            self.scalars[k][rows] = other.scalars[k]
        for k in self.timings:
            self.timings[k][rows] += other.timings[k]  # time adds up over Algorithm-1 rounds
        for r, msg in zip(rows, other.messages, strict=True):
            self.messages[int(r)] = msg

    def take(self, rows: np.ndarray) -> DesignBlock:
        """The block of ``rows`` (positions in this block); ``ahead`` is not carried."""
        rows = np.asarray(rows)
        return DesignBlock(
            **{name: getattr(self, name)[rows] for name in ARRAY_FIELDS},
            messages=[self.messages[int(r)] for r in rows],
            scalars={k: v[rows] for k, v in self.scalars.items()},
            timings={k: v[rows] for k, v in self.timings.items()},
        )

    @staticmethod
    def concat(blocks: list[DesignBlock]) -> DesignBlock:
        """Concatenate blocks (in the given order)."""
        b0 = blocks[0]
        return DesignBlock(
            **{name: np.concatenate([getattr(b, name) for b in blocks]) for name in ARRAY_FIELDS},
            messages=[m for b in blocks for m in b.messages],
            scalars={k: np.concatenate([b.scalars[k] for b in blocks]) for k in b0.scalars},
            timings={k: np.concatenate([b.timings[k] for b in blocks]) for k in b0.timings},
            ahead=[a for b in blocks for a in b.ahead],
        )

    def nbytes(self) -> int:
        """Bytes held by the numeric arrays."""
        arrs = [getattr(self, name) for name in ARRAY_FIELDS]
        arrs += [*self.scalars.values(), *self.timings.values()]
        return int(sum(a.nbytes for a in arrs))
