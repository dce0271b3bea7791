"""MCAP recorder: ``run.mcap`` with JSON-schema channels that Foxglove can plot by path.

File layout (all JSON messages, ``log_time == publish_time ==`` simulation time in ns)::

    /{scenario}/subsystem/{i}/state   {"t", "x1".., "sigma1".., "u1"..}   one per recorded step
    /{scenario}/network/summary       {"t", "V", "norm_x", "max_abs_sigma", ...}
    /design/subsystem                 {"i", "status", "verified", "alpha1", "alpha2", "rho",
                                       "Xi", "Theta", ...}  one per subsystem (log_time 0)
    /design/network                   the network summary's scalars (log_time 0)
    metadata "ddism_lab"              run_id, version, config (the composed config as JSON)
    metadata "network"                the network summary's scalars (as strings)
    attachment "design.parquet"       the whole design table

With ``encoding="cdr"`` the simulation channels carry the same fields as little-endian CDR
(``ros2msg`` schemas of ``float64`` fields, e.g. ``float64 t / float64 x1 / ...``), which Foxglove
decodes and plots by the same paths; the design channels stay JSON.

Speed. One message per sample and subsystem is ~550,000 messages for a 5 s run at dt = 1e-4
with 10 representatives; ``mcap.writer.Writer.add_message`` costs ~10 us per message in Python,
so this module writes the message records itself, vectorised with pyarrow compute (float ->
shortest round-trip decimal, element-wise string joins, binary concatenation; all in C++ and
outside the GIL) and numpy (record headers, message indexes). The other records (header, schema,
channel, chunk index, statistics, metadata, attachment, summary, footer) are serialised by the
``mcap`` package's own record classes. Encoding, compression and writing run in a background
thread by default (``threaded=True``; the arrow and zstd calls release the GIL), which overlaps
the simulation only when a core is free. Measured on the paper's N = 1000 network (5 s,
dt = 1e-4, 10 representatives): ~0.9 s per run for JSON at full rate, ~0.12 s at decimate 10;
``encoding="cdr"`` ~0.23 s at full rate (see ``experiments/bench_logging.py``).

Crash safety. Chunks are cut at every whole simulated second (``chunk_seconds``) and whenever
``chunk_size`` uncompressed bytes are reached; each chunk is written and flushed to the OS as soon
as its second is complete. A killed process therefore loses the current second plus what is
queued for the writer thread (``queue_size`` batches; ``threaded=False`` makes it exactly the
current second). Python exceptions lose nothing: :class:`~ddism_lab.recorders.base.FanOut`
closes the recorder, which writes the rest and the summary. Use
:func:`ddism_lab.recorders.recovery.read_mcap` to read a file whose summary is missing.
"""

from __future__ import annotations

import io
import json
import math
import queue
import struct
import threading
import zlib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.recorders.base import SimChunk
from ddism_lab.recorders.factory import (
    BinBuffer,
    config_json,
    design_columns,
    json_default,
    summary_scalars,
    time_ns,
)

__all__ = [
    "McapRecorder",
    "state_topic",
    "summary_topic",
    "encode_sim_batch",
    "DESIGN_TOPIC",
    "NETWORK_TOPIC",
    "ENCODINGS",
]

ENCODINGS = ("json", "cdr")
DESIGN_TOPIC = "/design/subsystem"
NETWORK_TOPIC = "/design/network"
#: Design fields first in every ``/design/subsystem`` message (others follow if present).
DESIGN_FIELDS = ("i", "status", "verified", "alpha1", "alpha2", "rho", "Xi", "Theta")
#: Aggregates first in every summary message (others follow, sorted).
CORE_AGGREGATES = ("V", "norm_x", "max_abs_sigma")

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK = 0x06
_CDR_LE = np.array([0, 1, 0, 0], dtype=np.uint8)  # CDR encapsulation header, little endian
_HDR_DTYPE = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
assert _HDR_DTYPE.itemsize == 31  # opcode + length + Message fields before the data


def state_topic(scenario: str, i: int) -> str:
    """Topic of subsystem ``i``'s samples in ``scenario``."""
    return f"/{scenario}/subsystem/{int(i)}/state"


