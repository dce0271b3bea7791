"""Build the run's recorders from the ``logger`` config group.

``logger.kind`` selects what is written into the run directory::

    none   nothing (the default)
    rerun  run.rrd   (Rerun recording; optionally a live viewer)
    mcap   run.mcap  (JSON messages for Foxglove / any MCAP tool)
    all    both

Options live in a sub-section per recorder (``logger.rerun.*``, ``logger.mcap.*``),
``logger.decimate`` (also overridable per recorder) keeps only the samples whose integration step
is a multiple of it, and ``logger.process: true`` runs the recorders in a child process
(:class:`ProcessRecorder`): encoding and writing then overlap the simulation when a core is free
(at the price of ~1 s of CPU to start the child) and the files are completed even if the run is
killed. Unknown kinds and unknown or invalid options raise
:class:`ValueError` before anything starts.
"""

from __future__ import annotations

import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ddism_lab.recorders.base import FanOut, SimChunk
from ddism_lab.recorders.payload import (  # noqa: F401 - their former home, re-exported
    BinBuffer,
    concat_chunks,
    config_json,
    design_columns,
    edge_arrays,
    json_default,
    summary_scalars,
    time_ns,
)
from ddism_lab.util import to_plain as _plain

__all__ = [
    "LOGGER_KINDS",
    "RERUN_OPTIONS",
    "MCAP_OPTIONS",
    "make_recorder",
    "validate_logger_config",
    "ProcessRecorder",
    "time_ns",
    "design_columns",
    "edge_arrays",
    "summary_scalars",
    "json_default",
    "BinBuffer",
]

LOGGER_KINDS = ("none", "rerun", "mcap", "all")

#: Options of ``logger.rerun`` with their defaults.
RERUN_OPTIONS: dict[str, Any] = {
    "save": True,  # write <out_dir>/run.rrd
    "path": None,  # override the file name (relative to out_dir)
    "spawn": False,  # start a local viewer and stream to it
    "port": 9876,  # port of the spawned viewer
    "connect": None,  # gRPC url of a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy
    "flush_seconds": 5.0,  # send buffered samples at least every 5 simulated seconds ...
    "flush_rows": 5000,  # ... or as soon as this many samples are buffered
    "blueprint": True,  # send the default layout
    "max_graph_nodes": 200,  # draw the topology with at most this many nodes
    "max_graph_edges": 2000,  # ... and this many edges
    "decimate": None,  # None -> logger.decimate
}

#: Options of ``logger.mcap`` with their defaults.
MCAP_OPTIONS: dict[str, Any] = {
    "path": None,  # override the file name (relative to out_dir)
    "chunk_size": 1 << 20,  # uncompressed bytes per MCAP chunk (at most)
    "chunk_seconds": 1.0,  # and at most one simulated second per chunk (crash loss bound)
    "encoding": "json",  # json (JSON schema) | cdr (ros2msg float64 fields; ~5x cheaper)
    "writer": "foxglove",  # foxglove (foxglove-sdk, Rust) | mcap (the pure-Python mcap Writer)
    "compression": "zstd",  # zstd | lz4 | none
    "compression_level": 1,  # zstd level (1: fastest of the good ratios for JSON)
    "threaded": True,  # encode + compress + write in a background thread
    "queue_size": 2,  # batches waiting for the writer thread (memory / crash-loss bound)
    "decimate": None,  # None -> logger.decimate
}

_TOP_KEYS = {"kind", "decimate", "process", "rerun", "mcap"}


def _check_keys(section: str, given: Mapping, allowed: Mapping | set) -> None:
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ValueError(
            f"{section}: unknown option(s) {unknown}; valid options: {sorted(allowed)}"
        )


def _options(section: str, given: Any, defaults: dict[str, Any]) -> dict[str, Any]:
    given = dict(given or {})
    _check_keys(section, given, defaults)
    return {**defaults, **given}


def _decimate(value: Any, section: str) -> int:
    d = int(value)
    if d < 1 or d != value:
        raise ValueError(f"{section} must be a positive integer, got {value!r}")
    return d


def _own(value: Any, default: int, section: str) -> int:
    return default if value is None else _decimate(value, section)


