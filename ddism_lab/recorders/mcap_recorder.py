"""MCAP recorder: ``run.mcap`` with JSON-schema (or ROS 2 CDR) channels that Foxglove plots by path.

File layout (``log_time == publish_time ==`` simulation time in ns)::

    /{scenario}/subsystem/{i}/state   {"t", "x1".., "sigma1".., "u1"..}   one per recorded step
    /{scenario}/network/summary       {"t", "V", "norm_x", "max_abs_sigma", ...}
    /design/subsystem                 {"i", "status", "verified", "alpha1", "alpha2", "rho",
                                       "Xi", "Theta", ...}  one per subsystem (log_time 0)
    /design/network                   the network summary's scalars (log_time 0)
    metadata "ddism_lab"              run_id, version, config (the composed config as JSON)
    metadata "network"                the network summary's scalars (as JSON texts)
    attachment "design.parquet"       the whole design table

JSON is strict (RFC 8259): a non-finite number is ``null`` (see
:mod:`ddism_lab.recorders.mcap_encoding`). With ``encoding="cdr"`` the simulation channels carry
the same values as ROS 2 CDR (``ros2msg`` schemas of ``float64`` fields with ROS 2-valid names:
``V`` is ``v``; the channel metadata ``ddism_lab.fields`` keeps the original names), which
Foxglove and ``mcap-ros2-support`` decode; the design channels stay JSON.

Writers. The file's records, chunks, CRCs, message and summary indexes are written by a
maintained library, chosen with ``writer``:

``foxglove`` (the default)
    ``foxglove-sdk``'s MCAP writer (Rust ``mcap`` crate). Measured on this project's message mix
    (10 representatives, n = 2, m = 1, pre-encoded; ``experiments/bench_logging.py --writers``):
    0.066 s (JSON) / 0.048 s (CDR) for 55,000 messages and 0.68 s / 0.49 s for 550,000, against
    0.24 s / 0.25 s and 2.4 s / 2.1 s for ``mcap.writer.Writer``: a message costs one Python call
    into Rust (about 1.2 us) instead of Python record building, which is what keeps logging
    within budget at the default decimation.
``mcap``
    the pure-Python ``mcap`` package's :class:`mcap.writer.Writer` (no binary wheel needed;
    zstd at its default level). Used automatically, with a warning, when ``foxglove-sdk`` is not
    importable.

The payloads are built block-wise (pyarrow for JSON, numpy for CDR), outside the writers.
Encoding and writing run in a background thread by default (``threaded=True``), which overlaps
the simulation when a core is free.

Crash safety. Chunks are cut at every whole simulated second (``chunk_seconds``; the writer's
``flush()`` ends the chunk and hands it to the OS) and whenever ``chunk_size`` uncompressed bytes
are reached. A killed process therefore loses the current second plus what is queued for the
writer thread (``queue_size`` blocks; ``threaded=False`` makes it exactly the current second).
Python exceptions lose nothing: :class:`~ddism_lab.recorders.base.FanOut` closes the recorder,
which writes the rest and the summary. :func:`ddism_lab.recorders.recovery.read_mcap` reads a
file whose summary is missing (every complete chunk).
"""

from __future__ import annotations

import io
import json
import queue
import threading
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.recorders.base import SimChunk
from ddism_lab.recorders.mcap_encoding import (
    FIELDS_KEY,
    encode_cdr_batch,
    encode_json_batch,
    finite_or_none,
    json_type,
    object_schema,
    ros2_field_names,
    ros2msg_schema,
    state_descriptions,
    state_fields,
    strict_json,
)
from ddism_lab.recorders.payload import (
    BinBuffer,
    design_columns,
    summary_scalars,
    time_ns,
)
from ddism_lab.util import to_plain

__all__ = [
    "McapRecorder",
    "state_topic",
    "summary_topic",
    "DESIGN_TOPIC",
    "NETWORK_TOPIC",
    "ENCODINGS",
    "WRITERS",
]

