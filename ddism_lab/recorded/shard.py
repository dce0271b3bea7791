"""Worker side: a shard's recorded rows -> the same :class:`~ddism_lab.data.Dataset` the
collector builds, a status for every subsystem whose data cannot be used, and the design.

The checks (each a per-subsystem status naming the subsystem and the fix, never an
exception): rows and both experiments present; time stamps increasing and, for the
derivative estimators, spaced ``data.tau``; no NaN/inf; ``u = 0`` in ``zero_input``; both
experiments from the same initial state (Lemma 1, ``data.x0_tol``); enough samples for
``T >= z_i + m_i`` after the estimator's margins; ``w`` as wide as the subsystem's senders.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ddism_lab.data import CollectionSettings, Dataset, estimate_derivative
from ddism_lab.design.status import Status
from ddism_lab.recorded.schema import (
    SPACING_RTOL,
    dx_cols,
    input_cols,
    lo_cols,
    state_cols,
)

if TYPE_CHECKING:
    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.dictionary import Dictionary
    from ddism_lab.plant import Plant

__all__ = ["ShardData", "load_shard", "design_recorded_shard", "sender_width"]


def sender_width(D: np.ndarray, n: int) -> np.ndarray:
    """Width ``q_i`` of each subsystem's internal input: ``n`` times its last nonzero block.

    ``D`` is (S, n, p), zero-padded per shard; the result is (S,) int.

    >>> D = np.zeros((2, 2, 4)); D[0, :, :2] = np.eye(2)
    >>> sender_width(D, 2).tolist()
    [2, 0]
    """
    S, _, p = D.shape
    if p == 0:
        return np.zeros(S, np.int64)
    used = np.any(D != 0, axis=1)  # (S, p)
    last = np.where(used.any(axis=1), p - 1 - np.argmax(used[:, ::-1], axis=1), -1)
    return (n * ((last + n) // n)).astype(np.int64)


@dataclass
class ShardData:
    """What a shard's rows gave: datasets grouped by ``(T, round)`` and the rejected rows."""

    groups: list[tuple[np.ndarray, int, Dataset]]  # (shard rows, round, dataset)
    bad: dict[int, tuple[int, str, int, int]]  # shard row -> (status, message, T, round)


def _fmt_t(t: float) -> str:
    return f"{t:.6g}"


