"""Algorithm 1: per-subsystem design, verification, composition and "collect again".

:func:`design_dataset` runs steps 3-11 of Algorithm 1 for a shard of subsystems whose data
are given; :func:`run_algorithm1` drives the rounds: subsystems whose data, SDP or verification
failed, and those that bind a failed composition, are collected again (new excitation, longer
``T``) for a bounded number of rounds. Data collection is injected as a callback so that this
package never touches the plant.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ddism_lab.design.block import (
    ARRAY_FIELDS,
    SCALARS,
    STAGES,
    DesignBlock,
    DesignSettings,
)
from ddism_lab.design.compose import NetworkCertificate
from ddism_lab.design.shard_design import MARGIN_RETRY, design_dataset
from ddism_lab.design.status import HINTS, Status

__all__ = [
    "DesignSettings",
    "DesignBlock",
    "CollectionPlan",
    "design_dataset",
    "run_algorithm1",
    "design_summary",
    "STAGES",
]

# names of the split modules that stay importable from here (block, shard_design)
_REEXPORTS = (ARRAY_FIELDS, SCALARS, MARGIN_RETRY)


@dataclass(frozen=True)
class CollectionPlan:
    """How Algorithm 1 asks for a subsystem's next data (beside ``T``).

    ``experiments`` experiment pairs stacked (``data.experiments``) and the excitation and
    initial-state amplitudes scaled by ``excitation_scale``. :meth:`apply` turns the data
    settings of a run into the re-collection's (any dataclass with ``experiments``,
    ``amplitude`` and ``x0_amplitude``), so this package never imports the data module.
    """

    experiments: int = 1
    excitation_scale: float = 1.0

    def apply(self, data_settings):
        """The data settings for this plan (``T`` set by the caller)."""
        import dataclasses

        base_k = int(getattr(data_settings, "experiments", 1))
        return dataclasses.replace(
            data_settings,
            experiments=int(min(max(base_k, self.experiments), data_settings.T)),
            amplitude=data_settings.amplitude * self.excitation_scale,
            x0_amplitude=data_settings.x0_amplitude * self.excitation_scale,
        )


@dataclass
class RoundReport:
    """What happened in one round of Algorithm 1.

    ``failures`` counts the attempted subsystems that failed, by status label; ``first`` gives
    the first such subsystem's message per status; ``plan`` what the next round changes.
    """

    round: int
    n_attempted: int
    n_ok: int
    T: int | list[int]
    composition: dict
    wall_s: float
    failures: dict = field(default_factory=dict)
    first: dict = field(default_factory=dict)
    plan: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return self.__dict__.copy()


def _round_failures(block: DesignBlock, todo: np.ndarray) -> tuple[dict, dict]:
    counts: dict[str, int] = {}
    first: dict[str, dict] = {}
    bad = todo[~block.ok[todo]]
    for r in bad:
        label = Status(int(block.status[r])).label
        counts[label] = counts.get(label, 0) + 1
        if label not in first:
            first[label] = {"subsystem": int(block.index[r]), "message": block.messages[int(r)]}
    return counts, first


def next_collection(
    block: DesignBlock, k_cur: np.ndarray, a_cur: np.ndarray, rnd: int, settings: DesignSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How Algorithm 1 collects the failed subsystems of ``block`` again (its one rule).

    Per subsystem, from its own status, ``T`` and round only (see :func:`run_algorithm1`,
    Notes), so the driver and a worker that collects again at once (:func:`collect_ahead`)
    make the same plan. ``k_cur``, ``a_cur``: the experiment pairs and excitation scale of the
    data ``block`` was designed from.

    Returns
    -------
    T, experiments, excitation_scale : ndarray, shape (len(block),)
    """
    st = block.status
    blew = np.isin(st, [int(Status.DATA_INVALID), int(Status.DATA_UNBOUNDED)])
    z = block.K.shape[2]
    m = block.K.shape[1]
    bar_deficient = (st == int(Status.DATA_NOT_RICH)) & (block.scalars["rank_delta_bar"] < z)
    excited_short = (st == int(Status.DATA_NOT_RICH)) & ~bar_deficient
    longer = excited_short | (st == int(Status.PRECISION_LIMITED))
    other = ~(blew | bar_deficient | longer)
    T_cur = block.T.astype(np.int64)
    grow = np.ceil(T_cur * settings.T_growth).astype(np.int64)
    T_new = np.where(longer | (other & (rnd >= 1)), grow, T_cur)
    T_new = np.maximum(T_new, z + m)
    k_cur = np.asarray(k_cur, np.int64)
    k_new = np.where(blew | bar_deficient, 2 * k_cur, k_cur)
    k_new = np.where(other & (rnd >= 1), np.ceil(k_cur * T_new / T_cur), k_new)
    k_new = np.clip(k_new, 1, np.minimum(settings.max_experiments, T_new)).astype(np.int64)
    a_new = np.where(blew, 0.5 * np.asarray(a_cur, float), np.asarray(a_cur, float))
    return T_new, k_new, a_new