ENCODINGS = ("json", "cdr")
WRITERS = ("foxglove", "mcap")
DESIGN_TOPIC = "/design/subsystem"
NETWORK_TOPIC = "/design/network"
#: Design fields first in every ``/design/subsystem`` message (others follow if present).
DESIGN_FIELDS = ("i", "status", "verified", "alpha1", "alpha2", "rho", "Xi", "Theta")
#: Aggregates first in every summary message (others follow, sorted).
CORE_AGGREGATES = ("V", "norm_x", "max_abs_sigma")


def state_topic(scenario: str, i: int) -> str:
    """Topic of subsystem ``i``'s samples in ``scenario``."""
    return f"/{scenario}/subsystem/{int(i)}/state"


def summary_topic(scenario: str) -> str:
    """Topic of the network aggregates in ``scenario``."""
    return f"/{scenario}/network/summary"


# ------------------------------------------------------------------------------ writers


class _FoxgloveSink:
    """``foxglove-sdk``'s MCAP writer, in its own :class:`foxglove.Context` (no global state).

    Used by one thread at a time. Sequence numbers are the SDK's (per channel, from 1).
    """

    def __init__(self, path: Path, *, compression: str, level: int, chunk_size: int) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "": None}[compression]
        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._w = foxglove.open_mcap(
            path,
            allow_overwrite=True,
            context=self._ctx,
            writer_options=MCAPWriteOptions(
                compression=comp,
                compression_level=int(level),
                chunk_size=max(int(chunk_size), 1),
                compression_threads=0,  # our writer thread is the parallelism
            ),
        )
        self._schemas: dict[int, Any] = {}
        self._log: dict[int, Callable] = {}
        self._channels: list = []

    def schema(self, sid: int, name: str, encoding: str, data: bytes) -> None:
        self._schemas[sid] = self._fg.Schema(name=name, encoding=encoding, data=data)

    def channel(self, cid: int, topic: str, encoding: str, sid: int, meta: dict) -> None:
        ch = self._fg.Channel(
            topic,
            schema=self._schemas[sid],
            message_encoding=encoding,
            context=self._ctx,
            metadata=meta,
        )
        self._channels.append(ch)
        self._log[cid] = ch.log

    def messages(self, cids: list[int], logs: list[int], payloads: list[bytes]) -> None:
        fns = [self._log[c] for c in cids]
        C = len(fns)
        for k, t in enumerate(logs):
            row = payloads[k * C : (k + 1) * C]
            for fn, data in zip(fns, row, strict=True):
                fn(data, log_time=t)

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._w.write_metadata(name, dict(data))

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._w.attach(log_time=0, create_time=0, name=name, media_type=media_type, data=data)

    def flush(self) -> None:
        self._w.flush()

    def finish(self) -> None:
        self._w.close()
        for ch in self._channels:
            ch.close()

    def abort(self) -> None:
        try:
            self._w.close()
        except Exception:  # noqa: BLE001 - already closed
            pass


class _McapLibSink:
    """The ``mcap`` package's :class:`mcap.writer.Writer` (pure Python)."""

    def __init__(self, path: Path, *, compression: str, level: int, chunk_size: int) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "": CompressionType.NONE,
        }[compression]
        self._f = open(path, "wb")  # noqa: SIM115 - closed in finish()/abort()
        self._w = Writer(self._f, chunk_size=max(int(chunk_size), 1), compression=comp)
        self._w.start(profile="", library="ddism_lab (mcap-python)")
        self._sid: dict[int, int] = {}
        self._cid: dict[int, int] = {}
        self._seq: dict[int, int] = {}

    def schema(self, sid: int, name: str, encoding: str, data: bytes) -> None:
        self._sid[sid] = self._w.register_schema(name=name, encoding=encoding, data=data)

    def channel(self, cid: int, topic: str, encoding: str, sid: int, meta: dict) -> None:
        self._cid[cid] = self._w.register_channel(
            topic=topic, message_encoding=encoding, schema_id=self._sid[sid], metadata=meta
        )
        self._seq[cid] = 1

    def messages(self, cids: list[int], logs: list[int], payloads: list[bytes]) -> None:
        add = self._w.add_message
        ids = [self._cid[c] for c in cids]
        seq0 = [self._seq[c] for c in cids]
        C = len(ids)
        for k, t in enumerate(logs):
            row = payloads[k * C : (k + 1) * C]
            for ch, s, data in zip(ids, seq0, row, strict=True):
                add(ch, t, data, t, s + k)
        for c in cids:
            self._seq[c] += len(logs)

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._w.add_metadata(name, dict(data))
        self._f.flush()

    def attachment(self, name: str, media_type: str, data: bytes) -> None:
        self._w.add_attachment(
            create_time=0, log_time=0, name=name, media_type=media_type, data=data
        )
        self._f.flush()

    def flush(self) -> None:
        self._w.flush()

    def finish(self) -> None:
        self._w.finish()
        self._f.close()

    def abort(self) -> None:
        if not self._f.closed:
            self._f.close()