def load_shard(
    path: str,
    index: np.ndarray,
    D: np.ndarray,
    D_norm: np.ndarray,
    gamma_bound: float,
    settings: CollectionSettings,
    n: int,
    m: int,
    z: int,
) -> ShardData:
    """Read and check the recorded rows of one shard (see the module docstring)."""
    import pyarrow.parquet as pq

    index = np.asarray(index, np.int64)
    S = index.size
    tab = pq.read_table(path, filters=[("subsystem", "in", index.tolist())])
    names = tab.column_names
    q_file = sum(1 for c in names if c.startswith("w") and c[1:].isdigit())
    has_dx = all(c in names for c in dx_cols(n))
    has_lo = has_dx and all(c in names for c in lo_cols(n)) and settings.precision != "float64"
    exact = settings.derivative == "exact"

    def arr(cols: list[str]) -> np.ndarray:
        if not cols:
            return np.zeros((tab.num_rows, 0))
        return np.column_stack([tab[c].to_numpy(zero_copy_only=False) for c in cols]).astype(float)

    sub = tab["subsystem"].to_numpy()
    zero = np.asarray(tab["experiment"].to_pylist()) == "zero_input"
    t = tab["t"].to_numpy(zero_copy_only=False).astype(float)
    rnd = tab["round"].to_numpy(zero_copy_only=False)
    Xr = arr(state_cols(n))
    Ur = arr(input_cols(m))
    Ur[zero] = np.nan_to_num(Ur[zero], nan=0.0)  # empty inputs of the zero-input run are 0
    Wr = arr([f"w{k}" for k in range(1, q_file + 1)])
    DXr = arr(dx_cols(n)) if (has_dx and exact) else None
    LOr = arr(lo_cols(n)) if (has_lo and exact) else None
    order = np.argsort(sub, kind="stable")  # the canonical table is sorted; keep it safe
    starts = np.searchsorted(sub[order], index, "left")
    stops = np.searchsorted(sub[order], index, "right")
    lead, tail = settings.margins
    tau = settings.tau
    qi = sender_width(D, n)
    need = z + m
    good: dict[tuple[int, int], list] = {}
    bad: dict[int, tuple[int, str, int, int]] = {}
    rnd_i = 0

    def reject(r: int, msg: str, st: Status = Status.DATA_INVALID, T: int = 0) -> None:
        bad[r] = (int(st), f"subsystem {index[r]}: {msg}", T, rnd_i)

    clean = _clean_rows(
        order, starts, stops, zero, t, Xr, Ur, Wr, DXr, qi, settings, need, lead + tail
    )
    for r in range(S):
        rows = order[starts[r] : stops[r]]
        rnd_i = int(rnd[rows].max()) if rows.size else 0
        if r in clean:  # the vectorised checks passed
            e_rows, z_rows = clean[r]
            good.setdefault((e_rows.size, rnd_i), []).append((r, e_rows, z_rows))
            continue
        if rows.size == 0:
            reject(
                r,
                "no rows in the recorded data; record both experiments (excited, "
                "zero_input) from one initial state",
            )
            continue
        e_rows, z_rows = rows[~zero[rows]], rows[zero[rows]]
        missing = [
            name for name, rr in (("excited", e_rows), ("zero_input", z_rows)) if not rr.size
        ]
        if missing:
            reject(
                r,
                f"experiment {missing[0]} missing; record it "
                f"({'u = 0, ' if missing[0] == 'zero_input' else ''}from the other "
                f"experiment's initial state)",
            )
            continue
        K = min(e_rows.size, z_rows.size)
        e_rows, z_rows = e_rows[:K], z_rows[:K]
        T = K - lead - tail
        problem = None
        for name, rr in (("excited", e_rows), ("zero_input", z_rows)):
            tt = t[rr]
            d = np.diff(tt)
            if not np.all(np.isfinite(tt)):
                problem = f"{name}: time stamp NaN/inf; every sample needs a finite t"
            elif np.any(d <= 0):
                k = int(np.argmax(d <= 0))
                problem = (
                    f"{name}: time stamps not increasing at sample {k + 1} (t={_fmt_t(tt[k])}"
                    f" then {_fmt_t(tt[k + 1])}); sort the rows by t and drop duplicates"
                )
            elif not exact and d.size and np.any(np.abs(d - tau) > SPACING_RTOL * tau):
                problem = (
                    f"{name}: samples spaced {_fmt_t(d.min())}..{_fmt_t(d.max())} s but "
                    f"data.tau={tau:g}; the derivative estimators need a uniform grid: "
                    f"resample, or record dx1..dx{n} and use data.derivative=exact"
                )
            if problem:
                break
            for label, a in (("x", Xr), ("u", Ur), ("w", Wr[:, : qi[r]]), ("dx", DXr)):
                if a is None:
                    continue
                block = a[rr]
                if not np.all(np.isfinite(block)):
                    k, c = np.argwhere(~np.isfinite(block))[0]
                    problem = (
                        f"{name}: NaN/inf in {label}{c + 1} at t={_fmt_t(t[rr][k])}; repair "
                        f"or drop that sample (every sample needs finite x, u, w"
                        f"{', dx' if DXr is not None else ''})"
                    )
                    break
            if problem:
                break
        if problem:
            reject(r, problem, T=max(T, 0))
            continue
        if Wr.shape[1] > qi[r] and np.any(
            np.isfinite(Wr[rows][:, qi[r] :]) & (Wr[rows][:, qi[r] :] != 0)
        ):
            wide = int(np.max(np.flatnonzero(np.isfinite(Wr[rows]).any(axis=0)))) + 1
            reject(
                r,
                f"w has {wide} columns but the topology gives it {qi[r] // n} sender(s) "
                f"x n={n} = {qi[r]} internal inputs: write w1..w{qi[r]} (the senders' "
                f"states in increasing sender index); or check topology",
            )
            continue
        if Wr.shape[1] < qi[r]:
            reject(
                r,
                f"w has {Wr.shape[1]} columns but the topology gives it {qi[r] // n} "
                f"sender(s) x n={n} = {qi[r]} internal inputs: write w1..w{qi[r]}",
            )
            continue
        u0 = np.abs(Ur[z_rows]).max(initial=0.0)
        if u0 > 0:
            reject(
                r,
                f"zero_input has |u| up to {u0:.3g}; Lemma 1 needs bar U = 0: record it "
                f"with the input switched off",
            )
            continue
        x0, xb0 = Xr[e_rows[0]], Xr[z_rows[0]]
        gap = float(np.abs(x0 - xb0).max())
        tol = settings.x0_tol * (1.0 + float(np.abs(x0).max()))
        if gap > tol:
            reject(
                r,
                f"the experiments start from different states (|x(t0) - bar x(t0)|_inf = "
                f"{gap:.3g} > data.x0_tol (1 + |x(t0)|) = {tol:.3g}); Lemma 1 needs one "
                f"initial state: re-record from the same x(t0), or raise data.x0_tol to "
                f"the measurement noise",
            )
            continue
        if T < need:
            margin = f" after the estimator's margins {lead}+{tail}" if lead + tail else ""
            reject(
                r,
                f"{K} samples per experiment leave T={T}{margin}, but Lemma 1 needs "
                f"T >= z_i + m_i = {need}: record at least {need + lead + tail} samples",
                Status.DATA_NOT_RICH,
                max(T, 0),
            )
            continue
        good.setdefault((K, rnd_i), []).append((r, e_rows, z_rows))
    groups = []
    p = D.shape[2]
    for (K, round_), members in sorted(good.items()):
        rows = np.array([r for r, _, _ in members], np.int64)
        G = rows.size
        E = np.stack([e for _, e, _ in members])  # (G, K) row numbers of the table
        Z = np.stack([zr for _, _, zr in members])
        X = np.ascontiguousarray(Xr[E].transpose(0, 2, 1))
        Xb = np.ascontiguousarray(Xr[Z].transpose(0, 2, 1))
        U = np.ascontiguousarray(Ur[E].transpose(0, 2, 1))
        W = np.zeros((G, p, K))
        Wb = np.zeros((G, p, K))
        qq = min(p, Wr.shape[1])
        if qq:
            own = (np.arange(qq)[None, :] < qi[rows][:, None])[:, :, None]  # (G, qq, 1)
            W[:, :qq] = np.where(own, Wr[E][:, :, :qq].transpose(0, 2, 1), 0.0)
            Wb[:, :qq] = np.where(own, Wr[Z][:, :, :qq].transpose(0, 2, 1), 0.0)
        win = slice(lead, lead + K - lead - tail)
        if exact:
            dt = np.longdouble if LOr is not None else np.float64
            Xd = np.ascontiguousarray(DXr[E].transpose(0, 2, 1)).astype(dt)
            Xdb = np.ascontiguousarray(DXr[Z].transpose(0, 2, 1)).astype(dt)
            if LOr is not None:
                Xd += LOr[E].transpose(0, 2, 1).astype(dt)
                Xdb += LOr[Z].transpose(0, 2, 1).astype(dt)
            Xd, Xdb = Xd[:, :, win], Xdb[:, :, win]
        else:
            Xd = estimate_derivative(X, settings)[:, :, win]
            Xdb = estimate_derivative(Xb, settings)[:, :, win]
        ds = Dataset(
            U=U[:, :, win],
            X=X[:, :, win],
            Xdot=Xd,
            W=W[:, :, win],
            Xbar=Xb[:, :, win],
            Xdotbar=Xdb,
            Wbar=Wb[:, :, win],
            D=np.asarray(D, float)[rows],
            D_norm=np.asarray(D_norm, float).reshape(S)[rows],
            gamma_bound=np.full(G, float(gamma_bound)),
            index=index[rows],
        )
        groups.append((rows, round_, ds))
    return ShardData(groups, bad)


