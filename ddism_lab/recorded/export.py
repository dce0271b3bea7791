"""Export: the data a run collected, in the recorded-data format (``<run>/data.parquet``).

Each worker writes its shard's full records (all ``T + margins`` samples, so the derivative
estimators see the same samples again) to ``<run>/data.parts/``; after the design the driver
keeps, per subsystem, the round its final design used, and writes one table sorted by
subsystem. With exact derivative samples the table carries them (``dx``, plus ``dx_lo`` for
extended precision), so designing from the file with the same settings gives the same design
bit for bit.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ddism_lab.recorded.schema import (
    EXPERIMENTS,
    FORMAT_VERSION,
    dx_cols,
    input_cols,
    lo_cols,
    state_cols,
    w_cols,
)
from ddism_lab.recorded.shard import sender_width
from ddism_lab.recorded.source import METADATA_KEY

if TYPE_CHECKING:
    from ddism_lab.data import Dataset
    from ddism_lab.design.algorithm import DesignBlock

__all__ = ["export_shard", "merge_export", "PARTS"]

PARTS = "data.parts"


def export_shard(ds: Dataset, record: dict, task: dict) -> Path:
    """Write one shard's records (from :func:`~ddism_lab.data.collect_trajectories`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    settings = task["data"]
    X, Xb, U, W, Wb = (record[k] for k in ("X", "Xbar", "U", "W", "Wbar"))
    S, n, K = X.shape
    m = U.shape[1]
    qi = sender_width(np.asarray(task["D"]), n)
    q = int(qi.max(initial=0))
    t = np.arange(K) * settings.tau
    # rows: subsystem-major, excited then zero_input, time increasing
    sub = np.repeat(ds.index, 2 * K)
    exp = np.tile(np.repeat(np.array(EXPERIMENTS, dtype=object), K), S)
    cols = {
        "subsystem": pa.array(sub, pa.int64()),
        "experiment": pa.array(exp, pa.string()),
        "t": pa.array(np.tile(t, 2 * S)),
        "round": pa.array(np.full(2 * S * K, int(task["round"])), pa.int64()),
    }

    def stack(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # (S, c, K) x2 -> (S*2*K, c)
        return np.concatenate([a, b], axis=2).transpose(0, 2, 1).reshape(2 * S * K, -1)

    for name, col in zip(state_cols(n), stack(X, Xb).T, strict=True):
        cols[name] = pa.array(col)
    for name, col in zip(input_cols(m), stack(U, np.zeros_like(U)).T, strict=True):
        cols[name] = pa.array(col)
    Wm = stack(W[:, :q], Wb[:, :q]) if q else np.zeros((2 * S * K, 0))
    Wm = Wm.copy()
    Wm[np.arange(q)[None, :] >= np.repeat(qi, 2 * K)[:, None]] = np.nan  # beyond own senders
    for name, col in zip(w_cols(q), Wm.T, strict=True):
        cols[name] = pa.array(col)
    if settings.derivative == "exact":  # the derivative samples (no margins then)
        hi = stack(ds.Xdot.astype(np.float64), ds.Xdotbar.astype(np.float64))
        for name, col in zip(dx_cols(n), hi.T, strict=True):
            cols[name] = pa.array(col)
        if ds.Xdot.dtype != np.float64:
            lo = stack(
                (ds.Xdot - ds.Xdot.astype(np.float64).astype(ds.Xdot.dtype)).astype(np.float64),
                (ds.Xdotbar - ds.Xdotbar.astype(np.float64).astype(ds.Xdot.dtype)).astype(
                    np.float64
                ),
            )
            for name, col in zip(lo_cols(n), lo.T, strict=True):
                cols[name] = pa.array(col)
    folder = Path(settings.export)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"r{int(task['round']):03d}_i{int(ds.index[0]):010d}_T{K}.parquet"
    tmp = path.with_suffix(".tmp")
    pq.write_table(pa.table(cols), tmp)
    tmp.replace(path)
    return path


def merge_export(parts: Path, block: DesignBlock, out: Path, meta: dict) -> Path:
    """Keep each subsystem's final round from the parts; write ``out``; remove the parts."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    files = sorted(Path(parts).glob("*.parquet"))
    final = np.full(int(block.index.max(initial=-1)) + 1, -1, np.int64)
    final[block.index] = block.round
    tables = []
    for f in files:
        tab = pq.read_table(f)
        sub = tab["subsystem"].to_numpy()
        keep = final[sub] == tab["round"].to_numpy()
        if keep.any():
            tables.append(tab.filter(pa.array(keep)))
    if not tables:  # every final shard lost: nothing to export
        shutil.rmtree(parts, ignore_errors=True)
        return out
    tab = pa.concat_tables(tables, promote_options="default")
    idx = pc.sort_indices(tab, sort_keys=[("subsystem", "ascending")])  # stable
    tab = tab.take(idx)
    meta = {"format": FORMAT_VERSION, **meta}
    tab = tab.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})
    tmp = out.with_suffix(".tmp")
    pq.write_table(tab, tmp, row_group_size=max(1024, 256 * tab.num_rows // max(1, len(final))))
    tmp.replace(out)
    shutil.rmtree(parts, ignore_errors=True)
    return out
