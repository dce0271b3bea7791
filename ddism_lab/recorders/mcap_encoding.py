"""Message encodings of ``run.mcap``: JSON (JSON schema) and ROS 2 CDR (``ros2msg`` schema).

Only the *payloads* and *schemas* are built here; the MCAP records, chunks, CRCs and indexes
are written by a maintained library (see :mod:`ddism_lab.recorders.mcap_recorder`) and read back
with ``mcap`` / ``mcap-ros2-support`` (:mod:`ddism_lab.recorders.recovery`).

Strict JSON. Every JSON text written here (messages, schemas, metadata) is RFC 8259 JSON: a
non-finite number (NaN, +-inf) is written as ``null`` (``json.dumps(..., allow_nan=False)``
guards the rule). The JSON schemas give each field one ``type`` (Foxglove's JSON-schema parser
accepts no type lists), so a ``null`` stands for "not finite" in a ``number`` field; Foxglove
plots it as a gap.

ROS 2 names. ``ros2msg`` field names must match ``[a-z][a-z0-9_]*`` without a double or a
trailing underscore (ROS 2 interface rules; Foxglove's parser and ``mcap-ros2-support`` refuse
others, e.g. ``float64 V``): :func:`ros2_field_names` maps the keys (``V`` -> ``v``) and the
channel metadata :data:`FIELDS_KEY` keeps the original names, which
:func:`ddism_lab.recorders.recovery.read_mcap` restores.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ddism_lab.recorders.base import SimChunk

__all__ = [
    "FIELDS_KEY",
    "CDR_HEADER",
    "strict_json",
    "finite_or_none",
    "state_fields",
    "ros2_field_names",
    "ros2msg_schema",
    "object_schema",
    "json_type",
    "encode_json_batch",
    "encode_cdr_batch",
]

#: Channel metadata key holding the JSON list of the original field names of a CDR channel.
FIELDS_KEY = "ddism_lab.fields"
#: CDR encapsulation header (little endian, plain CDR).
CDR_HEADER = bytes([0, 1, 0, 0])
_ROS2_NAME = re.compile(r"^[a-z](?:[a-z0-9]|_(?!_))*(?<!_)$")


# ------------------------------------------------------------------------------ strict JSON


def finite_or_none(v: Any) -> Any:
    """A JSON-ready scalar: numpy scalars as Python ones, non-finite floats as ``None``.

    Examples
    --------
    >>> finite_or_none(float("nan")) is None, finite_or_none(np.float32(2.5)), finite_or_none(3)
    (True, 2.5, 3)
    """
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _finite_tree(o: Any) -> Any:
    if isinstance(o, Mapping):
        return {str(k): _finite_tree(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite_tree(v) for v in o]
    if isinstance(o, np.ndarray):
        return [_finite_tree(v) for v in o.tolist()]
    return finite_or_none(o)


def strict_json(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` that writes non-finite numbers as ``null`` (never ``NaN``/``Infinity``).

    Examples
    --------
    >>> strict_json({"a": float("inf"), "b": [1.5, float("nan")]})
    '{"a": null, "b": [1.5, null]}'
    """

    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray | np.generic):
            return _finite_tree(o)
        return str(o)

    return json.dumps(_finite_tree(obj), allow_nan=False, default=default, **kwargs)


# ------------------------------------------------------------------------------ schemas


def state_fields(n: int, m: int) -> list[str]:
    """Fields of a state message: ``t, x1..xn, sigma1..sigmam, u1..um``."""
    return ["t", *[f"x{j + 1}" for j in range(n)], *[f"sigma{j + 1}" for j in range(m)]] + [
        f"u{j + 1}" for j in range(m)
    ]


def ros2_field_names(keys: Sequence[str]) -> list[str]:
    """Valid, distinct ROS 2 field names for ``keys`` (lowercase; others become ``_``).

    Examples
    --------
    >>> ros2_field_names(["t", "V", "norm_x", "max|sigma|", "2x", "v"])
    ['t', 'v', 'norm_x', 'max_sigma', 'f_2x', 'v_2']
    """
    out: list[str] = []
    for key in keys:
        name = re.sub(r"[^a-z0-9_]", "_", str(key).lower())
        name = re.sub(r"_+", "_", name).strip("_") or "field"
        if not name[0].isalpha():
            name = f"f_{name}"
        base, k = name, 2
        while name in out:
            name, k = f"{base}_{k}", k + 1
        if not _ROS2_NAME.match(name):  # pragma: no cover - guarded by the rules above
            raise ValueError(f"cannot make a ROS 2 field name of {key!r}")
        out.append(name)
    return out


def ros2msg_schema(names: Sequence[str]) -> bytes:
    """A ``ros2msg`` schema of ``float64`` fields (names already ROS 2-valid)."""
    bad = [n for n in names if not _ROS2_NAME.match(n)]
    if bad:
        raise ValueError(f"invalid ROS 2 field names {bad}; use ros2_field_names()")
    return "".join(f"float64 {n}\n" for n in names).encode()


def json_type(arr: np.ndarray) -> str:
    """The JSON-schema type of a column (one type only, see the module docstring)."""
    arr = np.asarray(arr)
    if arr.dtype == bool:
        return "boolean"
    if np.issubdtype(arr.dtype, np.integer):
        return "integer"
    if np.issubdtype(arr.dtype, np.floating):
        return "number"
    vals = [v for v in arr.tolist() if v is not None] if arr.dtype == object else []
    if vals and all(isinstance(v, bool) for v in vals):
        return "boolean"
    if vals and all(isinstance(v, int) for v in vals):
        return "integer"
    if vals and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
        return "number"
    return "string"