def _clean_rows(order, starts, stops, zero, t, Xr, Ur, Wr, DXr, qi, settings, need, margins):
    """Subsystems whose rows pass every check, vectorised: ``{shard row: (e_rows, z_rows)}``.

    Only the common case is handled here (excited rows before zero-input rows, equal lengths);
    every other subsystem goes through the per-subsystem checks, which name the problem.
    """
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    S = starts.size
    count = stops - starts
    if not count.any():
        return out
    zs = zero[order]
    r_of = np.repeat(np.arange(S), count)
    nz = np.bincount(r_of, weights=zs, minlength=S).astype(np.int64)
    ne = count - nz
    # excited first: the zero-input rows of a block are its last nz rows
    pos = np.arange(order.size) - np.repeat(starts, count)
    first_ok = np.ones(S, bool)
    np.logical_and.at(first_ok, r_of, zs == (pos >= ne[r_of]))
    cand = np.flatnonzero(first_ok & (ne == nz) & (ne > 0))
    exact = settings.derivative == "exact"
    tau = settings.tau
    for K in np.unique(ne[cand]):
        rs = cand[ne[cand] == K]
        ar = np.arange(K)
        E = order[starts[rs][:, None] + ar]
        Z = order[starts[rs][:, None] + K + ar]
        ok = np.full(rs.size, K - margins >= need)
        for I in (E, Z):
            tt = t[I]
            d = np.diff(tt, axis=1)
            ok &= np.isfinite(tt).all(1) & (d > 0).all(1)
            if not exact:
                ok &= (np.abs(d - tau) <= SPACING_RTOL * tau).all(1)
            ok &= np.isfinite(Xr[I]).all((1, 2)) & np.isfinite(Ur[I]).all((1, 2))
            if DXr is not None:
                ok &= np.isfinite(DXr[I]).all((1, 2))
            if Wr.shape[1]:
                own = np.arange(Wr.shape[1])[None, None, :] < qi[rs][:, None, None]
                w = Wr[I]
                ok &= (np.isfinite(w) | ~own).all((1, 2))
                ok &= ~((np.isfinite(w) & (w != 0)) & ~own).any((1, 2))
        ok &= qi[rs] <= Wr.shape[1]
        ok &= (Ur[Z] == 0).all((1, 2))
        x0, xb0 = Xr[E[:, 0]], Xr[Z[:, 0]]
        ok &= np.abs(x0 - xb0).max(1) <= settings.x0_tol * (1.0 + np.abs(x0).max(1))
        for j in np.flatnonzero(ok):
            out[int(rs[j])] = (E[j], Z[j])
    return out