def validate_logger_config(logger_cfg: Mapping | None) -> dict[str, Any]:
    """Check the ``logger`` group and fill in the defaults.

    Returns
    -------
    dict
        ``{"kind", "decimate", "process", "rerun": {...}, "mcap": {...}}`` with every option.

    Raises
    ------
    ValueError
        Naming the offending key (``logger.kind``, ``logger.mcap.chunksize``, ...).
    """
    cfg = dict(_plain(logger_cfg) or {})
    _check_keys("logger", cfg, _TOP_KEYS)
    kind = str(cfg.get("kind", "none")).lower()
    if kind not in LOGGER_KINDS:
        raise ValueError(
            f"logger.kind must be one of {', '.join(LOGGER_KINDS)}; got {cfg.get('kind')!r}"
        )
    decimate = _decimate(1 if cfg.get("decimate") is None else cfg["decimate"], "logger.decimate")
    rr = _options("logger.rerun", cfg.get("rerun"), RERUN_OPTIONS)
    mc = _options("logger.mcap", cfg.get("mcap"), MCAP_OPTIONS)
    rr["decimate"] = _own(rr["decimate"], decimate, "logger.rerun.decimate")
    mc["decimate"] = _own(mc["decimate"], decimate, "logger.mcap.decimate")
    if kind in ("rerun", "all") and not (rr["save"] or rr["spawn"] or rr["connect"]):
        raise ValueError(
            "logger.rerun: nothing to record to (save: false, spawn: false, connect: null)"
        )
    if str(mc["compression"]).lower() not in ("zstd", "lz4", "none", ""):
        raise ValueError(
            f"logger.mcap.compression must be one of zstd, lz4, none; got {mc['compression']!r}"
        )
    if mc["encoding"] not in ("json", "cdr"):
        raise ValueError(f"logger.mcap.encoding must be one of json, cdr; got {mc['encoding']!r}")
    process = cfg.get("process", False)
    if not isinstance(process, bool):
        raise ValueError(f"logger.process must be true or false, got {process!r}")
    return {"kind": kind, "decimate": decimate, "process": process, "rerun": rr, "mcap": mc}


def make_recorder(
    logger_cfg: Mapping | None,
    *,
    out_dir: str | Path,
    run_id: str,
    config: Mapping | None = None,
    version: str = "",
) -> FanOut:
    """Build the recorders selected by ``logger.kind``, wrapped in a :class:`FanOut`.

    Parameters
    ----------
    logger_cfg : mapping or None
        The ``logger`` config group: ``kind`` (none|rerun|mcap|all), optional ``decimate``,
        ``process`` and the ``rerun`` / ``mcap`` option sections (see :data:`RERUN_OPTIONS`,
        :data:`MCAP_OPTIONS`). ``None`` means ``kind: none``.
    out_dir : path
        The run directory (created if missing); files are ``run.rrd`` and ``run.mcap``.
    run_id : str
        The run's id: the Rerun recording id and an MCAP metadata field.
    config : mapping, optional
        The composed config, stored in the files (MCAP metadata, a Rerun text document).
    version : str
        The package version, stored alongside.

    Returns
    -------
    FanOut
        A context manager / recorder forwarding to every selected recorder (empty for
        ``none``). With ``logger.process: true`` it holds one :class:`ProcessRecorder` that
        runs the recorders in a child process.

    Raises
    ------
    ValueError
        For an unknown ``logger.kind`` or unknown / invalid options (checked here, before any
        process starts or file is created).
    """
    spec = validate_logger_config(logger_cfg)
    if spec["kind"] == "none":
        return FanOut([])
    plain_config = _plain(config) if config is not None else None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if spec["process"]:
        try:
            return FanOut(
                [
                    ProcessRecorder(
                        {**spec, "process": False},
                        out_dir=out,
                        run_id=run_id,
                        config=plain_config,
                        version=version,
                    )
                ]
            )
        except OSError as exc:  # pragma: no cover - no interpreter to start
            import warnings

            warnings.warn(
                f"logger.process: cannot start the recorder process ({exc}); recording in-process",
                RuntimeWarning,
                stacklevel=2,
            )
    return FanOut(_build(spec, out, run_id, plain_config, version))