#: statuses a worker collects again at once (:func:`collect_ahead`): its own checks failed
AHEAD_STATUSES = tuple(
    s for s in Status if s not in (Status.CERTIFIED, Status.WORKER_LOST, Status.NOT_RUN)
)


def collect_ahead(
    block: DesignBlock,
    k_cur: int,
    a_cur: float,
    settings: DesignSettings,
    design_next: Callable[[np.ndarray, int, int, float], DesignBlock],
) -> None:
    """Collect and design the next round of ``block``'s subsystems that failed, at once.

    Algorithm 1 collects every subsystem that failed its own checks (:data:`AHEAD_STATUSES`)
    again with the plan of :func:`next_collection`; a worker that knows the failure does it in
    the same task. The results go to ``block.ahead`` keyed by the plan; :func:`run_algorithm1`
    takes them where its own plan has the same key, so the numbers are the driver's (same
    data, seeded by subsystem and round; same design). Only while a next round exists.

    ``design_next(rows, T, experiments, excitation_scale)`` collects and designs the given
    rows (positions in ``block``) for round ``block.round + 1``; it may itself look ahead.
    """
    if len(block) == 0:
        return
    rnd = int(block.round[0])
    if rnd + 1 >= max(1, settings.max_rounds):
        return
    rows = np.flatnonzero(~block.ok & np.isin(block.status, [int(s) for s in AHEAD_STATUSES]))
    if rows.size == 0:
        return
    sub = block.take(rows)
    T_new, k_new, a_new = next_collection(
        sub, np.full(rows.size, k_cur), np.full(rows.size, a_cur), rnd, settings
    )
    for key in sorted(
        {(int(t), int(k), float(a)) for t, k, a in zip(T_new, k_new, a_new, strict=True)}
    ):
        sel = rows[(T_new == key[0]) & (k_new == key[1]) & (a_new == key[2])]
        block.ahead.append((key, design_next(sel, *key)))


