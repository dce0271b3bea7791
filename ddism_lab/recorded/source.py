"""Driver side: read the recorded files once, check them as a whole, write the canonical table.

The canonical table (sorted by subsystem, ``excited`` before ``zero_input``, one round per
subsystem, ``w`` columns present) is what the workers read, each only its shard's rows
(Parquet row groups of about 256 subsystems), so memory per worker does not grow with ``N``.
Problems of one subsystem are left to the workers (a status); what makes the whole file
unusable raises :class:`~ddism_lab.recorded.schema.RecordedDataError` here, in one line.
"""

from __future__ import annotations

import hashlib
import json
import logging
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ddism_lab.recorded.readers import read_file, resolve_paths
from ddism_lab.recorded.schema import (
    EXPERIMENTS,
    FORMAT_VERSION,
    SPACING_RTOL,
    RecordedDataError,
    check_columns,
    dx_cols,
    input_cols,
    lo_cols,
    state_cols,
    w_cols,
)

if TYPE_CHECKING:
    import pandas as pd

    from ddism_lab.network import Network

__all__ = ["RecordedSource", "read_recorded", "open_source", "derive_w", "METADATA_KEY"]

log = logging.getLogger("ddism_lab")
METADATA_KEY = b"ddism_lab"


@dataclass(frozen=True)
class RecordedSource:
    """The canonical table the workers read and what the driver learnt about it."""

    path: Path
    files: tuple[str, ...]
    n_rows: int
    present: np.ndarray  # (N,) bool: the subsystem has rows
    q: int
    has_dx: bool
    derived_w: bool

    def summary(self) -> dict:
        """JSON-able description for ``metrics.json``."""
        return {
            "files": list(self.files),
            "canonical": str(self.path),
            "rows": self.n_rows,
            "subsystems_present": int(self.present.sum()),
            "w": "derived from the senders' states" if self.derived_w else f"w1..w{self.q}",
            "measured_derivatives": self.has_dx,
        }


def read_recorded(
    path: Any, n: int, m: int, *, mcap: Mapping | None = None
) -> tuple[pd.DataFrame, list[str]]:
    """Read ``data.path`` (files in order) into one pandas DataFrame in the format.

    The columns of every file are checked against ``n`` and ``m``; numbers become float64, a
    missing ``round`` becomes 0 and ``_file`` numbers the files (later files win ties).
    """
    import pandas as pd

    frames = []
    files = resolve_paths(path)
    for k, p in enumerate(files):
        tab = read_file(p, mcap=mcap)
        cols = check_columns(tab.column_names, n, m, str(p))
        df = tab.to_pandas()
        num = [c for c in df.columns if c not in ("subsystem", "experiment")]
        df[num] = df[num].apply(pd.to_numeric, errors="coerce").astype(float)
        if not cols.has_round:
            df["round"] = 0.0
        df["_file"] = k
        frames.append(df)
    df = pd.concat(frames, ignore_index=True, sort=False)
    if df["subsystem"].isna().any() or df["experiment"].isna().any():
        raise RecordedDataError(
            f"{files[0] if len(files) == 1 else 'data.path'}: empty subsystem or experiment "
            f"cells; every row needs both"
        )
    sub = pd.to_numeric(df["subsystem"], errors="coerce")
    if sub.isna().any() or not np.all(np.mod(sub.to_numpy(float), 1) == 0):
        raise RecordedDataError("data.path: the subsystem column must hold integer indices")
    df["subsystem"] = sub.astype(np.int64)
    df["experiment"] = df["experiment"].astype(str)
    df["round"] = df["round"].fillna(0).astype(np.int64)
    return df, [str(p) for p in files]


def _spacing(t: np.ndarray, key: np.ndarray) -> np.ndarray:
    """Sample spacings within each run of equal ``key`` (consecutive rows)."""
    same = key[1:] == key[:-1]
    return np.diff(t)[same]