def summary_topic(scenario: str) -> str:
    """Topic of the network aggregates in ``scenario``."""
    return f"/{scenario}/network/summary"


# ------------------------------------------------------------------------------ encoding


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


def _json_join(parts: list):
    """Element-wise concatenation of string arrays / literal strings (no separator)."""
    import pyarrow.compute as pc

    return pc.binary_join_element_wise(*parts, "")


def encode_sim_batch(c: SimChunk, agg_keys: tuple[str, ...]):
    """JSON payloads of one block, time-major: per step R state messages, then the summary.

    Parameters
    ----------
    c : SimChunk
        K steps of R representatives.
    agg_keys : tuple of str
        Aggregates in the summary message, in order.

    Returns
    -------
    pyarrow.Array
        ``K * (R + 1)`` UTF-8 JSON objects.
    """
    import pyarrow as pa

    K, R, n = c.x.shape
    m = c.sigma.shape[2]
    ts = _num_strings(c.t)
    parts: list = ['{"t":', ts.take(pa.array(np.repeat(np.arange(K), R)))]
    for name, arr, width in (("x", c.x, n), ("sigma", c.sigma, m), ("u", c.u, m)):
        for j in range(width):
            parts += [f',"{name}{j + 1}":', _num_strings(arr[:, :, j])]
    parts.append("}")
    sub = _json_join(parts)
    sparts: list = ['{"t":', ts]
    for key in agg_keys:
        sparts += [f",{json.dumps(key)}:", _num_strings(c.aggregates[key])]
    sparts.append("}")
    summ = _json_join(sparts)
    order = np.empty((K, R + 1), dtype=np.int64)
    order[:, :R] = np.arange(K * R).reshape(K, R)
    order[:, R] = K * R + np.arange(K)
    return pa.concat_arrays([sub, summ]).take(pa.array(order.ravel()))


def _binary_buffers(arr) -> tuple[np.ndarray, memoryview]:
    """(offsets int64 (len+1,), data) of a (large_)binary/string arrow array."""
    import pyarrow as pa

    wide = pa.types.is_large_binary(arr.type) or pa.types.is_large_string(arr.type)
    bufs = arr.buffers()
    off = np.frombuffer(bufs[1], dtype=np.int64 if wide else np.int32)
    off = off[arr.offset : arr.offset + len(arr) + 1].astype(np.int64)
    data = memoryview(bufs[2]) if bufs[2] is not None else memoryview(b"")
    return off, data


# ------------------------------------------------------------------------------ file writer