def first_collection(T0: int, settings: DesignSettings) -> tuple[int, int]:
    """Round 0's ``(T, experiments)``: ``max(data.T, T_min)`` samples in pairs of <= data.T."""
    T = max(int(T0), int(settings.T_min))
    return T, min(-(-T // max(int(T0), 1)), settings.max_experiments)


def run_algorithm1(
    n_subsystems: int,
    collect_and_design: Callable[..., DesignBlock],
    compose: Callable[[DesignBlock], NetworkCertificate],
    T0: int,
    settings: DesignSettings,
    *,
    log: Callable[[str], None] | None = None,
) -> tuple[DesignBlock, NetworkCertificate, list[RoundReport]]:
    """Drive Algorithm 1's rounds.

    Parameters
    ----------
    n_subsystems : int
    collect_and_design : callable ``(indices, round, T[, plan]) -> DesignBlock``
        Collects new data for the given subsystems and designs them (possibly in parallel);
        ``plan`` (a :class:`CollectionPlan`, passed only when it differs from the default)
        says how many experiment pairs to stack and how to scale the excitation.
    compose : callable ``(block) -> NetworkCertificate``
        Theorem 3 on the full block.
    T0 : int
        Samples in round 0 (``data.T``). Where ``settings.T_min`` is larger, round 0 takes
        ``T_min`` samples from ``ceil(T_min / T0)`` experiment pairs, so no experiment is
        longer than the configured horizon.
    settings : DesignSettings
    log : callable, optional
        Receives one line per round (and the first cause when the network is not certified).

    Notes
    -----
    A subsystem collected again always gets a new excitation; what else changes depends on
    why it failed (the re-collection adapts to what went wrong):

    - data that blew up (``data_invalid``, ``data_unbounded``): the excitation and initial
      box are halved and the horizon of each experiment is halved (twice the experiment
      pairs, same ``T``);
    - zero-input data that stay rank-deficient (``bar Delta_i``, e.g. an invariant set): twice
      the experiment pairs from new initial states, same ``T`` (a longer ``T`` cannot help);
    - excited data not rich, or ``precision_limited``: ``T`` grows by ``T_growth``;
    - any other failure (SDP, gains, verification, small gain): from the second repetition
      on ``T`` grows together with the experiment pairs, so each experiment's horizon stays
      the same (an open-loop-unstable plant does not escape over a longer record).

    Returns
    -------
    (DesignBlock, NetworkCertificate, list of RoundReport)
    """
    reports: list[RoundReport] = []
    block: DesignBlock | None = None
    todo = np.arange(n_subsystems, dtype=np.int64)
    T_start, k0 = first_collection(T0, settings)
    T_next = np.full(n_subsystems, T_start, np.int64)
    k_next = np.full(n_subsystems, k0, np.int64)
    a_next = np.ones(n_subsystems)
    cert = None
    # designs of round r made ahead by the workers (collect_ahead): (r, key, block)
    pending: list[tuple[int, tuple, DesignBlock]] = []
    for rnd in range(max(1, settings.max_rounds)):
        t0 = time.perf_counter()
        # one call per distinct (T, plan) (a round may mix new excitations and longer horizons)
        keys = sorted({(int(T_next[i]), int(k_next[i]), float(a_next[i])) for i in todo})
        ahead, pending = [p for p in pending if p[0] == rnd], []
        for T, k, a in keys:
            sel = todo[(T_next[todo] == T) & (k_next[todo] == k) & (a_next[todo] == a)]
            for _, key, done in ahead:  # the same plan, designed already: take it
                if key != (T, k, a) or block is None:
                    continue
                hit = np.isin(done.index, sel)
                if hit.any():
                    block.update(done.index[hit], done.take(np.flatnonzero(hit)))
                    sel = sel[~np.isin(sel, done.index[hit])]
                pending += [(rnd + 1, key2, b2) for key2, b2 in done.ahead]
            if sel.size == 0:
                continue
            if k == 1 and a == 1.0:
                new = collect_and_design(sel, rnd, int(T))
            else:
                new = collect_and_design(sel, rnd, int(T), CollectionPlan(k, a))
            pending += [(rnd + 1, key2, b2) for key2, b2 in new.ahead]
            new.ahead = []
            if block is None:
                block = new
            else:
                block.update(sel, new)
        assert block is not None
        cert = compose(block)
        ok = block.ok
        Ts = sorted({k[0] for k in keys})
        T_label = int(Ts[0]) if len(Ts) == 1 else [int(t) for t in Ts]
        counts, first = _round_failures(block, todo)
        report = RoundReport(
            rnd,
            int(todo.size),
            int(ok[todo].sum()),
            T_label,
            cert.to_dict(),
            time.perf_counter() - t0,
            failures=counts,
            first=first,
        )
        reports.append(report)
        if log:
            log(
                f"round {rnd}: designed {todo.size} subsystem(s) with T={T_label}, "
                f"{int(ok.sum())}/{n_subsystems} verified, composition "
                f"{'holds' if cert.certified else 'fails'}"
                + (f" (kappa={cert.kappa:.4g})" if cert.certified else f": {cert.message}")
                + (f"; failures {counts}" if counts else "")
            )
        if cert.certified:
            break
        failed = np.flatnonzero(~ok)
        if failed.size == 0:
            if not settings.recollect_binding:  # all verified, small gain fails: no re-collection
                break
            failed = np.flatnonzero(cert.Xi >= 0)
        todo = failed.astype(np.int64)
        if todo.size == 0 or rnd == max(1, settings.max_rounds) - 1:
            break
        T_new, k_new, a_new = next_collection(
            block.take(todo), k_next[todo], a_next[todo], rnd, settings
        )
        T_next[todo], k_next[todo], a_next[todo] = T_new, k_new, a_new
        report.plan = {
            "T": sorted({int(t) for t in T_new}),
            "experiments": sorted({int(k) for k in k_new}),
            "excitation_scale": sorted({float(a) for a in a_next[todo]}),
        }
    assert block is not None and cert is not None
    if log and not cert.certified:
        log(design_summary(block, reports)["line"])
    return block, cert, reports


def _extreme(values: np.ndarray, fn) -> float:
    v = values[np.isfinite(values)]
    return float(fn(v)) if v.size else float("nan")


def design_summary(block: DesignBlock, reports: list[RoundReport]) -> dict:
    """Network extremes of the design and Algorithm 1's failure history (for metrics.json).

    Returns
    -------
    dict
        ``max_abs_K``, ``max_abs_K1``, ``fastest_mode`` (max over the verified subsystems),
        ``euler_margin`` (min), ``failures_by_round`` (per round, counts by status),
        ``first_cause`` (the first round with failures: its most frequent status, a message
        and the hint) and ``line`` (one sentence naming it).
    """
    ok = block.ok
    sc = block.scalars
    out = {
        "max_abs_K": _extreme(sc["max_abs_K"][ok], np.max),
        "max_abs_K1": _extreme(sc["max_abs_K1"][ok], np.max),
        "fastest_mode": _extreme(sc["fastest_mode"][ok], np.max),
        "euler_margin": _extreme(sc["euler_margin"][ok], np.min),
        "failures_by_round": [dict(r.failures) for r in reports],
        "first_cause": None,
    }
    first = next((r for r in reports if r.failures), None)
    if first is None:
        out["line"] = f"all {len(block)} subsystem(s) verified in round 0"
        return out
    label = max(first.failures, key=lambda k: first.failures[k])
    st = next(s for s in Status if s.label == label)
    msg = first.first[label]["message"]
    out["first_cause"] = {
        "round": first.round,
        "status": label,
        "count": first.failures[label],
        "subsystem": first.first[label]["subsystem"],
        "message": msg,
        "hint": HINTS.get(st, ""),
    }
    final = reports[-1].failures
    n_bad = int((~ok).sum())
    out["line"] = (
        (
            f"{n_bad}/{len(block)} subsystem(s) not verified after {len(reports)} round(s) "
            f"(last round: {final}); "
            if n_bad
            else ""
        )
        + f"first cause (round {first.round}): {label} x{first.failures[label]}, e.g. "
        f"subsystem {first.first[label]['subsystem']}: {msg}"
        + ("" if HINTS.get(st, "") in msg else f"; hint: {HINTS.get(st, '')}")
    )
    return out