def object_schema(
    title: str, types: Mapping[str, str], descriptions: Mapping[str, str] | None = None
) -> bytes:
    """A JSON schema ``{"type": "object", "properties": ...}`` with one type per field."""
    props: dict[str, dict[str, str]] = {}
    for key, typ in types.items():
        props[key] = {"type": typ}
        if descriptions and key in descriptions:
            props[key]["description"] = descriptions[key]
        if typ == "number":
            props[key]["description"] = (
                props[key].get("description", "") + " (null: not finite)"
            ).strip()
    return json.dumps({"title": title, "type": "object", "properties": props}).encode()


def state_descriptions(n: int, m: int) -> dict[str, str]:
    """Descriptions of the state fields (shown by Foxglove)."""
    d = {"t": "simulation time (s)"}
    for name, width, what in (
        ("x", n, "state"),
        ("sigma", m, "sliding variable"),
        ("u", m, "input"),
    ):
        for j in range(width):
            d[f"{name}{j + 1}"] = f"{what} {j + 1}"
    return d


# ------------------------------------------------------------------------------ payloads


def _num_strings(a: np.ndarray):
    """float64 array -> arrow strings: shortest round-trip decimals, ``null`` if not finite."""
    import pyarrow as pa
    import pyarrow.compute as pc

    a = np.ascontiguousarray(a, dtype=np.float64).ravel()
    s = pc.cast(pa.array(a, type=pa.float64()), pa.string())
    finite = np.isfinite(a)
    if not finite.all():
        s = pc.if_else(pa.array(finite), s, pa.scalar("null", pa.string()))
    return s


def _order(K: int, R: int) -> np.ndarray:
    """Time-major order of (K*R state, K summary) messages: per step R states, then the summary."""
    order = np.empty((K, R + 1), dtype=np.int64)
    order[:, :R] = np.arange(K * R).reshape(K, R)
    order[:, R] = K * R + np.arange(K)
    return order.ravel()


def encode_json_batch(c: SimChunk, agg_keys: tuple[str, ...]) -> list[bytes]:
    """JSON payloads of one block, time-major: per step R state messages, then the summary.

    Built column-wise with pyarrow compute (float -> shortest round-trip decimal, string joins;
    C++ outside the GIL). Non-finite values are written as ``null``.

    Parameters
    ----------
    c : SimChunk
        K steps of R representatives.
    agg_keys : tuple of str
        Aggregates in the summary message, in order.

    Returns
    -------
    list of bytes
        ``K * (R + 1)`` UTF-8 JSON objects.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    K, R, n = c.x.shape
    m = c.sigma.shape[2]
    ts = _num_strings(c.t)
    parts: list = ['{"t":', ts.take(pa.array(np.repeat(np.arange(K), R)))]
    for name, arr, width in (("x", c.x, n), ("sigma", c.sigma, m), ("u", c.u, m)):
        for j in range(width):
            parts += [f',"{name}{j + 1}":', _num_strings(arr[:, :, j])]
    sub = pc.binary_join_element_wise(*parts, "}", "")
    sparts: list = ['{"t":', ts]
    for key in agg_keys:
        sparts += [f",{json.dumps(key)}:", _num_strings(c.aggregates[key])]
    summ = pc.binary_join_element_wise(*sparts, "}", "")
    both = pa.concat_arrays([sub, summ]).take(pa.array(_order(K, R)))
    return both.cast(pa.binary()).to_pylist()


def encode_cdr_batch(c: SimChunk, agg_keys: tuple[str, ...]) -> list[bytes]:
    """CDR payloads (encapsulation header + float64 fields) of one block, time-major.

    The layout is that of :func:`ros2msg_schema` of ``state_fields(n, m)`` (states) and
    ``["t", *agg_keys]`` (summary): every field a little-endian float64, 8-byte aligned.
    """
    K, R, n = c.x.shape
    m = c.sigma.shape[2]
    F, G = 1 + n + 2 * m, 1 + len(agg_keys)
    sub = np.empty((K, R, F), dtype="<f8")
    sub[..., 0] = c.t[:, None]
    sub[..., 1 : 1 + n] = c.x
    sub[..., 1 + n : 1 + n + m] = c.sigma
    sub[..., 1 + n + m :] = c.u
    summ = np.empty((K, G), dtype="<f8")
    summ[:, 0] = c.t
    for j, key in enumerate(agg_keys):
        summ[:, 1 + j] = c.aggregates[key]
    hdr = np.frombuffer(CDR_HEADER, dtype=np.uint8)
    rows_sub = np.concatenate(
        [np.broadcast_to(hdr, (K * R, 4)), sub.reshape(K * R, F).view(np.uint8)], axis=1
    )
    rows_sum = np.concatenate([np.broadcast_to(hdr, (K, 4)), summ.view(np.uint8)], axis=1)
    bs, ss = rows_sub.shape[1], rows_sum.shape[1]
    b_sub, b_sum = rows_sub.tobytes(), rows_sum.tobytes()
    out: list[bytes] = []
    for k in range(K):
        a = k * R * bs
        out += [b_sub[a + r * bs : a + (r + 1) * bs] for r in range(R)]
        out.append(b_sum[k * ss : (k + 1) * ss])
    return out