class _McapFile:
    """A minimal MCAP (v0) writer with a vectorised message path.

    Not thread-safe: used by one thread (the recorder's writer thread or the caller).
    """

    def __init__(
        self,
        path: Path,
        *,
        compression: str,
        level: int,
        chunk_size: int,
        library: str,
    ) -> None:
        from mcap.records import Header

        self._compression = compression
        if compression == "zstd":
            import zstandard

            self._compress: Callable[[Any], bytes] = zstandard.ZstdCompressor(level=level).compress
        elif compression == "lz4":
            import lz4.frame  # type: ignore[import-not-found]

            self._compress = lz4.frame.compress
        elif compression == "":
            self._compress = bytes
        else:  # pragma: no cover - validated by the recorder
            raise ValueError(f"unknown compression {compression!r}")
        self._chunk_size = max(int(chunk_size), 1)
        self._f = open(path, "wb")  # noqa: SIM115 - closed in finish()/abort()
        self._pos = 0
        self._schemas: list = []
        self._channels: list = []
        self._chunk_indexes: list = []
        self._attachment_indexes: list = []
        self._metadata_indexes: list = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._write(_MAGIC)
        self._record(Header(profile="", library=library))
        self._f.flush()

    # -- low level
    def _write(self, data: Any) -> int:
        start = self._pos
        self._f.write(data)
        self._pos += len(data) if not isinstance(data, memoryview) else data.nbytes
        return start

    def _record(self, record: Any) -> tuple[int, int]:
        from mcap.data_stream import RecordBuilder

        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        return self._write(data), len(data)

    # -- definitions
    def schema(self, schema_id: int, name: str, data: bytes, encoding: str = "jsonschema") -> None:
        from mcap.records import Schema

        rec = Schema(id=schema_id, data=data, encoding=encoding, name=name)
        self._schemas.append(rec)
        self._record(rec)

    def channel(self, channel_id: int, topic: str, schema_id: int, encoding: str = "json") -> None:
        from mcap.records import Channel

        rec = Channel(
            id=channel_id, topic=topic, message_encoding=encoding, schema_id=schema_id, metadata={}
        )
        self._channels.append(rec)
        self._record(rec)
        self._f.flush()

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        from mcap.records import Metadata, MetadataIndex

        offset, length = self._record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self._f.flush()

    def attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        from mcap.records import Attachment, AttachmentIndex

        rec = Attachment(
            create_time=0, log_time=log_time, name=name, media_type=media_type, data=data
        )
        offset, length = self._record(rec)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time,
                create_time=0,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._f.flush()

    # -- messages
    def sim_batch(
        self,
        c: SimChunk,
        agg_keys: tuple[str, ...],
        channels: np.ndarray,
        seq0: np.ndarray,
        encoding: str = "json",
    ) -> None:
        """Write one block: ``channels``/``seq0`` are (R + 1,) (R states, then the summary)."""
        K = len(c)
        C = len(channels)
        ch = np.tile(channels.astype(np.uint16), K)
        seq = (seq0[None, :].astype(np.int64) + np.arange(K)[:, None]).ravel()
        log = np.repeat(time_ns(c.t), C)
        if encoding == "cdr":
            self._cdr_batch(c, agg_keys, ch, seq, log)
        else:
            self.messages(ch, seq, log, encode_sim_batch(c, agg_keys))

    def _cdr_batch(
        self,
        c: SimChunk,
        agg_keys: tuple[str, ...],
        ch: np.ndarray,
        seq: np.ndarray,
        log: np.ndarray,
    ) -> None:
        """Fixed-size CDR records: one numpy structured array is the whole block's bytes."""
        K, R, n = c.x.shape
        m = c.sigma.shape[2]
        F, G = 1 + n + 2 * m, 1 + len(agg_keys)
        head = [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8")]
        head += [("pub", "<u8"), ("enc", "u1", (4,))]
        sub_t = np.dtype([*head, ("v", "<f8", (F,))])
        sum_t = np.dtype([*head, ("v", "<f8", (G,))])
        step_t = np.dtype([("sub", sub_t, (R,)), ("sum", sum_t)])
        rec = np.zeros(K, dtype=step_t)
        C = R + 1
        for part, size, sl in (
            ("sub", sub_t.itemsize, np.s_[:, :R]),
            ("sum", sum_t.itemsize, np.s_[:, R]),
        ):
            r = rec[part]
            r["op"] = _OP_MESSAGE
            r["len"] = size - 9
            r["ch"] = ch.reshape(K, C)[sl]
            r["seq"] = seq.reshape(K, C)[sl] & 0xFFFFFFFF
            r["log"] = log.reshape(K, C)[sl]
            r["pub"] = log.reshape(K, C)[sl]
            r["enc"] = _CDR_LE
        v = rec["sub"]["v"]
        v[..., 0] = c.t[:, None]
        v[..., 1 : 1 + n] = c.x
        v[..., 1 + n : 1 + n + m] = c.sigma
        v[..., 1 + n + m :] = c.u
        w = rec["sum"]["v"]
        w[:, 0] = c.t
        for j, key in enumerate(agg_keys):
            w[:, 1 + j] = c.aggregates[key]
        data = memoryview(rec.view(np.uint8))
        within = np.r_[np.arange(R) * sub_t.itemsize, R * sub_t.itemsize]
        off = (np.arange(K)[:, None] * step_t.itemsize + within[None, :]).ravel()
        off = np.r_[off, K * step_t.itemsize]
        steps_per_chunk = max(1, self._chunk_size // step_t.itemsize)
        for a in range(0, K, steps_per_chunk):
            z = min(K, a + steps_per_chunk)
            ma, mz = a * C, z * C
            self._chunk(data[off[ma] : off[mz]], off[ma:mz] - off[ma], ch[ma:mz], log[ma:mz])
        self._f.flush()

    def messages(self, ch: np.ndarray, seq: np.ndarray, log: np.ndarray, payload: Any) -> None:
        """Write messages (time-ordered) as one or more chunks of at most ``chunk_size`` bytes.

        Parameters
        ----------
        ch, seq, log : ndarray (M,)
            Channel ids, sequence numbers, log times (ns; also the publish times).
        payload : pyarrow string/binary array (M,)
            Message data.
        """
        import pyarrow as pa
        import pyarrow.compute as pc

        M = len(ch)
        if M == 0:
            return
        lens = pc.binary_length(payload).to_numpy().astype(np.int64)
        hdr = np.empty(M, dtype=_HDR_DTYPE)
        hdr["op"] = _OP_MESSAGE
        hdr["len"] = 22 + lens
        hdr["ch"] = ch
        hdr["seq"] = np.asarray(seq, dtype=np.int64) & 0xFFFFFFFF
        hdr["log"] = log
        hdr["pub"] = log
        hdr_arr = pa.FixedSizeBinaryArray.from_buffers(
            pa.binary(31), M, [None, pa.py_buffer(hdr.tobytes())]
        ).cast(pa.large_binary())
        records = pc.binary_join_element_wise(
            hdr_arr, payload.cast(pa.large_binary()), pa.scalar(b"", pa.large_binary())
        )
        off, data = _binary_buffers(records)
        # Cut where the running size crosses a multiple of chunk_size.
        group = off[:-1] // self._chunk_size
        cuts = np.flatnonzero(np.diff(group)) + 1
        bounds = [0, *cuts.tolist(), M]
        log = np.asarray(log, dtype=np.int64)
        for a, z in zip(bounds[:-1], bounds[1:], strict=True):
            self._chunk(data[off[a] : off[z]], off[a:z] - off[a], ch[a:z], log[a:z])
        self._f.flush()

    def _chunk(self, records: memoryview, offsets: np.ndarray, ch: np.ndarray, log: np.ndarray):
        from mcap.records import ChunkIndex

        t0, t1 = int(log.min()), int(log.max())
        crc = zlib.crc32(records)
        compressed = self._compress(records)
        name = self._compression.encode()
        body = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(compressed)
        start = self._write(
            struct.pack("<BQQQQI", _OP_CHUNK, body, t0, t1, records.nbytes, crc)
            + struct.pack("<I", len(name))
            + name
            + struct.pack("<Q", len(compressed))
        )
        self._write(compressed)
        chunk_length = self._pos - start
        # Message indexes, one per channel, entries in time order.
        order = np.argsort(ch, kind="stable")
        chans, first, counts = np.unique(ch[order], return_index=True, return_counts=True)
        index_offsets: dict[int, int] = {}
        index_start = self._pos
        for c, f, k in zip(chans.tolist(), first.tolist(), counts.tolist(), strict=True):
            sel = order[f : f + k]
            pairs = np.empty((k, 2), dtype="<u8")
            pairs[:, 0] = log[sel]
            pairs[:, 1] = offsets[sel]
            index_offsets[c] = self._write(
                struct.pack("<BQHI", _OP_MESSAGE_INDEX, 2 + 4 + 16 * k, c, 16 * k) + pairs.tobytes()
            )
            self._counts[c] = self._counts.get(c, 0) + k
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=self._pos - index_start,
                compression=self._compression,
                compressed_size=len(compressed),
                uncompressed_size=records.nbytes,
            )
        )
        self._n_messages += len(ch)
        self._t_min = t0 if self._t_min is None else min(self._t_min, t0)
        self._t_max = max(self._t_max, t1)

    # -- end
    def finish(self) -> None:
        """Write the data end, the summary section, the footer and close the file."""
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        rb = RecordBuilder()
        offsets: list = []

        def group(opcode: int, records: list) -> None:
            if not records:
                return
            begin = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(opcode, summary_start + begin, rb.count - begin))

        stats = Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels),
            channel_message_counts=dict(sorted(self._counts.items())),
            chunk_count=len(self._chunk_indexes),
            message_count=self._n_messages,
            message_end_time=self._t_max,
            message_start_time=self._t_min or 0,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
            crc,
        )
        self._write(summary)
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._write(_MAGIC)
        self._f.close()

    def abort(self) -> None:
        """Close the file as it is (readable through the recovery path)."""
        if not self._f.closed:
            self._f.close()


