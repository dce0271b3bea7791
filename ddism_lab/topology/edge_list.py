"""Topologies from an edge list: a CSV file (``i,j[,weight]``) or an array of rows."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.topology.base import Interconnection, TopologyError, _check_float, _check_int
from ddism_lab.topology.regular import _from_pairs

__all__ = ["from_edge_list"]


# ----------------------------------------------------------------------------------------------
# Edge lists
# ----------------------------------------------------------------------------------------------

_EDGE_COLUMNS = ("i", "j", "weight")


def _parse_index(text: str, where: str, column: str) -> int:
    s = text.strip()
    try:
        value = int(s)
    except ValueError:
        raise TopologyError(
            f"{where}: column {column!r} must be a non-negative integer (0-based subsystem "
            f"index), got {text!r}; write whole numbers such as 0, 1, 2"
        ) from None
    if value < 0:
        raise TopologyError(
            f"{where}: column {column!r} is negative ({value}); indices are "
            "0-based, so the first subsystem is 0"
        )
    return value


def _parse_weight(text: str, where: str, default: float | None) -> float:
    s = text.strip()
    if s == "":
        if default is None:
            raise TopologyError(f"{where}: empty weight; fill it in or pass default_weight")
        return default
    try:
        value = float(s)
    except ValueError:
        raise TopologyError(f"{where}: weight must be a real number, got {text!r}") from None
    if not math.isfinite(value):
        raise TopologyError(
            f"{where}: weight must be finite, got {text!r}; replace it with a finite number"
        )
    return value


def _read_edge_csv(path: Path, default: float | None) -> tuple[list, list, list, list]:
    src = str(path)
    if not path.is_file():
        raise TopologyError(f"{src}: edge-list file not found (topology.path)")
    ii: list[int] = []
    jj: list[int] = []
    ww: list[float] = []
    lines: list[int] = []
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header: list[str] | None = None
        for row in reader:
            if not row or all(not cell.strip() for cell in row) or row[0].lstrip().startswith("#"):
                continue
            where = f"{src}: line {reader.line_num}"
            if header is None:
                header = [cell.strip().lower() for cell in row]
                unknown = [h for h in header if h not in _EDGE_COLUMNS]
                missing = [h for h in ("i", "j") if h not in header]
                if unknown or missing or len(set(header)) != len(header):
                    raise TopologyError(
                        f"{where}: bad header {row!r} (missing {missing}, unknown {unknown}); "
                        "the first line must be 'i,j,weight' (x_j enters subsystem i, 0-based)"
                    )
                if "weight" not in header and default is None:
                    raise TopologyError(
                        f"{where}: no 'weight' column; add it (header 'i,j,weight') or pass "
                        "default_weight"
                    )
                col = {h: k for k, h in enumerate(header)}
                continue
            if len(row) != len(header):
                raise TopologyError(
                    f"{where}: expected {len(header)} fields ({','.join(header)}), got {len(row)}"
                )
            ii.append(_parse_index(row[col["i"]], where, "i"))
            jj.append(_parse_index(row[col["j"]], where, "j"))
            ww.append(
                _parse_weight(row[col["weight"]], where, default)
                if "weight" in col
                else float(default)
            )  # type: ignore[arg-type]
            lines.append(reader.line_num)
    if header is None:
        raise TopologyError(
            f"{src}: empty edge-list file; expected a header 'i,j,weight' "
            "followed by one row per edge"
        )
    return ii, jj, ww, lines


def _read_edge_array(data: Any, default: float | None) -> tuple[np.ndarray, ...]:
    arr = np.asarray(data)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise TopologyError(
            f"edge array must have shape (E, 2) or (E, 3) with columns "
            f"i, j[, weight], got {arr.shape}"
        )
    if arr.dtype.kind not in "biuf":
        raise TopologyError(f"edge array must be numeric, got dtype {arr.dtype}")
    if arr.shape[1] == 2 and default is None:
        raise TopologyError("edge array has no weight column; add one or pass default_weight")
    idx = arr[:, :2]
    if idx.dtype.kind == "f":
        bad = ~np.isfinite(idx) | (idx != np.round(idx))
        if bad.any():
            r = int(np.argmax(bad.any(axis=1)))
            raise TopologyError(
                f"edge array: row {r}: indices must be integers, got {idx[r].tolist()}"
            )
    ij = idx.astype(np.int64)
    neg = ij < 0
    if neg.any():
        r = int(np.argmax(neg.any(axis=1)))
        raise TopologyError(
            f"edge array: row {r}: negative index {ij[r].tolist()}; indices "
            "are 0-based, so the first subsystem is 0"
        )
    if arr.shape[1] == 3:
        w = arr[:, 2].astype(np.float64)
        nonfinite = ~np.isfinite(w)
        if nonfinite.any():
            r = int(np.argmax(nonfinite))
            raise TopologyError(f"edge array: row {r}: weight must be finite, got {w[r]}")
    else:
        w = np.full(arr.shape[0], float(default), dtype=np.float64)  # type: ignore[arg-type]
    return ij[:, 0], ij[:, 1], w, np.arange(arr.shape[0])


def from_edge_list(
    path_or_array: str | os.PathLike | np.ndarray,
    n_subsystems: int | None = None,
    *,
    default_weight: float | None = None,
) -> Interconnection:
    """Network from an edge list: a CSV file ``i,j,weight`` or an ``(E, 2|3)`` array.

    Each row means ``x_j`` enters subsystem ``i`` with weight ``weight`` (0-based indices).

    Parameters
    ----------
    path_or_array : str, os.PathLike or array_like
        CSV file with header ``i,j,weight`` (any column order; ``weight`` optional when
        ``default_weight`` is given; blank lines and lines starting with ``#`` are skipped),
        or an array whose columns are ``i, j[, weight]``.
    n_subsystems : int, optional
        ``N``; inferred as ``max(i, j) + 1`` when omitted.
    default_weight : float, optional
        Weight of rows without one (missing column or empty cell).

    Returns
    -------
    Interconnection
        Sparse network named ``"edge_list"``.

    Raises
    ------
    TopologyError
        Naming the file and line (or array row) and the fix, for a missing file, empty file,
        bad header or missing columns, non-integer, negative or out-of-range indices, self
        loops, duplicate edges and non-finite weights.

    Examples
    --------
    >>> net = from_edge_list(np.array([[1, 0, 0.5], [2, 0, 0.25]]), 4)
    >>> net.n_subsystems, net.senders(2)
    (4, (array([0]), array([0.25])))
    """
    default = None if default_weight is None else _check_float(default_weight, "default_weight")
    n_given = None if n_subsystems is None else _check_int(n_subsystems, "topology.n_subsystems", 1)
    if isinstance(path_or_array, str | os.PathLike):
        path = Path(path_or_array)
        src = str(path)
        ii, jj, ww, ln = _read_edge_csv(path, default)
        recv = np.asarray(ii, dtype=np.int64)
        send = np.asarray(jj, dtype=np.int64)
        weights = np.asarray(ww, dtype=np.float64)
        lines = np.asarray(ln, dtype=np.int64)

        def locate(k: int) -> str:
            return f"{src}: line {int(lines[k])}"

        params: dict[str, Any] = {"path": src}
    else:
        recv, send, weights, lines = _read_edge_array(path_or_array, default)

        def locate(k: int) -> str:
            return f"edge array: row {k}"

        params = {"source": "array"}
    params.update({"n_subsystems": n_given, "default_weight": default})

    if recv.size == 0 and n_given is None:
        raise TopologyError(
            f"{params.get('path', 'edge array')}: no edges, so N cannot be "
            "inferred; add edge rows or pass n_subsystems"
        )
    n = n_given if n_given is not None else int(max(recv.max(), send.max())) + 1
    if recv.size:
        out = (recv >= n) | (send >= n)
        if out.any():
            k = int(np.argmax(out))
            raise TopologyError(
                f"{locate(k)}: index out of range (i={int(recv[k])}, "
                f"j={int(send[k])}) for N = {n} subsystems (valid 0..{n - 1}); "
                "fix the index or pass a larger n_subsystems"
            )
        loops = recv == send
        if loops.any():
            k = int(np.argmax(loops))
            raise TopologyError(
                f"{locate(k)}: self loop i = j = {int(recv[k])}; a subsystem "
                "does not feed itself (internal inputs need i != j), remove "
                "this row"
            )
        keys = recv * n + send
        order = np.argsort(keys, kind="stable")
        dup = keys[order][1:] == keys[order][:-1]
        if dup.any():
            first = np.flatnonzero(dup)
            pairs = [(int(order[d]), int(order[d + 1])) for d in first]
            k0, k1 = min(pairs, key=lambda pr: pr[1])
            raise TopologyError(
                f"{locate(k1)}: duplicate edge i={int(recv[k1])}, "
                f"j={int(send[k1])} (first given at {locate(k0)}); keep one "
                "row per edge and add the weights if needed"
            )
    return _from_pairs("edge_list", n, recv, send, weights, params)