def _open_sink(writer: str, path: Path, **kw: Any):
    if writer == "foxglove":
        try:
            import foxglove  # noqa: F401
        except ImportError as exc:
            warnings.warn(
                f"logger.mcap.writer=foxglove: foxglove-sdk not importable ({exc}); "
                "writing with the mcap package instead",
                RuntimeWarning,
                stacklevel=3,
            )
        else:
            return _FoxgloveSink(path, **kw)
    return _McapLibSink(path, **kw)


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


class McapRecorder:
    """Write the design and the simulation stream to an MCAP file (see the module docstring).

    Parameters
    ----------
    path : path
        Output file (``run.mcap``).
    run_id : str
        Stored in the ``ddism_lab`` metadata record.
    config : mapping, optional
        The composed config, stored as strict JSON in the metadata.
    version : str
        Package version, stored in the metadata.
    chunk_size : int
        Target uncompressed bytes per MCAP chunk.
    chunk_seconds : float
        Chunks never span more than one bin of this many simulated seconds, and a bin is written
        as soon as it is complete (``<= 0``: write every received chunk immediately).
    compression : {"zstd", "lz4", "none"}
    compression_level : int
        zstd level (1 fastest; the ``mcap`` writer uses its library default).
    threaded : bool
        Encode and write in a background thread.
    queue_size : int
        Blocks that may wait for the writer thread.
    decimate : int
        Keep only steps with ``step % decimate == 0``.
    encoding : {"json", "cdr"}
        Message encoding of the simulation channels: ``json`` (JSON schema; the default) or
        ``cdr`` (ROS 2 ``ros2msg`` schema of float64 fields; cheaper to encode, also plotted by
        path in Foxglove). The design channels are always JSON.
    writer : {"foxglove", "mcap"}
        The MCAP writer library (see the module docstring).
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
        writer: str = "foxglove",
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
        if writer not in WRITERS:
            raise ValueError(
                f"logger.mcap.writer must be one of {', '.join(WRITERS)}; got {writer!r}"
            )
        self._encoding = encoding
        self.path = Path(path)
        self._buf = BinBuffer(chunk_seconds, decimate)
        self._file = _open_sink(
            writer, self.path, compression=comp, level=compression_level, chunk_size=chunk_size
        )
        self.writer = "foxglove" if isinstance(self._file, _FoxgloveSink) else "mcap"
        self._worker = _Worker(threaded, queue_size)
        self._closed = False
        self._schema_ids: dict[Any, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._agg_keys: dict[str, tuple[str, ...]] = {}
        self._worker.submit(
            self._file.metadata,
            "ddism_lab",
            {
                "run_id": str(run_id),
                "version": str(version),
                "config": strict_json(to_plain(config) or {}, sort_keys=True),
            },
        )
        self._worker.submit(self._file.flush)

    # -- ids (allocated in the caller's thread, records written in order by the worker)
    def _schema(self, key: Any, name: str, data: bytes, encoding: str = "jsonschema") -> int:
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._schema_ids[key] = len(self._schema_ids) + 1
            self._worker.submit(self._file.schema, sid, name, encoding, data)
        return sid

    def _channel(
        self, topic: str, schema_id: int, encoding: str = "json", meta: dict | None = None
    ) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            cid = self._channel_ids[topic] = len(self._channel_ids) + 1
            if cid > 0xFFFF:
                raise ValueError("MCAP supports at most 65535 channels")
            self._worker.submit(self._file.channel, cid, topic, encoding, schema_id, meta or {})
        return cid

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"McapRecorder({self.path}) is closed")

    # -- Recorder protocol
    def log_design(self, table: Any, network_summary: Mapping | None) -> None:
        """Write ``/design/subsystem`` (one message per subsystem), ``/design/network``, the
        ``network`` metadata and the table as a parquet attachment."""
        self._check_open()
        summary = summary_scalars(network_summary)
        cols = design_columns(table)
        keys = [k for k in DESIGN_FIELDS if k in cols] + sorted(
            k for k in cols if k not in DESIGN_FIELDS
        )
        sid = self._schema(
            "design",
            "ddism_lab.DesignSubsystem",
            object_schema("ddism_lab.DesignSubsystem", {k: json_type(cols[k]) for k in keys}),
        )
        cid = self._channel(DESIGN_TOPIC, sid)
        lists = [[finite_or_none(v) for v in cols[k].tolist()] for k in keys]
        payload = [
            strict_json(dict(zip(keys, row, strict=True))).encode()
            for row in zip(*lists, strict=True)
        ]
        if payload:
            self._worker.submit(self._file.messages, [cid], [0] * len(payload), payload)
        ntypes = {k: json_type(np.asarray([v])) for k, v in summary.items()}
        nsid = self._schema(
            ("network", tuple(ntypes)),
            "ddism_lab.Network",
            object_schema("ddism_lab.Network", ntypes),
        )
        ncid = self._channel(NETWORK_TOPIC, nsid)
        self._worker.submit(self._file.messages, [ncid], [0], [strict_json(summary).encode()])
        self._worker.submit(
            self._file.metadata,
            "network",
            {k: v if isinstance(v, str) else strict_json(v) for k, v in summary.items()},
        )
        data = _parquet_bytes(table)
        if data is not None:
            self._worker.submit(
                self._file.attachment, "design.parquet", "application/vnd.apache.parquet", data
            )
        self._worker.submit(self._file.flush)

    def log_chunk(self, chunk: SimChunk) -> None:
        """Buffer a chunk; write every simulated second that is complete."""
        self._check_open()
        if len(chunk) and float(np.min(chunk.t)) < 0:
            raise ValueError("MCAP log times are unsigned: simulation time must be >= 0")
        for block in self._buf.push(chunk):
            self._emit(block)

    def _sim_channels(self, c: SimChunk, keys: tuple[str, ...], n: int, m: int) -> list[int]:
        enc = self._encoding
        if enc == "cdr":
            fields = state_fields(n, m)
            sfields = ["t", *keys]
            ssid = self._schema(
                ("state", n, m, "cdr"),
                "ddism_lab/msg/SubsystemState",
                ros2msg_schema(ros2_field_names(fields)),
                "ros2msg",
            )
            asid = self._schema(
                ("summary", keys, "cdr"),
                "ddism_lab/msg/NetworkSummary",
                ros2msg_schema(ros2_field_names(sfields)),
                "ros2msg",
            )
            smeta = {FIELDS_KEY: json.dumps(fields)}
            ameta = {FIELDS_KEY: json.dumps(sfields)}
        else:
            types = dict.fromkeys(state_fields(n, m), "number")
            ssid = self._schema(
                ("state", n, m),
                "ddism_lab.SubsystemState",
                object_schema("ddism_lab.SubsystemState", types, state_descriptions(n, m)),
            )
            atypes = dict.fromkeys(["t", *keys], "number")
            asid = self._schema(
                ("summary", keys),
                "ddism_lab.NetworkSummary",
                object_schema("ddism_lab.NetworkSummary", atypes, {"t": "simulation time (s)"}),
            )
            smeta = ameta = {}
        chans = [
            self._channel(state_topic(c.scenario, i), ssid, enc, smeta) for i in c.index.tolist()
        ]
        chans.append(self._channel(summary_topic(c.scenario), asid, enc, ameta))
        return chans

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
        chans = self._sim_channels(c, keys, n, m)
        self._worker.submit(self._write_block, c, keys, chans)

    def _write_block(self, c: SimChunk, keys: tuple[str, ...], chans: list[int]) -> None:
        """Encode one block and write it (in the writer thread); end the chunk after it."""
        enc = encode_cdr_batch if self._encoding == "cdr" else encode_json_batch
        self._file.messages(chans, time_ns(c.t).tolist(), enc(c, keys))
        self._file.flush()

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