# ------------------------------------------------------------------------------ worker


class _Worker:
    """Runs file operations in order, in a background thread or inline."""

    def __init__(self, threaded: bool, queue_size: int) -> None:
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._q: queue.Queue = queue.Queue(maxsize=max(int(queue_size), 1))
            self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if isinstance(item, threading.Event):  # barrier: always released
                item.set()
            elif self._error is None:
                fn, args = item
                try:
                    fn(*args)
                except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                    self._error = exc

    def check(self) -> None:
        """Re-raise an error of the writer thread in the caller."""
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"MCAP writer failed: {err!r}") from err

    def submit(self, fn: Callable, *args: Any) -> None:
        """Run ``fn(*args)`` after everything submitted before."""
        self.check()
        if self._thread is None:
            fn(*args)
        else:
            self._q.put((fn, args))

    def sync(self) -> None:
        """Wait until everything submitted so far has run; re-raise its error."""
        if self._thread is not None:
            done = threading.Event()
            self._q.put(done)
            done.wait()
        self.check()

    def join(self) -> None:
        """Wait for everything submitted; stop the thread."""
        if self._thread is not None:
            self._q.put(None)
            self._thread.join()
            self._thread = None


# ------------------------------------------------------------------------------ recorder


def _state_schema(n: int, m: int) -> bytes:
    props = {"t": {"type": "number", "description": "simulation time (s)"}}
    for name, width, what in (
        ("x", n, "state"),
        ("sigma", m, "sliding variable"),
        ("u", m, "input"),
    ):
        for j in range(width):
            props[f"{name}{j + 1}"] = {"type": "number", "description": f"{what} {j + 1}"}
    return json.dumps(
        {"title": "ddism_lab.SubsystemState", "type": "object", "properties": props}
    ).encode()