def _build(spec: dict, out: Path, run_id: str, config: Any, version: str) -> list:
    """Construct the recorders of a validated spec in this process."""
    rr_opts, mc_opts = spec["rerun"], spec["mcap"]
    recorders: list = []
    try:
        if spec["kind"] in ("rerun", "all"):
            from ddism_lab.recorders.rerun_recorder import RerunRecorder

            path = out / (rr_opts["path"] or "run.rrd") if rr_opts["save"] else None
            recorders.append(
                RerunRecorder(
                    run_id=run_id,
                    path=path,
                    spawn=bool(rr_opts["spawn"]),
                    port=int(rr_opts["port"]),
                    connect=rr_opts["connect"],
                    flush_seconds=float(rr_opts["flush_seconds"]),
                    flush_rows=int(rr_opts["flush_rows"]),
                    blueprint=bool(rr_opts["blueprint"]),
                    max_graph_nodes=int(rr_opts["max_graph_nodes"]),
                    max_graph_edges=int(rr_opts["max_graph_edges"]),
                    decimate=int(rr_opts["decimate"]),
                    config=config,
                    version=version,
                )
            )
        if spec["kind"] in ("mcap", "all"):
            from ddism_lab.recorders.mcap_recorder import McapRecorder

            recorders.append(
                McapRecorder(
                    out / (mc_opts["path"] or "run.mcap"),
                    run_id=run_id,
                    chunk_size=int(mc_opts["chunk_size"]),
                    chunk_seconds=float(mc_opts["chunk_seconds"]),
                    encoding=str(mc_opts["encoding"]),
                    writer=str(mc_opts["writer"]),
                    compression=str(mc_opts["compression"]),
                    compression_level=int(mc_opts["compression_level"]),
                    threaded=bool(mc_opts["threaded"]),
                    queue_size=int(mc_opts["queue_size"]),
                    decimate=int(mc_opts["decimate"]),
                    config=config,
                    version=version,
                )
            )
    except BaseException:
        FanOut(recorders).close()  # do not leak a half-built set
        raise
    return recorders


# ---------------------------------------------------------------------------------------------
# Running the recorders in a child process.

_CHILD_CODE = "from ddism_lab.recorders.factory import _child_main; _child_main()"