def design_recorded_shard(task: dict, plant: Plant, dictionary: Dictionary) -> DesignBlock:
    """:func:`ddism_lab.pipeline.design_shard_task` for ``data.source=recorded``.

    Loads the shard's recorded rows instead of collecting, designs every usable group with
    :func:`~ddism_lab.design.algorithm.design_dataset` (the unchanged design path) and returns
    one :class:`~ddism_lab.design.algorithm.DesignBlock` in shard order; rejected subsystems
    carry their status and message.
    """
    from ddism_lab.design.algorithm import DesignBlock, design_dataset

    settings: CollectionSettings = task["data"]
    index = np.asarray(task["index"], np.int64)
    n, m, z = plant.n_states, plant.n_inputs, dictionary.n_features
    t0 = time.perf_counter()
    sd = load_shard(
        str(settings.path),
        index,
        task["D"],
        task["D_norm"],
        plant.spec.gamma_bound,
        settings,
        n,
        m,
        z,
    )
    t_load = time.perf_counter() - t0
    block = DesignBlock.empty(index, n, m, z)
    block.scalars["kappa"][:] = task["kappa"]
    block.scalars["mu"][:] = task["mu"]
    block.scalars["rho"][:] = np.asarray(task["D_norm"], float) ** 2 / np.asarray(task["mu"])
    held = 0
    for rows, round_, ds in sd.groups:
        b = design_dataset(
            ds,
            dictionary,
            np.asarray(task["kappa"])[rows],
            np.asarray(task["mu"])[rows],
            task["design"],
            round_=round_,
            t_data=t_load * rows.size / max(index.size, 1),
        )
        block.update(rows, b)
        held += ds.nbytes()
    for r, (st, msg, T, round_) in sd.bad.items():
        block.status[r] = st
        block.messages[r] = msg
        block.T[r] = T
        block.round[r] = round_
    block.scalars["held_bytes"] = np.full(len(block), (held + block.nbytes()) / max(len(block), 1))
    return block
