"""What the recorders share: chunks binned in time, the design table and summary as columns.

Input normalisation only, no recorder-specific code: :class:`BinBuffer` (chunks regrouped by
time bins), :func:`concat_chunks`, :func:`design_columns`, :func:`edge_arrays`,
:func:`summary_scalars`, :func:`config_json` and :func:`time_ns`. The recorders import these
from here and :mod:`ddism_lab.recorders.factory` imports the recorders, so no module imports
back the one that imports it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.recorders.base import SimChunk
from ddism_lab.util import to_plain as _plain

__all__ = [
    "BinBuffer",
    "concat_chunks",
    "config_json",
    "design_columns",
    "edge_arrays",
    "json_default",
    "summary_scalars",
    "time_ns",
]



def time_ns(t: np.ndarray) -> np.ndarray:
    """Simulation times in seconds -> int64 nanoseconds (rounded, the files' time base)."""
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def design_columns(table: Any) -> dict[str, np.ndarray]:
    """The 1-D columns of a design table (pyarrow Table, pandas DataFrame or dict) as arrays.

    List-valued columns (``K``, ``P``, ...) are skipped; ``i`` defaults to ``0..rows-1``.

    Parameters
    ----------
    table : pyarrow.Table, pandas.DataFrame or mapping of str -> array-like

    Returns
    -------
    dict of str -> ndarray
    """
    cols: dict[str, np.ndarray] = {}
    if table is None:
        return cols
    try:
        import pyarrow as pa

        if isinstance(table, pa.RecordBatch):
            table = pa.Table.from_batches([table])
        if isinstance(table, pa.Table):
            for name in table.column_names:
                col = table.column(name)
                if pa.types.is_nested(col.type) or pa.types.is_fixed_size_list(col.type):
                    continue
                cols[name] = col.to_numpy(zero_copy_only=False)
            return _with_index(cols, table.num_rows)
    except ImportError:  # pragma: no cover
        pass
    if hasattr(table, "columns") and hasattr(table, "to_numpy"):  # pandas
        for name in table.columns:
            arr = table[name].to_numpy()
            if arr.dtype == object and len(arr) and isinstance(arr[0], list | tuple | np.ndarray):
                continue  # list-valued (K, P, ...)
            cols[str(name)] = arr
        return _with_index(cols, len(table))
    n = 0
    for name, v in dict(table).items():
        arr = np.asarray(v)
        if arr.ndim == 1:
            cols[str(name)] = arr
            n = len(arr)
    return _with_index(cols, n)


def _with_index(cols: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    if "i" not in cols:
        cols["i"] = np.arange(n, dtype=np.int64)
    return cols


def edge_arrays(summary: Mapping | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``network_summary["edges"]`` as (receiver, sender, weight) int/int/float arrays, or None.

    Accepts a (receiver, sender, weight) tuple of arrays, an (E, 3) array or an (E, 2) array
    (unit weights).
    """
    if not summary:
        return None
    edges = summary.get("edges")
    if edges is None:
        return None
    if isinstance(edges, tuple | list) and len(edges) in (2, 3) and np.ndim(edges[0]) == 1:
        rec = np.asarray(edges[0], dtype=np.int64)
        snd = np.asarray(edges[1], dtype=np.int64)
        w = np.asarray(edges[2], dtype=float) if len(edges) == 3 else np.ones(len(rec))
    else:
        arr = np.asarray(edges)
        if arr.ndim != 2 or arr.shape[1] not in (2, 3):
            raise ValueError(
                "network_summary['edges'] must be (receiver, sender, weight) arrays "
                f"or an (E, 2|3) array, got shape {arr.shape}"
            )
        rec, snd = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
        w = arr[:, 2].astype(float) if arr.shape[1] == 3 else np.ones(len(rec))
    if not (len(rec) == len(snd) == len(w)):
        raise ValueError("network_summary['edges']: receiver, sender, weight lengths differ")
    return rec, snd, w


def summary_scalars(summary: Mapping | None) -> dict[str, Any]:
    """The JSON-able scalar entries of a network summary (``edges`` and arrays left out)."""
    out: dict[str, Any] = {}
    for k, v in dict(summary or {}).items():
        if k == "edges":
            continue
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        if v is None or isinstance(v, str | bool | int | float):
            out[str(k)] = v
    return out


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for numpy values and paths."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def config_json(config: Any) -> str:
    """The composed config as strict JSON (non-finite numbers as ``null``; ``{}`` when absent)."""
    from ddism_lab.recorders.mcap_encoding import strict_json

    return strict_json(_plain(config) or {}, sort_keys=True)


@dataclass
class _Pending:
    index: np.ndarray
    parts: list[SimChunk] = field(default_factory=list)


class BinBuffer:
    """Regroup a scenario's chunk stream into blocks of whole simulated-time bins.

    ``push`` keeps only steps with ``step % decimate == 0``, copies what it keeps (the caller's
    arrays are never referenced afterwards, nor modified) and returns the bins that are complete
    (a bin ``[k w, (k+1) w)`` is complete once a later sample arrived), one :class:`SimChunk`
    per bin. ``drain`` returns what is left.

    Parameters
    ----------
    width : float
        Bin width in simulated seconds (``<= 0``: no binning, every push is returned at once).
    decimate : int
        Keep every ``decimate``-th integration step.
    """

    def __init__(self, width: float, decimate: int = 1) -> None:
        self.width = float(width)
        self.decimate = int(decimate)
        self._pending: dict[str, _Pending] = {}

    def push(self, chunk: SimChunk) -> list[SimChunk]:
        """Add a chunk; return the completed bins (possibly of a previous index set)."""
        chunk = self._keep(chunk)
        out: list[SimChunk] = []
        if chunk is None:
            return out
        pend = self._pending.get(chunk.scenario)
        if pend is not None and not np.array_equal(pend.index, chunk.index):
            out.extend(self._split(concat_chunks(pend.parts), final=True))
            pend = None
        if pend is None:
            pend = self._pending[chunk.scenario] = _Pending(np.array(chunk.index, copy=True))
        pend.parts.append(chunk)
        if self.width <= 0:
            out.append(concat_chunks(pend.parts))
            pend.parts = []
            return out
        # Cheap test first: does the new chunk reach a later bin than the first pending sample?
        first_bin = _bins(pend.parts[0].t[:1], self.width)[0]
        last_bin = _bins(chunk.t[-1:], self.width)[0]
        if last_bin == first_bin:
            return out
        merged = concat_chunks(pend.parts)
        done = self._split(merged, final=False)
        out.extend(done)
        n_done = sum(len(c) for c in done)
        pend.parts = [_slice(merged, slice(n_done, None))] if n_done < len(merged) else []
        return out

    def drain(self) -> list[SimChunk]:
        """Return every pending sample (all scenarios), bin by bin."""
        out: list[SimChunk] = []
        for pend in self._pending.values():
            if pend.parts:
                out.extend(self._split(concat_chunks(pend.parts), final=True))
        self._pending.clear()
        return out

    def _keep(self, chunk: SimChunk) -> SimChunk | None:
        if len(chunk) == 0:
            return None
        if self.decimate > 1:
            mask = np.asarray(chunk.step) % self.decimate == 0
            if not mask.any():
                return None
            sel: Any = mask
        else:
            sel = slice(None)
        return SimChunk(
            scenario=str(chunk.scenario),
            t=np.array(np.asarray(chunk.t, dtype=np.float64)[sel], copy=True),
            step=np.array(np.asarray(chunk.step, dtype=np.int64)[sel], copy=True),
            index=np.array(chunk.index, dtype=np.int64, copy=True),
            x=np.array(np.asarray(chunk.x, dtype=np.float64)[sel], copy=True),
            sigma=np.array(np.asarray(chunk.sigma, dtype=np.float64)[sel], copy=True),
            u=np.array(np.asarray(chunk.u, dtype=np.float64)[sel], copy=True),
            aggregates={
                str(k): np.array(np.asarray(v, dtype=np.float64)[sel], copy=True)
                for k, v in chunk.aggregates.items()
            },
        )

    def _split(self, c: SimChunk, *, final: bool) -> list[SimChunk]:
        b = _bins(c.t, self.width)
        cuts = np.flatnonzero(np.diff(b)) + 1
        edges = [0, *cuts.tolist()] + ([len(c)] if final else [])
        return [_slice(c, slice(a, z)) for a, z in zip(edges[:-1], edges[1:], strict=True)]


def _bins(t: np.ndarray, width: float) -> np.ndarray:
    if width <= 0:
        return np.zeros(len(t), dtype=np.int64)
    return np.floor(np.asarray(t) / width + 1e-9).astype(np.int64)


def _slice(c: SimChunk, s: slice) -> SimChunk:
    return SimChunk(
        scenario=c.scenario,
        t=c.t[s],
        step=c.step[s],
        index=c.index,
        x=c.x[s],
        sigma=c.sigma[s],
        u=c.u[s],
        aggregates={k: v[s] for k, v in c.aggregates.items()},
    )


def concat_chunks(parts: list[SimChunk]) -> SimChunk:
    """Concatenate chunks of one scenario and one index set along time."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    keys = list(first.aggregates)
    for p in parts[1:]:
        if list(p.aggregates) != keys:
            raise ValueError(
                f"scenario {first.scenario!r}: aggregates changed between chunks "
                f"({keys} -> {list(p.aggregates)})"
            )
    return SimChunk(
        scenario=first.scenario,
        t=np.concatenate([p.t for p in parts]),
        step=np.concatenate([p.step for p in parts]),
        index=first.index,
        x=np.concatenate([p.x for p in parts]),
        sigma=np.concatenate([p.sigma for p in parts]),
        u=np.concatenate([p.u for p in parts]),
        aggregates={k: np.concatenate([p.aggregates[k] for p in parts]) for k in keys},
    )
