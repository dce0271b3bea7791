"""Read the run's log files back, including files cut short by a crash.

* :func:`read_mcap`: a complete ``run.mcap`` through :func:`mcap.reader.make_reader` (the summary
  and chunk indexes), a truncated one (no footer, e.g. the process was killed) through
  :class:`mcap.reader.NonSeekingReader` which yields every complete chunk (CRC-checked) and stops
  at the first incomplete record. ROS 2 CDR messages are decoded by ``mcap-ros2-support``.
* :func:`read_rrd`: a ``run.rrd`` through :class:`rerun.chunk.RrdReader` ``.stream()``, one
  pandas frame per entity; a crash-truncated file (whose last frame is cut, which makes
  ``RrdReader`` fail on the whole file) is read up to its last complete frame.

Neither reader raises on an empty, header-only, cut or garbage file (unless ``recover=False``):
the result is empty or partial and marked incomplete (``.complete`` False, ``.error`` the
reason).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ddism_lab.recorders.mcap_encoding import FIELDS_KEY

__all__ = [
    "McapMessage",
    "McapLog",
    "read_mcap",
    "mcap_is_complete",
    "read_rrd",
    "RrdFrames",
    "rrd_scalars",
    "rrd_complete_prefix",
]

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])


class McapMessage(NamedTuple):
    """One message: topic, times (ns), sequence and the decoded JSON object (or raw bytes)."""

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: Any


@dataclass
class McapLog:
    """What :func:`read_mcap` found.

    Attributes
    ----------
    messages : list of McapMessage
        In file order (for a recovered file: every message of every complete chunk).
    metadata : dict of str -> dict of str -> str
    attachments : dict of str -> bytes
    complete : bool
        Whether the file had its summary and footer (it was closed properly).
    error : str or None
        Why reading stopped early (truncated files), else None.
    """

    messages: list[McapMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = True
    error: str | None = None

    def topics(self) -> list[str]:
        """Topics in order of first appearance."""
        return list(dict.fromkeys(m.topic for m in self.messages))

    def frame(self, topic: str):
        """The messages of one topic as a pandas DataFrame (JSON fields + ``log_time``)."""
        import pandas as pd

        rows = [m for m in self.messages if m.topic == topic]
        df = pd.DataFrame.from_records([m.data for m in rows])
        df["log_time"] = np.array([m.log_time for m in rows], dtype=np.int64)
        return df

    def frames(self) -> dict[str, Any]:
        """Every topic's DataFrame."""
        return {t: self.frame(t) for t in self.topics()}


def mcap_is_complete(path: str | Path) -> bool:
    """Whether the file ends with the MCAP magic and a readable summary (closed properly).

    Never raises for a file that exists: empty, header-only, cut or garbage files are
    incomplete (``False``).
    """
    from mcap.reader import make_reader

    p = Path(path)
    if p.stat().st_size < 2 * len(_MAGIC):
        return False
    with open(p, "rb") as f:
        f.seek(-len(_MAGIC), 2)
        if f.read() != _MAGIC:
            return False
        f.seek(0)
        try:
            return make_reader(f).get_summary() is not None
        except Exception:  # noqa: BLE001 - anything unreadable is incomplete
            return False


def _slots_dict(obj: Any) -> dict[str, Any]:
    """A decoded ``mcap-ros2-support`` message (a ``__slots__`` class) as a dict."""
    return {
        k: _slots_dict(v) if hasattr(v, "__slots__") else v
        for k, v in ((k, getattr(obj, k)) for k in obj.__slots__)
    }


def _decoder(schema: Any, channel: Any, decode: bool, factory: Any) -> Any:
    """A function bytes -> dict for the channel's encoding (JSON, or ROS 2 CDR).

    CDR is decoded by ``mcap-ros2-support`` with the file's ``ros2msg`` schema; the field names
    are mapped back to the recorder's (``v`` -> ``V``) through the channel metadata
    ``ddism_lab.fields`` when present. Other encodings stay raw bytes.
    """
    if not decode:
        return lambda data: data
    if channel.message_encoding == "json":
        return json.loads
    if channel.message_encoding == "cdr" and schema is not None:
        dec = factory.decoder_for("cdr", schema)
        if dec is not None:
            original = channel.metadata.get(FIELDS_KEY)
            if original:
                names = json.loads(original)

                def decode_cdr(data: bytes) -> dict[str, Any]:
                    return dict(zip(names, _slots_dict(dec(data)).values(), strict=True))

                return decode_cdr
            return lambda data: _slots_dict(dec(data))
    return lambda data: data