def _frame(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return struct.pack("<Q", len(data)) + data


def _read_frame(stream: Any) -> Any:
    """Read one length-prefixed pickle; None at end of stream (or a cut frame)."""
    head = _read_exact(stream, 8)
    if head is None:
        return None
    body = _read_exact(stream, struct.unpack("<Q", head)[0])
    return None if body is None else pickle.loads(body)


def _read_exact(stream: Any, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        part = stream.read(n - len(buf))
        if not part:
            return None
        buf += part
    return bytes(buf)


class ProcessRecorder:
    """Run the recorders of a validated ``logger`` spec in a child Python process.

    The caller only pickles each chunk into a pipe (a copy: the caller's arrays may be reused
    at once); encoding, compression and writing run in the child, on another core, so they
    overlap the simulation instead of adding to it. The child is a plain
    ``python -c "..."`` (no ``multiprocessing``: nothing of the caller's ``__main__`` is
    re-imported, and it works from daemonic worker processes).

    Crash safety: if this process dies (even ``SIGKILL``), the child reads end-of-file, closes
    its recorders and so still writes complete ``run.mcap`` / ``run.rrd`` files with everything
    received. Errors in the child are raised here (``RuntimeError`` with the child's traceback)
    at the next call or at :meth:`close`.

    Parameters
    ----------
    spec : dict
        Output of :func:`validate_logger_config` (with ``process: False``).
    out_dir : path
    run_id : str
    config : mapping, optional
    version : str
    """

    def __init__(
        self, spec: dict, *, out_dir: Path, run_id: str, config: Any = None, version: str = ""
    ) -> None:
        env = dict(os.environ)
        paths = [p for p in sys.path if p]
        if env.get("PYTHONPATH"):
            paths.append(env["PYTHONPATH"])
        env["PYTHONPATH"] = os.pathsep.join(paths)
        self._proc = subprocess.Popen(  # noqa: S603 - fixed code, this interpreter
            [sys.executable, "-c", _CHILD_CODE],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            close_fds=True,
        )
        self._closed = False
        self._error: str | None = None
        self._pipe_error: BaseException | None = None
        # Frames are pickled by the caller (a copy) and written by a pump thread, so the caller
        # never waits for the child (e.g. while it starts: importing rerun takes ~1 s).
        self._outbox: queue.Queue = queue.Queue(maxsize=256)
        self._pump = threading.Thread(target=self._run_pump, name="recorder-pump", daemon=True)
        self._pump.start()
        self._send(("init", spec, str(out_dir), run_id, config, version))

    # -- plumbing
    def _run_pump(self) -> None:
        assert self._proc.stdin is not None
        while True:
            frame = self._outbox.get()
            if frame is None:
                break
            if self._pipe_error is not None:
                continue
            try:
                self._proc.stdin.write(frame)
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                self._pipe_error = exc
        try:
            self._proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass

    def _send(self, msg: tuple) -> None:
        self._poll()
        if self._pipe_error is not None:
            self._proc.wait()
            self._raise_child_error()
            raise RuntimeError(
                f"recorder process exited (code {self._proc.returncode}); see its stderr"
            ) from self._pipe_error
        self._outbox.put(_frame(msg))

    def _poll(self) -> None:
        """Pick up an error report of the child without blocking (POSIX pipes)."""
        if os.name != "posix" or self._proc.stdout is None:
            return
        import select

        while select.select([self._proc.stdout], [], [], 0)[0]:
            msg = _read_frame(self._proc.stdout)
            if msg is None:
                break
            self._note(msg)
            if msg[0] != "error":
                break
        self._raise_child_error()

    def _note(self, msg: tuple) -> None:
        if msg[0] in ("error", "closed", "synced") and msg[1] and self._error is None:
            self._error = msg[1]

    def _raise_child_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError(f"recorder process failed:\n{err}")

    def _wait_for(self, kind: str) -> None:
        assert self._proc.stdout is not None
        while True:
            msg = _read_frame(self._proc.stdout)
            if msg is None:
                return
            self._note(msg)
            if msg[0] == kind:
                return

    # -- Recorder protocol
    def log_design(self, table: Any, network_summary: Any) -> None:
        """Forward the design (pickled) to the child."""
        self._check_open()
        self._send(("log_design", table, network_summary))

    def log_chunk(self, chunk: SimChunk) -> None:
        """Forward a chunk (pickled, i.e. copied) to the child."""
        self._check_open()
        self._send(("log_chunk", chunk))

    def flush(self) -> None:
        """Wait until the child has processed everything sent so far."""
        self._check_open()
        self._send(("sync",))
        self._wait_for("synced")
        self._raise_child_error()

    def close(self) -> None:
        """Ask the child to close its recorders, wait for it; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._outbox.put(_frame(("close",)))
            self._outbox.put(None)  # the pump closes stdin after the last frame
            self._wait_for("closed")
            self._pump.join()
        finally:
            code = self._proc.wait()
            if self._proc.stdout is not None:
                self._proc.stdout.close()
        self._raise_child_error()
        if code != 0:
            raise RuntimeError(f"recorder process exited with code {code}; see its stderr")

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("ProcessRecorder is closed")


def _child_main() -> None:
    """Entry point of the recorder process: read framed pickles on stdin, reply on stdout."""
    import queue
    import threading
    import traceback

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # the real stdout is the reply channel
    inbox: queue.Queue = queue.Queue(maxsize=8)

    def reader() -> None:
        try:
            while True:
                msg = _read_frame(inp)
                if msg is None:
                    break
                inbox.put(msg)
        finally:
            inbox.put(None)  # end of stream: the caller closed the pipe or died

    def reply(msg: tuple) -> None:
        try:
            out.write(_frame(msg))
            out.flush()
        except (BrokenPipeError, OSError):
            pass  # the caller is gone; keep writing the files

    threading.Thread(target=reader, name="recorder-inbox", daemon=True).start()
    rec: FanOut | None = None
    error: str | None = None
    while True:
        msg = inbox.get()
        if msg is None or msg[0] == "close":
            close_error = None
            if rec is not None:
                try:
                    rec.close()
                except BaseException:  # noqa: BLE001 - reported to the caller
                    close_error = traceback.format_exc()
            reply(("closed", close_error))  # an earlier error was already reported
            return
        op = msg[0]
        if op == "sync":
            reply(("synced", None))
            continue
        if error is not None:
            continue  # failed: drain until close
        try:
            if op == "init":
                _, spec, out_dir, run_id, config, version = msg
                rec = FanOut(_build(spec, Path(out_dir), run_id, config, version))
            elif op == "log_design" and rec is not None:
                rec.log_design(msg[1], msg[2])
            elif op == "log_chunk" and rec is not None:
                rec.log_chunk(msg[1])
        except BaseException:  # noqa: BLE001 - reported to the caller
            error = traceback.format_exc()
            reply(("error", error))