def _ros2msg(fields: list[str]) -> bytes:
    """A ros2msg schema of float64 fields (the CDR encoding of the sim channels)."""
    return "".join(f"float64 {f}\n" for f in fields).encode()


def _state_fields(n: int, m: int) -> list[str]:
    return ["t", *[f"x{j + 1}" for j in range(n)], *[f"sigma{j + 1}" for j in range(m)]] + [
        f"u{j + 1}" for j in range(m)
    ]


def _summary_schema(keys: tuple[str, ...]) -> bytes:
    props = {"t": {"type": "number", "description": "simulation time (s)"}}
    for k in keys:
        props[k] = {"type": "number"}
    return json.dumps(
        {"title": "ddism_lab.NetworkSummary", "type": "object", "properties": props}
    ).encode()


def _json_type(arr: np.ndarray) -> str:
    """JSON-schema type of a column. A single type only: Foxglove's JSON-schema parser rejects
    type lists such as ``["number", "null"]`` (non-finite values are written as ``null`` anyway,
    which it plots as gaps)."""
    if arr.dtype == bool:
        return "boolean"
    if np.issubdtype(arr.dtype, np.integer):
        return "integer"
    if np.issubdtype(arr.dtype, np.floating):
        return "number"
    if arr.dtype == object and len(arr) and all(isinstance(v, bool) for v in arr.tolist()):
        return "boolean"
    if arr.dtype == object and len(arr):
        vals = [v for v in arr.tolist() if v is not None]
        if vals and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
            return "number"
    return "string"