def derive_w(df: pd.DataFrame, network: Network, n: int) -> tuple[pd.DataFrame, int]:
    """``w_i`` from the senders' own rows (network-wide experiments with shared time stamps).

    Returns the DataFrame with ``w1..wq`` columns (``q = n * max in-degree``, or ``n`` for the
    all-to-all operator, the sum of the other subsystems' states); NaN beyond a subsystem's own
    width.
    """
    net = network.interconnection
    N = network.n_subsystems
    xs = state_cols(n)
    if net.kind == "all_to_all":
        q = n
    else:
        q = n * int(np.diff(net.indptr).max(initial=0))
    W = np.full((len(df), q), np.nan)
    for exp in EXPERIMENTS:
        rows = np.flatnonzero(df["experiment"].to_numpy() == exp)
        sub = df["subsystem"].to_numpy()[rows]
        counts = np.bincount(sub, minlength=N)
        K = counts.max(initial=0)
        if rows.size == 0 or not np.all(counts == K):
            raise RecordedDataError(
                f"data.path has no w columns, so w_i must follow from the senders' states, but "
                f"the {exp} experiment does not hold all {N} subsystems with the same number "
                f"of samples; add w1..w{q} columns (README, 'Your own data')"
            )
        order = rows[np.argsort(sub, kind="stable")]
        X = df[xs].to_numpy(float)[order].reshape(N, K, n)
        t = df["t"].to_numpy(float)[order].reshape(N, K)
        if not np.all(t == t[:1]):
            raise RecordedDataError(
                f"data.path has no w columns and the {exp} rows of different subsystems have "
                f"different time stamps; w_i follows from the senders' states only at shared "
                f"time stamps: add w1..w{q} columns"
            )
        Wx = np.full((N, K, q), np.nan)
        if net.kind == "all_to_all":
            Wx[:] = X.sum(axis=0, keepdims=True) - X
        else:
            deg = np.diff(net.indptr)
            for k in range(q // n if n else 0):
                recv = np.flatnonzero(deg > k)
                Wx[recv, :, k * n : (k + 1) * n] = X[net.indices[net.indptr[recv] + k]]
        W[order] = Wx.reshape(N * K, q)
    for c, name in enumerate(w_cols(q)):
        df[name] = W[:, c]
    return df, q


def open_source(settings: Any, network: Network, out: Path | None) -> RecordedSource:
    """Read, check and canonicalise ``data.path`` for the workers.

    Parameters
    ----------
    settings : RunSettings
    network : Network
    out : path or None
        Run folder; the canonical table goes to ``<out>/recorded_input.parquet`` (or a
        temporary folder) unless the input is already canonical.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = settings.data
    n, m = network.n_states, network.plant.n_inputs
    N = network.n_subsystems
    df, files = read_recorded(data.path, n, m, mcap=data.mcap)
    where = files[0] if len(files) == 1 else "data.path"
    bad = sorted(set(df["experiment"].unique()) - set(EXPERIMENTS))
    if bad:
        raise RecordedDataError(
            f"{where}: experiment labels {bad} unknown; use {EXPERIMENTS[0]} and {EXPERIMENTS[1]}"
        )
    sub = df["subsystem"].to_numpy()
    if sub.min() < 0 or sub.max() >= N:
        raise RecordedDataError(
            f"{where}: subsystem indices run {sub.min()}..{sub.max()} but the network has "
            f"N={N} subsystems (topology.n_subsystems): indices must be 0..{N - 1}"
        )
    # per subsystem, the highest (round, file) wins
    key = df["round"].to_numpy() * (len(files) + 1) + df["_file"].to_numpy()
    best = np.full(N, -1, np.int64)
    np.maximum.at(best, sub, key)
    keep = key == best[sub]
    df = df.loc[keep].copy()
    df["_exp"] = (df["experiment"] == EXPERIMENTS[1]).astype(np.int8)
    df = df.sort_values(["subsystem", "_exp"], kind="stable")
    in_order = bool(keep.all() and np.array_equal(df.index.to_numpy(), np.arange(len(df))))
    df = df.reset_index(drop=True)
    has_dx = all(c in df.columns for c in dx_cols(n))
    if data.derivative == "exact" and not has_dx:
        raise RecordedDataError(
            f"{where} has no measured derivatives dx1..dx{n} but data.derivative=exact: set "
            f"data.derivative=forward, central or savgol to estimate them from the states "
            f"(README, 'Your own data')"
        )
    q = sum(1 for c in df.columns if c.startswith("w") and c[1:].isdigit())
    derived = q == 0
    if derived and N > 1:
        df, q = derive_w(df, network, n)
    # units: the sample spacing must match data.tau (checked per subsystem by the workers;
    # here only whether it is wrong everywhere, e.g. milliseconds)
    if data.derivative != "exact":
        groups = df["subsystem"].to_numpy() * 2 + df["_exp"].to_numpy()
        dt = _spacing(df["t"].to_numpy(float), groups)
        dt = dt[np.isfinite(dt) & (dt > 0)]
        if dt.size:
            med = float(np.median(dt))
            if abs(med - data.tau) > SPACING_RTOL * data.tau:
                raise RecordedDataError(
                    f"{where}: samples are spaced {med:.6g} (median) but data.tau={data.tau:g} "
                    f"s: write t in seconds, or set data.tau={med:.6g} if that is the sampling"
                )
    present = np.zeros(N, bool)
    present[df["subsystem"].to_numpy()] = True
    if not present.any():  # pragma: no cover - an empty file fails earlier
        raise RecordedDataError(f"{where}: no rows")
    cols = ["subsystem", "experiment", "t", "round", *state_cols(n), *input_cols(m), *w_cols(q)]
    if has_dx:
        cols += dx_cols(n)
        if all(c in df.columns for c in lo_cols(n)):
            cols += lo_cols(n)
    canon = df[cols]
    log.info(
        "recorded data: %d rows of %d/%d subsystems from %s",
        len(canon),
        int(present.sum()),
        N,
        ", ".join(files),
    )
    single = len(files) == 1 and Path(files[0]).suffix.lower() in (".parquet", ".pq")
    if single and in_order and not derived:  # already canonical: the workers read it directly
        schema = pq.read_schema(files[0])
        want = {c: pa.float64() for c in cols}
        want.update(subsystem=pa.int64(), experiment=pa.string(), round=pa.int64())
        if all(c in schema.names and schema.field(c).type == tp for c, tp in want.items()):
            return RecordedSource(
                Path(files[0]).resolve(), tuple(files), len(canon), present, q, has_dx, False
            )
    table = pa.Table.from_pandas(canon, preserve_index=False)
    meta = {
        "format": FORMAT_VERSION,
        "n": n,
        "m": m,
        "N": N,
        "files": files,
        "derived_w": derived,
    }
    table = table.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})
    rows_per_sub = max(1, len(canon) // max(1, int(present.sum())))
    digest = hashlib.sha1(
        json.dumps([files, [Path(f).stat().st_mtime_ns for f in files], N, n, m]).encode()
    ).hexdigest()[:12]
    folder = Path(out) if out is not None else Path(tempfile.gettempdir()) / "ddism_lab_recorded"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ("recorded_input.parquet" if out is not None else f"recorded_{digest}.parquet")
    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp, row_group_size=256 * rows_per_sub)
    tmp.replace(path)
    return RecordedSource(path, tuple(files), len(canon), present, q, has_dx, derived)