def _guarded(it: Iterator, log: McapLog) -> Iterator:
    """Yield from ``it`` until it raises (truncation); record the reason."""
    try:
        yield from it
    except Exception as exc:  # noqa: BLE001 - end of the readable part of a truncated file
        if log.error is None:
            log.error = f"{type(exc).__name__}: {exc}"


def _collect(it: Iterator, log: McapLog, decode: bool) -> None:
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    decoders: dict[int, Any] = {}
    for schema, channel, msg in it:
        dec = decoders.get(channel.id)
        if dec is None:
            dec = decoders[channel.id] = _decoder(schema, channel, decode, factory)
        log.messages.append(
            McapMessage(channel.topic, msg.log_time, msg.publish_time, msg.sequence, dec(msg.data))
        )


def read_mcap(path: str | Path, *, recover: bool = True, decode: bool = True) -> McapLog:
    """Read every message, metadata record and attachment of an MCAP file.

    Parameters
    ----------
    path : path
        ``run.mcap``.
    recover : bool
        For a file without summary/footer (a crash), read it linearly and return what is complete
        (every complete chunk). With ``False`` such a file raises :class:`ValueError`.
        Empty, header-only, cut and garbage files never raise: they give an empty (or partial)
        log with ``complete=False`` and the reason in ``error``.
    decode : bool
        Decode messages into dicts: JSON, and ROS 2 CDR through ``mcap-ros2-support`` (the
        recorder's field names restored, ``logger.mcap.encoding=cdr``); else ``data`` holds the
        raw bytes.

    Returns
    -------
    McapLog
        ``complete`` tells which path was taken; ``error`` why a recovered read stopped.

    Raises
    ------
    ValueError
        If the file is incomplete and ``recover`` is False.
    """
    from mcap.reader import NonSeekingReader, make_reader

    p = Path(path)
    size = p.stat().st_size
    log = McapLog(complete=mcap_is_complete(p))
    if log.complete:
        try:
            with open(p, "rb") as f:
                reader = make_reader(f, validate_crcs=True)
                _collect(reader.iter_messages(log_time_order=False), log, decode)
                log.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
                log.attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
            return log
        except Exception as exc:  # noqa: BLE001 - a damaged file with an intact footer
            log = McapLog(complete=False, error=f"{type(exc).__name__}: {exc}")
    if not recover:
        raise ValueError(
            f"{p}: MCAP file is incomplete ({log.error or 'no summary/footer'}); use recover=True"
        )
    if size == 0:
        log.error = "empty file"
        return log
    with open(p, "rb") as f:
        head = f.read(len(_MAGIC))
    if head != _MAGIC[: len(head)] or len(head) < len(_MAGIC):
        log.error = (
            f"not an MCAP file ({size} bytes)"
            if head != _MAGIC[: len(head)]
            else f"header cut short ({size} bytes)"
        )
        return log
    with open(p, "rb") as f:
        it = NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)
        _collect(_guarded(it, log), log, decode)
    scratch = McapLog()  # the other passes end at the same point; keep the first reason
    with open(p, "rb") as f:
        for m in _guarded(NonSeekingReader(f).iter_metadata(), scratch):
            log.metadata[m.name] = dict(m.metadata)
    with open(p, "rb") as f:
        for a in _guarded(NonSeekingReader(f).iter_attachments(), scratch):
            log.attachments[a.name] = bytes(a.data)
    if log.error is None:  # read to the end without a footer
        log.error = "no summary/footer"
    elif log.error.endswith(": "):
        log.error = log.error[:-2] + " (the file ends inside a record)"
    return log


# ------------------------------------------------------------------------------ Rerun


def _column_to_pandas(col: Any):
    import pandas as pd

    try:
        return col.to_pandas()
    except Exception:  # noqa: BLE001 - e.g. tensor unions (BarChart) have no pandas block
        return pd.Series(col.to_pylist(), dtype=object)


def rrd_complete_prefix(data: bytes) -> int:
    """Length of the longest prefix of an ``.rrd`` byte string made of complete frames.

    A Rerun 0.41 file is a 12-byte ``RRF2`` header followed by frames ``(kind: u64, length: u64,
    payload)``; kind 0 ends the data (footer/manifest follow). A crash leaves a last, partial
    frame, which makes the file unreadable as a whole; the prefix before it is a valid
    (footer-less) recording. Best effort: the framing is Rerun's, not a public API.
    """
    import struct

    if data[:4] != b"RRF2":
        raise ValueError("not a Rerun RRF2 file")
    pos = 12
    while pos + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, pos)
        if kind == 0 or pos + 16 + length > len(data):
            break
        pos += 16 + length
    return pos


def _rrd_chunks(path: Path) -> list:
    from rerun.chunk import RrdReader

    return RrdReader(str(path)).stream().to_chunks()