def _scalar(v: Any) -> Any:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class McapRecorder:
    """Write the design and the simulation stream to an MCAP file (see the module docstring).

    Parameters
    ----------
    path : path
        Output file (``run.mcap``).
    run_id : str
        Stored in the ``ddism_lab`` metadata record.
    config : mapping, optional
        The composed config, stored as JSON in the metadata.
    version : str
        Package version, stored in the metadata.
    chunk_size : int
        Maximum uncompressed bytes per MCAP chunk.
    chunk_seconds : float
        Chunks never span more than one bin of this many simulated seconds, and a bin is written
        as soon as it is complete (``<= 0``: write every received chunk immediately).
    compression : {"zstd", "lz4", "none"}
    compression_level : int
        zstd level (1 fastest).
    threaded : bool
        Encode, compress and write in a background thread.
    queue_size : int
        Blocks that may wait for the writer thread.
    decimate : int
        Keep only steps with ``step % decimate == 0``.
    encoding : {"json", "cdr"}
        Message encoding of the simulation channels: ``json`` (JSON schema; the default) or
        ``cdr`` (ros2msg schema of float64 fields, fixed-size binary records: ~5x cheaper to
        write, also plotted by path in Foxglove). The design channels are always JSON.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        run_id: str = "",
        config: Mapping | None = None,
        version: str = "",
        chunk_size: int = 1 << 20,
        chunk_seconds: float = 1.0,
        compression: str = "zstd",
        compression_level: int = 1,
        threaded: bool = True,
        queue_size: int = 2,
        decimate: int = 1,
        encoding: str = "json",
    ) -> None:
        comp = {"zstd": "zstd", "lz4": "lz4", "none": "", "": ""}.get(str(compression).lower())
        if comp is None:
            raise ValueError(
                f"logger.mcap.compression must be one of zstd, lz4, none; got {compression!r}"
            )
        if encoding not in ENCODINGS:
            raise ValueError(
                f"logger.mcap.encoding must be one of {', '.join(ENCODINGS)}; got {encoding!r}"
            )
        self._encoding = encoding
        import mcap

        self.path = Path(path)
        self._buf = BinBuffer(chunk_seconds, decimate)
        self._file = _McapFile(
            self.path,
            compression=comp,
            level=compression_level,
            chunk_size=chunk_size,
            library=f"ddism_lab {version} (mcap-python {getattr(mcap, '__version__', '')})",
        )
        self._worker = _Worker(threaded, queue_size)
        self._closed = False
        self._schema_ids: dict[Any, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._agg_keys: dict[str, tuple[str, ...]] = {}
        self._worker.submit(
            self._file.metadata,
            "ddism_lab",
            {"run_id": str(run_id), "version": str(version), "config": config_json(config)},
        )

    # -- ids (allocated in the caller's thread, records written in order by the worker)
    def _schema(self, key: Any, name: str, data: bytes, encoding: str = "jsonschema") -> int:
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._schema_ids[key] = len(self._schema_ids) + 1
            self._worker.submit(self._file.schema, sid, name, data, encoding)
        return sid

    def _channel(self, topic: str, schema_id: int, encoding: str = "json") -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self._channel_ids[topic] = len(self._channel_ids) + 1
            if cid > 0xFFFF:
                raise ValueError("MCAP supports at most 65535 channels")
            self._seq[cid] = 0
            self._worker.submit(self._file.channel, cid, topic, schema_id, encoding)
        return cid

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"McapRecorder({self.path}) is closed")

    # -- Recorder protocol
    def log_design(self, table: Any, network_summary: Mapping | None) -> None:
        """Write ``/design/subsystem`` (one message per subsystem), ``/design/network``, the
        ``network`` metadata and the table as a parquet attachment."""
        import pyarrow as pa

        self._check_open()
        summary = summary_scalars(network_summary)
        cols = design_columns(table)
        keys = [k for k in DESIGN_FIELDS if k in cols] + sorted(
            k for k in cols if k not in DESIGN_FIELDS
        )
        schema = {
            "title": "ddism_lab.DesignSubsystem",
            "type": "object",
            "properties": {k: {"type": _json_type(cols[k])} for k in keys},
        }
        sid = self._schema("design", "ddism_lab.DesignSubsystem", json.dumps(schema).encode())
        cid = self._channel(DESIGN_TOPIC, sid)
        lists = [[_scalar(v) for v in cols[k].tolist()] for k in keys]
        payload = [
            json.dumps(dict(zip(keys, row, strict=True)), default=json_default)
            for row in zip(*lists, strict=True)
        ]
        n = len(payload)
        if n:
            seq = self._seq[cid] + np.arange(n)
            self._seq[cid] += n
            self._worker.submit(
                self._file.messages,
                np.full(n, cid, dtype=np.uint16),
                seq,
                np.zeros(n, dtype=np.int64),
                pa.array(payload, type=pa.string()),
            )
        nprops = {k: {"type": _json_type(np.asarray([v]))} for k, v in summary.items()}
        nsid = self._schema(
            ("network", tuple(nprops)),
            "ddism_lab.Network",
            json.dumps(
                {"title": "ddism_lab.Network", "type": "object", "properties": nprops}
            ).encode(),
        )
        ncid = self._channel(NETWORK_TOPIC, nsid)
        self._seq[ncid] += 1
        self._worker.submit(
            self._file.messages,
            np.array([ncid], dtype=np.uint16),
            np.array([self._seq[ncid] - 1]),
            np.zeros(1, dtype=np.int64),
            pa.array([json.dumps(summary)], type=pa.string()),
        )
        self._worker.submit(
            self._file.metadata,
            "network",
            {k: json.dumps(v) if not isinstance(v, str) else v for k, v in summary.items()},
        )
        data = _parquet_bytes(table)
        if data is not None:
            self._worker.submit(
                self._file.attachment, "design.parquet", "application/vnd.apache.parquet", data
            )

    def log_chunk(self, chunk: SimChunk) -> None:
        """Buffer a chunk; write every simulated second that is complete."""
        self._check_open()
        if len(chunk) and float(np.min(chunk.t)) < 0:
            raise ValueError("MCAP log times are unsigned: simulation time must be >= 0")
        for block in self._buf.push(chunk):
            self._emit(block)

    def _emit(self, c: SimChunk) -> None:
        K, R, n = c.x.shape
        m = c.sigma.shape[2]
        if c.sigma.shape != (K, R, m) or c.u.shape != (K, R, m) or len(c.index) != R:
            raise ValueError(
                f"inconsistent chunk shapes: x {c.x.shape}, sigma {c.sigma.shape}, "
                f"u {c.u.shape}, index {np.shape(c.index)}"
            )
        keys = tuple(k for k in CORE_AGGREGATES if k in c.aggregates) + tuple(
            sorted(k for k in c.aggregates if k not in CORE_AGGREGATES)
        )
        known = self._agg_keys.setdefault(c.scenario, keys)
        if known != keys:
            raise ValueError(f"scenario {c.scenario!r}: aggregates changed from {known} to {keys}")
        if self._encoding == "cdr":
            ssid = self._schema(
                ("state", n, m, "cdr"),
                "ddism_lab/msg/SubsystemState",
                _ros2msg(_state_fields(n, m)),
                "ros2msg",
            )
            asid = self._schema(
                ("summary", keys, "cdr"),
                "ddism_lab/msg/NetworkSummary",
                _ros2msg(["t", *keys]),
                "ros2msg",
            )
        else:
            ssid = self._schema(("state", n, m), "ddism_lab.SubsystemState", _state_schema(n, m))
            asid = self._schema(
                ("summary", keys), "ddism_lab.NetworkSummary", _summary_schema(keys)
            )
        enc = self._encoding
        chans = [self._channel(state_topic(c.scenario, i), ssid, enc) for i in c.index.tolist()]
        chans.append(self._channel(summary_topic(c.scenario), asid, enc))
        channels = np.array(chans, dtype=np.uint16)
        seq0 = np.array([self._seq[ch] for ch in chans], dtype=np.int64)
        for ch in chans:
            self._seq[ch] += K
        self._worker.submit(self._file.sim_batch, c, keys, channels, seq0, self._encoding)

    def flush(self) -> None:
        """Write everything buffered so far (partial seconds included) and wait for it."""
        self._check_open()
        for block in self._buf.drain():
            self._emit(block)
        self._worker.sync()

    def close(self) -> None:
        """Write what is buffered, the summary and the footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            for block in self._buf.drain():
                self._emit(block)
            self._worker.submit(self._file.finish)
        finally:
            self._worker.join()
            self._file.abort()
        self._worker.check()


def _parquet_bytes(table: Any) -> bytes | None:
    """The design table as parquet bytes (None if it cannot be converted)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if table is None:
        return None
    if not isinstance(table, pa.Table):
        try:
            table = pa.Table.from_pandas(table, preserve_index=False)
        except Exception:  # noqa: BLE001 - dict-like input
            table = pa.table(dict(table))
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()