class RrdFrames(dict):
    """What :func:`read_rrd` returns: entity path -> DataFrame, plus ``complete`` and ``error``.

    ``complete`` is True when the file was read whole and has Rerun's footer (the recorder
    closed it); ``error`` says why it is not (``None`` when complete).
    """

    complete: bool = True
    error: str | None = None


def read_rrd(
    path: str | Path,
    *,
    static: bool = False,
    entities: list[str] | None = None,
    recover: bool = True,
) -> RrdFrames:
    """Read a Rerun recording into one pandas DataFrame per entity.

    Parameters
    ----------
    path : path
        ``run.rrd``.
    static : bool
        Return the static data (topology, series names, bar charts, texts) instead of the
        time-indexed data.
    entities : list of str, optional
        Only these entity paths.
    recover : bool
        If the file cannot be read as a whole (a crash cut its last frame), read its complete
        frames (see :func:`rrd_complete_prefix`). Empty, header-only and garbage files then give
        an empty result marked incomplete instead of raising. With ``False`` an unreadable file
        raises :class:`ValueError`.

    Returns
    -------
    RrdFrames
        A dict keyed by entity path. Time-indexed frames have one column per timeline
        (``sim_time`` as ``timedelta64[ns]``, ``step``, ``subsystem``), sorted by them, and one
        column per component (e.g. ``Scalars:scalars``, each cell an array; see
        :func:`rrd_scalars`). ``.complete`` / ``.error`` tell whether the file was whole.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.

    Notes
    -----
    Uses ``RrdReader(path).stream()`` and arrow record batches; datafusion
    (``rerun-sdk[catalog]``) is not needed.
    """
    import pandas as pd

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(p)
    out = RrdFrames()
    chunks, out.error = _rrd_chunks_or_reason(p, recover)
    out.complete = out.error is None
    wanted = set(entities) if entities is not None else None
    parts: dict[str, list] = {}
    for chunk in chunks:
        ent = chunk.entity_path
        if ent.startswith("/__") or bool(chunk.is_static) != static:
            continue
        if wanted is not None and ent not in wanted:
            continue
        rb = chunk.to_record_batch()
        cols: dict[str, Any] = {}
        for name, fld in zip(rb.schema.names, rb.schema, strict=True):
            if (fld.metadata or {}).get(b"rerun:kind", b"") == b"control":
                continue
            cols[name] = _column_to_pandas(rb.column(name)).reset_index(drop=True)
        parts.setdefault(ent, []).append(pd.DataFrame(cols))
    for ent, frames in parts.items():
        df = pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
        keys = [k for k in ("step", "sim_time", "subsystem") if k in df.columns]
        if keys:
            df = df.sort_values(keys, kind="stable").reset_index(drop=True)
        out[ent] = df
    return out


def _read_chunks_quietly(p: Path) -> tuple[list, str | None]:
    """(chunks, None) or (chunks, "no footer") for a readable file; raises if unreadable."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        chunks = _rrd_chunks(p)
    footer = any("footer" in str(w.message) for w in caught)
    return chunks, ("no footer/manifest (not closed)" if footer else None)


def _rrd_chunks_or_reason(p: Path, recover: bool) -> tuple[list, str | None]:
    """The file's chunks and why it is incomplete (``None``: complete)."""
    import os
    import tempfile

    data = p.read_bytes()
    if len(data) < 12 or data[:4] != b"RRF2":
        reason = "empty file" if not data else f"not a Rerun RRF2 file ({len(data)} bytes)"
        if not recover:
            raise ValueError(f"{p}: {reason}")
        return [], reason
    try:
        return _read_chunks_quietly(p)
    except (RuntimeError, OSError, ValueError) as exc:
        if not recover:
            raise ValueError(f"{p}: unreadable Rerun file: {exc}") from exc
        whole_error = f"{type(exc).__name__}: {exc}"
    cut = rrd_complete_prefix(data)
    if cut <= 12:
        return [], f"no complete frame ({len(data)} bytes; {whole_error})"
    fd, tmp = tempfile.mkstemp(suffix=".rrd")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data[:cut])
        chunks, _ = _read_chunks_quietly(Path(tmp))
    except (RuntimeError, OSError, ValueError) as exc:
        return [], f"unreadable ({type(exc).__name__}: {exc})"
    finally:
        os.unlink(tmp)
    return chunks, f"cut short: read the complete frames ({cut} of {len(data)} bytes)"


def rrd_scalars(frame: Any, column: str = "Scalars:scalars") -> np.ndarray:
    """Stack a frame's ``Scalars`` cells into a (rows, series) float array."""
    cells = [np.asarray(v, dtype=np.float64) for v in frame[column]]
    return np.stack(cells) if cells else np.zeros((0, 0))
