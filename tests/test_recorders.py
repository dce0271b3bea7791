"""Recorders: Rerun (.rrd) and MCAP files read back exactly, crash recovery, fan-out, factory."""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ddism_lab.recorders import FanOut, SimChunk
from ddism_lab.recorders.factory import LOGGER_KINDS, make_recorder, time_ns
from ddism_lab.recorders.mcap_recorder import DESIGN_TOPIC, McapRecorder, state_topic
from ddism_lab.recorders.recovery import (
    mcap_is_complete,
    read_mcap,
    read_rrd,
    rrd_scalars,
)
from ddism_lab.recorders.rerun_recorder import RerunRecorder

SCENARIOS = ("iss_only", "ism")
INDEX = np.array([0, 5, 11])
N_SUB = 12
DT = 1e-3
SIZES = (97, 250, 13, 301, 180, 64, 295)  # irregular chunk lengths, 1200 steps = 1.2 s


def _stream(seed: int = 0, *, nonfinite: bool = False) -> list[SimChunk]:
    """Synthetic chunks for 2 scenarios, interleaved, 3 representatives, n=2, m=1."""
    rng = np.random.default_rng(seed)
    out: list[SimChunk] = []
    start = dict.fromkeys(SCENARIOS, 0)
    for size in SIZES:
        for sc in SCENARIOS:
            step = np.arange(start[sc], start[sc] + size, dtype=np.int64)
            start[sc] += size
            x = rng.standard_normal((size, 3, 2)) * 10.0 ** rng.integers(-8, 8, (size, 3, 2))
            c = SimChunk(
                scenario=sc,
                t=step * DT,
                step=step,
                index=INDEX.copy(),
                x=x,
                sigma=rng.standard_normal((size, 3, 1)),
                u=rng.standard_normal((size, 3, 1)),
                aggregates={
                    "V": rng.random(size) * 1e-3,
                    "norm_x": rng.random(size),
                    "max_abs_sigma": rng.random(size),
                    "u_norm": rng.random(size),
                },
            )
            out.append(c)
    if nonfinite:
        out[0].x[3, 1, 0] = np.nan
        out[0].sigma[4, 2, 0] = np.inf
    return out


def _expected(chunks: list[SimChunk], scenario: str) -> SimChunk:
    parts = [c for c in chunks if c.scenario == scenario]
    return SimChunk(
        scenario,
        np.concatenate([c.t for c in parts]),
        np.concatenate([c.step for c in parts]),
        parts[0].index,
        np.concatenate([c.x for c in parts]),
        np.concatenate([c.sigma for c in parts]),
        np.concatenate([c.u for c in parts]),
        {k: np.concatenate([c.aggregates[k] for c in parts]) for k in parts[0].aggregates},
    )


def _design() -> tuple[pa.Table, dict]:
    i = np.arange(N_SUB)
    rng = np.random.default_rng(1)
    table = pa.table(
        {
            "i": i,
            "status": ["ok"] * (N_SUB - 1) + ["sdp_infeasible"],
            "verified": [True] * (N_SUB - 1) + [False],
            "alpha1": rng.random(N_SUB),
            "alpha2": rng.random(N_SUB) + 1,
            "rho": rng.random(N_SUB),
            "kappa_i": np.full(N_SUB, 1.0),
            "mu_i": np.full(N_SUB, 1.0),
            "Theta": rng.random(N_SUB),
            "Xi": np.r_[rng.random(N_SUB - 1), np.nan],
            "K": pa.FixedSizeListArray.from_arrays(pa.array(rng.random(2 * N_SUB)), 2),
        }
    )
    summary = {
        "name": "ring",
        "n_subsystems": N_SUB,
        "kind": "ring",
        "n_edges": N_SUB,
        "edges": (i, np.roll(i, 1), np.full(N_SUB, 0.01)),
        "certified": True,
        "kappa": 0.42,
        "alpha1": 0.1,
        "alpha2": 2.0,
    }
    return table, summary


def _write_all(
    tmp: Path, chunks: list[SimChunk], *, process: bool = False, **mcap_opts
) -> tuple[Path, Path]:
    table, summary = _design()
    cfg = {
        "kind": "all",
        "process": process,
        "rerun": {"flush_seconds": 0.25, "flush_rows": 100},
        "mcap": {"chunk_seconds": 0.25, "chunk_size": 8192, **mcap_opts},
    }
    with make_recorder(
        cfg, out_dir=tmp, run_id="run-1", config={"seed": 3, "sim": {"dt": DT}}, version="9.9"
    ) as rec:
        rec.log_design(table, summary)
        for c in chunks:
            rec.log_chunk(c)
    return tmp / "run.rrd", tmp / "run.mcap"


@pytest.fixture(scope="module", params=["json", "cdr", "json-process", "cdr-mcapwriter"])
def written(request, tmp_path_factory):
    """Both files of one run: in-process (JSON or CDR MCAP), through the recorder process, or
    with the pure-Python ``mcap`` writer instead of foxglove-sdk's."""
    tmp = tmp_path_factory.mktemp(f"rec_{request.param}")
    chunks = _stream()
    encoding, _, variant = request.param.partition("-")
    opts = {"writer": "mcap"} if variant == "mcapwriter" else {}
    rrd, mcap_path = _write_all(
        tmp, chunks, process=variant == "process", encoding=encoding, **opts
    )
    return chunks, rrd, mcap_path


# ---------------------------------------------------------------------------- MCAP


_ROS2_FIELD = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")  # ROS 2 interface rules
_VALIDATORS: dict[bytes, object] = {}


def _validate_json(schema_data: bytes, doc: dict) -> None:
    """``doc`` against its channel's JSON schema (jsonschema, draft 2020-12).

    The schemas give one type per field (Foxglove's parser takes no type lists); the project's
    documented convention is that ``null`` stands for a non-finite number, so a null is accepted
    exactly where the schema says ``number`` and everything else is validated as is.
    """
    import jsonschema

    v = _VALIDATORS.get(schema_data)
    if v is None:
        schema = json.loads(schema_data)
        jsonschema.Draft202012Validator.check_schema(schema)
        v = _VALIDATORS[schema_data] = jsonschema.Draft202012Validator(schema)
    props = v.schema["properties"]
    assert set(doc) <= set(props), set(doc) - set(props)
    for k, val in doc.items():
        if val is None:
            assert props[k]["type"] == "number", (k, props[k])
    v.validate({k: val for k, val in doc.items() if val is not None})


def _decode(schema, channel, data: bytes, factory) -> dict:
    """Decode with the file's own schema: JSON (validated against it), or CDR through
    ``mcap-ros2-support``'s ``factory`` (one per file: it caches by schema id), which enforces
    the ROS 2 field-name rules."""
    if channel.message_encoding == "json":
        assert schema.encoding == "jsonschema"
        doc = json.loads(data)
        _validate_json(schema.data, doc)
        return doc
    assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg"
    lines = schema.data.decode().splitlines()
    assert all(_ROS2_FIELD.match(line.split()[1]) for line in lines), lines
    msg = factory.decoder_for("cdr", schema)(data)
    names = json.loads(channel.metadata["ddism_lab.fields"])  # the recorder's own names
    return dict(zip(names, (getattr(msg, k) for k in msg.__slots__), strict=True))


def _mcap_by_topic(path: Path) -> dict[str, list[dict]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f, validate_crcs=True).iter_messages():
            d = _decode(schema, channel, msg.data, factory)
            d["_log_time"] = msg.log_time
            d["_publish_time"] = msg.publish_time
            out.setdefault(channel.topic, []).append(d)
    return out


def test_mcap_reads_back_exactly(written):
    chunks, _, path = written
    assert mcap_is_complete(path)
    by = _mcap_by_topic(path)
    for sc in SCENARIOS:
        exp = _expected(chunks, sc)
        for r, i in enumerate(INDEX):
            rows = by[state_topic(sc, i)]
            assert len(rows) == len(exp.t)
            assert np.array_equal([d["t"] for d in rows], exp.t)
            assert np.array_equal([d["_log_time"] for d in rows], time_ns(exp.t))
            assert np.array_equal([d["_publish_time"] for d in rows], time_ns(exp.t))
            got_x = np.array([[d["x1"], d["x2"]] for d in rows])
            assert np.array_equal(got_x, exp.x[:, r, :])
            assert np.array_equal([d["sigma1"] for d in rows], exp.sigma[:, r, 0])
            assert np.array_equal([d["u1"] for d in rows], exp.u[:, r, 0])
        rows = by[f"/{sc}/network/summary"]
        for key in ("V", "norm_x", "max_abs_sigma", "u_norm"):
            assert np.array_equal([d[key] for d in rows], exp.aggregates[key])
    table, summary = _design()
    design = by[DESIGN_TOPIC]
    assert [d["i"] for d in design] == list(range(N_SUB))
    for key in ("alpha1", "alpha2", "rho", "Theta"):
        assert np.array_equal([d[key] for d in design], table.column(key).to_numpy())
    xi = np.array([np.nan if d["Xi"] is None else d["Xi"] for d in design])
    assert np.array_equal(xi, table.column("Xi").to_numpy(), equal_nan=True)
    assert [d["status"] for d in design] == table.column("status").to_pylist()
    assert [d["verified"] for d in design] == table.column("verified").to_pylist()
    assert by["/design/network"][0]["kappa"] == summary["kappa"]


def test_mcap_metadata_attachment_and_schemas(written):
    from mcap.reader import make_reader

    _, _, path = written
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        att = {a.name: a for a in reader.iter_attachments()}
        summary = reader.get_summary()
    assert meta["ddism_lab"]["run_id"] == "run-1"
    assert meta["ddism_lab"]["version"] == "9.9"
    assert json.loads(meta["ddism_lab"]["config"]) == {"seed": 3, "sim": {"dt": DT}}
    assert meta["network"]["name"] == "ring"
    got = pq.read_table(io.BytesIO(att["design.parquet"].data))
    ref = _design()[0]
    assert got.column_names == ref.column_names
    assert got.drop_columns(["K"]).to_pandas().equals(ref.drop_columns(["K"]).to_pandas())
    assert got.column("K").to_pylist() == ref.column("K").to_pylist()
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        if ch.message_encoding == "json":  # the design topics always, the sim ones by default
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            assert doc["type"] == "object" and doc["properties"]  # Foxglove plots these by path
            # Foxglove's parseJsonSchema accepts one type per field (no ["number", "null"]).
            for prop in doc["properties"].values():
                assert prop["type"] in ("boolean", "string", "number", "integer")
        else:
            assert ch.message_encoding == "cdr" and schema.encoding == "ros2msg"
            assert schema.data.decode().startswith("float64 t\n")
    # Crash-loss bound: no chunk of simulated data spans more than chunk_seconds.
    for ci in summary.chunk_indexes:
        assert ci.message_end_time - ci.message_start_time < 0.25e9
        assert ci.compression == "zstd"
    assert summary.statistics.message_count == sum(
        summary.statistics.channel_message_counts.values()
    )


def test_mcap_file_is_valid_for_an_independent_reader(written):
    """The Rust ``mcap`` crate (through rerun's MCAP importer) parses the summary and messages."""
    from mcap.reader import make_reader
    from rerun.chunk import McapReader

    _, _, path = written
    info = McapReader(str(path)).info()
    with open(path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    assert info.summary_source == "embedded" and info.statistics_present
    assert info.message_count == stats.message_count
    assert info.chunks.count == stats.chunk_count
    assert info.channel_count == stats.channel_count
    assert (info.attachment_count, info.metadata_count) == (1, 2)


def test_mcap_cdr_decodes_with_an_independent_ros2_decoder(tmp_path):
    """rerun's Rust ROS 2 reflection decoder reads the CDR channels with the exact values."""
    from rerun.chunk import McapReader

    chunks = _stream()[:4]
    rec = McapRecorder(tmp_path / "run.mcap", encoding="cdr", threaded=False)
    for c in chunks:
        rec.log_chunk(c)
    rec.close()
    exp = _expected(chunks, "ism")
    rows = []
    for ch in McapReader(str(tmp_path / "run.mcap"), decoders=["ros2_reflection"]).stream():
        if ch.entity_path == state_topic("ism", 5) and not ch.is_static:
            col = ch.to_record_batch().column("ddism_lab.msg.SubsystemState:message")
            rows += [cell[0] for cell in col.to_pylist()]
    rows.sort(key=lambda d: d["t"])
    assert np.array_equal([[d["x1"], d["x2"]] for d in rows], exp.x[:, 1, :])
    assert np.array_equal([d["u1"] for d in rows], exp.u[:, 1, 0])


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_mcap_other_compressions(compression, tmp_path):
    chunks = _stream()[:4]
    rec = McapRecorder(tmp_path / "run.mcap", compression=compression, threaded=False)
    for c in chunks:
        rec.log_chunk(c)
    rec.close()
    by = _mcap_by_topic(tmp_path / "run.mcap")
    exp = _expected(chunks, "iss_only")
    assert np.array_equal([d["sigma1"] for d in by[state_topic("iss_only", 0)]], exp.sigma[:, 0, 0])


def test_mcap_nonfinite_values_are_json_null(tmp_path):
    chunks = _stream(nonfinite=True)
    rec = McapRecorder(tmp_path / "run.mcap", threaded=False)
    for c in chunks:
        rec.log_chunk(c)
    rec.close()
    log = read_mcap(tmp_path / "run.mcap", decode=False)
    raw = b"".join(m.data for m in log.messages)
    assert b"nan" not in raw.lower() and b"inf" not in raw.lower()
    rows = [json.loads(m.data) for m in log.messages if m.topic == state_topic("iss_only", 5)]
    assert rows[3]["x1"] is None
    assert all(isinstance(v, int | float) for r in rows[4:] for v in r.values())


def test_mcap_writer_falls_back_to_the_mcap_package(tmp_path, monkeypatch):
    """Without foxglove-sdk the pure-Python mcap Writer writes the same messages."""
    import contextlib
    import sys

    chunks = _stream()[:4]
    paths = {}
    for writer in ("foxglove", "fallback"):
        expect = contextlib.nullcontext()
        if writer == "fallback":
            monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove -> ImportError
            expect = pytest.warns(RuntimeWarning, match="foxglove-sdk not importable")
        path = tmp_path / f"{writer}.mcap"
        with expect:
            rec = McapRecorder(path, threaded=False)
        assert rec.writer == ("mcap" if writer == "fallback" else "foxglove")
        for c in chunks:
            rec.log_chunk(c)
        rec.close()
        paths[writer] = path
    a, b = (_mcap_by_topic(p) for p in paths.values())
    assert a == b


def _messages_in_chunks_before(path: Path, cut: int) -> int:
    """Number of messages in the chunks of ``path`` that end at or before byte ``cut``."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    n = 0
    with open(path, "rb") as f:
        for ci in make_reader(f).get_summary().chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= cut:
                f.seek(ci.chunk_start_offset + 9)  # opcode + record length
                chunk = Chunk.read(ReadDataStream(f))
                n += sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    return n


def test_truncated_mcap_recovers_every_complete_chunk(written, tmp_path):
    _, _, path = written
    full = read_mcap(path)
    assert full.complete and full.error is None
    data = path.read_bytes()
    for frac in (0.3, 0.6, 0.9):
        cut = int(len(data) * frac)
        broken = tmp_path / f"cut{frac}.mcap"
        broken.write_bytes(data[:cut])
        assert not mcap_is_complete(broken)
        with pytest.raises(ValueError, match="incomplete"):
            read_mcap(broken, recover=False)
        got = read_mcap(broken)
        assert not got.complete and got.error is not None
        # Exactly the messages of every chunk completely written before the cut ...
        assert len(got.messages) == _messages_in_chunks_before(path, cut) > 0
        # ... and they are a prefix of the originals, equal field by field.
        assert got.messages == full.messages[: len(got.messages)]
        # The metadata (config) is written first and survives.
        assert got.metadata["ddism_lab"]["run_id"] == "run-1"


def test_mcap_copies_input_arrays_before_the_writer_thread_runs(tmp_path):
    chunks = _stream()
    keep = [c.x.copy() for c in chunks]
    rec = McapRecorder(tmp_path / "run.mcap", threaded=True, chunk_seconds=0.0)
    for c in chunks:
        rec.log_chunk(c)
        c.x[...] = -1.0  # a simulator reusing its buffer
    rec.close()
    for c, x in zip(chunks, keep, strict=True):
        c.x[...] = x
    by = _mcap_by_topic(tmp_path / "run.mcap")
    exp = _expected(chunks, "ism")
    got = np.array([[d["x1"], d["x2"]] for d in by[state_topic("ism", 11)]])
    assert np.array_equal(got, exp.x[:, 2, :])


# ---------------------------------------------------------------------------- Rerun


def test_rerun_reads_back_exactly(written):
    from rerun.chunk import RrdReader

    chunks, path, _ = written
    reader = RrdReader(str(path))
    (entry,) = reader.recordings()
    assert entry.application_id == "ddism_lab" and entry.recording_id == "run-1"
    assert reader.blueprints()  # the default layout is in the file
    frames = read_rrd(path)
    for sc in SCENARIOS:
        exp = _expected(chunks, sc)
        for r, i in enumerate(INDEX):
            for name, arr in (("state", exp.x), ("sigma", exp.sigma), ("input", exp.u)):
                f = frames[f"/{sc}/subsystem/{i}/{name}"]
                assert np.array_equal(f["step"].to_numpy(), exp.step)
                ns = f["sim_time"].to_numpy().astype("timedelta64[ns]").astype(np.int64)
                assert np.array_equal(ns, time_ns(exp.t))
                assert np.array_equal(rrd_scalars(f), arr[:, r, :])
        for key in ("V", "norm_x", "max_abs_sigma", "u_norm"):
            f = frames[f"/{sc}/network/{key}"]
            assert np.array_equal(rrd_scalars(f)[:, 0], exp.aggregates[key])
        logv = rrd_scalars(frames[f"/{sc}/network/log10_V"])[:, 0]
        assert np.allclose(logv, np.log10(exp.aggregates["V"]))
    table, _ = _design()
    for key in ("alpha1", "alpha2", "rho", "Theta", "Xi"):
        f = frames[f"/design/{key}"]
        assert np.array_equal(f["subsystem"].to_numpy(), np.arange(N_SUB))
        assert np.array_equal(rrd_scalars(f)[:, 0], table.column(key).to_numpy(), equal_nan=True)
    status = frames["/design/status"]
    assert status["TextLog:text"].map(lambda v: v[0]).tolist() == table.column("status").to_pylist()


def test_rerun_static_topology_and_names(written):
    _, path, _ = written
    static = read_rrd(path, static=True)
    topo = static["/topology"]
    assert list(topo["GraphNodes:node_ids"][0]) == [str(i) for i in range(N_SUB)]
    edges = list(topo["GraphEdges:edges"][0])
    assert len(edges) == N_SUB and edges[0] == {"first": "11", "second": "0"}
    names = static["/ism/subsystem/5/state"]["SeriesLines:names"][0]
    assert list(names) == ["x1[5]", "x2[5]"]
    assert "/design/bars/alpha1" in static
    assert "seed" in static["/run/config"]["TextDocument:text"][0][0]


def test_truncated_rrd_reads_complete_frames(written, tmp_path):
    _, path, _ = written
    full = read_rrd(path)
    data = path.read_bytes()
    broken = tmp_path / "cut.rrd"
    broken.write_bytes(data[: int(len(data) * 0.6)])
    got = read_rrd(broken)
    assert full.complete and full.error is None
    assert not got.complete and "cut short" in got.error
    assert got and len(got) <= len(full)
    assert sum(map(len, got.values())) < sum(map(len, full.values()))
    for ent, f in got.items():
        ref = full[ent]
        assert len(f) <= len(ref)
        if "Scalars:scalars" in f.columns:  # a prefix of the complete recording
            assert np.array_equal(rrd_scalars(f), rrd_scalars(ref)[: len(f)], equal_nan=True)


def _bad_files(tmp: Path, good: Path) -> dict[str, Path]:
    """Empty, 3-byte, 12-byte, header-only, cut and random files beside a good one."""
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    files = {
        "empty": b"",
        "3 bytes": data[:3],
        "12 bytes": data[:12],
        "12 zero bytes": bytes(12),
        "header only": data[:40],
        "cut in the middle": data[: len(data) // 2],
        "last byte missing": data[:-1],
        "random": rng.bytes(4096),
        "magic then random": data[:8] + rng.bytes(4096),
    }
    out = {}
    for name, blob in files.items():
        p = tmp / f"{name.replace(' ', '_')}{good.suffix}"
        p.write_bytes(blob)
        out[name] = p
    return out


def test_mcap_readers_never_crash_on_bad_files(written, tmp_path):
    _, _, path = written
    full = read_mcap(path)
    for name, p in _bad_files(tmp_path, path).items():
        assert not mcap_is_complete(p), name
        log = read_mcap(p)
        assert not log.complete and log.error, name
        assert log.messages == full.messages[: len(log.messages)], name
        if name in ("empty", "3 bytes", "12 bytes", "12 zero bytes", "random"):
            assert log.messages == [] and log.metadata == {}, name
        with pytest.raises(ValueError, match="incomplete"):
            read_mcap(p, recover=False)
    assert "empty" in read_mcap(tmp_path / "empty.mcap").error
    assert "not an MCAP file" in read_mcap(tmp_path / "random.mcap").error


def test_read_rrd_never_crashes_on_bad_files(written, tmp_path):
    _, path, _ = written
    full = read_rrd(path)
    for name, p in _bad_files(tmp_path, path).items():
        got = read_rrd(p)
        assert not got.complete and got.error, name
        for ent, f in got.items():
            assert len(f) <= len(full[ent]), (name, ent)
        if name in ("empty", "3 bytes", "12 bytes", "12 zero bytes", "random", "header only"):
            assert got == {}, name
        with pytest.raises(ValueError):
            read_rrd(p, recover=False) if name != "last byte missing" else read_rrd(
                tmp_path / "random.rrd", recover=False
            )
    assert read_rrd(tmp_path / "empty.rrd").error == "empty file"


def test_mcap_metadata_is_strict_json(tmp_path):
    """Non-finite numbers are null in the config metadata and every JSON message."""
    table, summary = _design()
    summary = {**summary, "kappa": float("nan"), "alpha2": float("inf")}
    rec = McapRecorder(
        tmp_path / "run.mcap",
        threaded=False,
        config={"sim": {"divergence_threshold": float("inf")}, "x": [float("nan"), 1.0]},
    )
    rec.log_design(table, summary)
    rec.close()
    log = read_mcap(tmp_path / "run.mcap", decode=False)
    net_meta = log.metadata["network"]
    texts = [m.data for m in log.messages] + [log.metadata["ddism_lab"]["config"].encode()]
    texts += [net_meta[k].encode() for k, v in summary.items() if k in net_meta and v != "ring"]
    for text in texts:
        bad: list[str] = []
        json.loads(text, parse_constant=bad.append)
        assert not bad, (bad, text)
    cfg = json.loads(log.metadata["ddism_lab"]["config"])
    assert cfg == {"sim": {"divergence_threshold": None}, "x": [None, 1.0]}
    net = json.loads(next(m.data for m in log.messages if m.topic == "/design/network"))
    assert net["kappa"] is None and net["alpha2"] is None
    assert log.metadata["network"]["kappa"] == "null"


# ---------------------------------------------------------------------------- both


def test_logging_never_mutates_the_chunks(tmp_path):
    chunks = _stream()
    snapshot = [
        (
            c.t.copy(),
            c.step.copy(),
            c.x.copy(),
            c.sigma.copy(),
            c.u.copy(),
            {k: v.copy() for k, v in c.aggregates.items()},
        )
        for c in chunks
    ]
    for c in chunks:  # any in-place write would raise
        for a in (c.t, c.step, c.index, c.x, c.sigma, c.u, *c.aggregates.values()):
            a.flags.writeable = False
    _write_all(tmp_path, chunks)
    for c, (t, step, x, s, u, agg) in zip(chunks, snapshot, strict=True):
        assert np.array_equal(c.t, t) and np.array_equal(c.step, step)
        assert np.array_equal(c.x, x) and np.array_equal(c.sigma, s) and np.array_equal(c.u, u)
        assert all(np.array_equal(c.aggregates[k], v) for k, v in agg.items())


def test_decimation_keeps_every_kth_step(tmp_path):
    chunks = _stream()
    cfg = {"kind": "all", "decimate": 10}
    with make_recorder(cfg, out_dir=tmp_path, run_id="d", config={}, version="") as rec:
        for c in chunks:
            rec.log_chunk(c)
    exp = _expected(chunks, "ism")
    keep = exp.step % 10 == 0
    by = _mcap_by_topic(tmp_path / "run.mcap")
    assert np.array_equal([d["t"] for d in by[state_topic("ism", 0)]], exp.t[keep])
    f = read_rrd(tmp_path / "run.rrd")["/ism/subsystem/0/state"]
    assert np.array_equal(f["step"].to_numpy(), exp.step[keep])
    assert np.array_equal(rrd_scalars(f), exp.x[keep, 0, :])


class _Boom:
    def __init__(self, where: str) -> None:
        self.where = where
        self.closed = 0

    def log_design(self, table, network_summary) -> None:
        pass

    def log_chunk(self, chunk) -> None:
        if self.where == "log":
            raise RuntimeError("boom in log_chunk")

    def close(self) -> None:
        self.closed += 1
        if self.where == "close":
            raise RuntimeError("boom in close")


def test_fanout_closes_every_recorder_when_one_raises(tmp_path):
    chunks = _stream()
    mc = McapRecorder(tmp_path / "a.mcap")
    rr_ = RerunRecorder(run_id="x", path=tmp_path / "a.rrd")
    boom = _Boom("log")
    with pytest.raises(RuntimeError, match="boom in log_chunk"):
        with FanOut([mc, rr_, boom]) as rec:
            rec.log_chunk(chunks[0])
    assert boom.closed == 1
    assert mcap_is_complete(tmp_path / "a.mcap")  # closed properly: summary + footer
    assert read_mcap(tmp_path / "a.mcap").messages
    assert "/iss_only/subsystem/0/state" in read_rrd(tmp_path / "a.rrd", recover=False)
    # A recorder failing in close does not keep the others open; the error surfaces.
    mc2 = McapRecorder(tmp_path / "b.mcap")
    bad = _Boom("close")
    fan = FanOut([bad, mc2])
    with pytest.raises(RuntimeError, match="boom in close"):
        fan.close()
    assert mcap_is_complete(tmp_path / "b.mcap")
    fan.close()  # idempotent
    assert bad.closed == 1


def test_recorders_close_idempotently_and_refuse_after_close(tmp_path):
    chunks = _stream()
    for rec in (
        McapRecorder(tmp_path / "c.mcap", threaded=True),
        McapRecorder(tmp_path / "d.mcap", threaded=False),
        RerunRecorder(run_id="y", path=tmp_path / "c.rrd"),
    ):
        rec.log_chunk(chunks[0])
        rec.close()
        rec.close()
        with pytest.raises(RuntimeError, match="closed"):
            rec.log_chunk(chunks[1])
    assert mcap_is_complete(tmp_path / "c.mcap") and mcap_is_complete(tmp_path / "d.mcap")


@pytest.mark.parametrize("kind", LOGGER_KINDS)
def test_make_recorder_every_kind_from_the_config_tree(kind, tmp_path):
    from tests.conftest import compose

    cfg = compose(["experiment=smoke", f"logger={kind}"])
    table, summary = _design()
    with make_recorder(cfg.logger, out_dir=tmp_path, run_id="k", config=cfg, version="0") as rec:
        rec.log_design(table, summary)
        for c in _stream()[:4]:
            rec.log_chunk(c)
    files = sorted(p.name for p in tmp_path.iterdir())
    expect = {"none": [], "rerun": ["run.rrd"], "mcap": ["run.mcap"]}
    assert files == expect.get(kind, ["run.mcap", "run.rrd"])
    if kind in ("mcap", "all"):
        meta = read_mcap(tmp_path / "run.mcap").metadata["ddism_lab"]
        assert json.loads(meta["config"])["experiment_name"] == "smoke"
    if kind in ("rerun", "all"):
        assert "/ism/subsystem/0/state" in read_rrd(tmp_path / "run.rrd")


def test_make_recorder_rejects_unknown_kind_and_options(tmp_path):
    with pytest.raises(ValueError, match=r"logger\.kind.*none, rerun, mcap, all"):
        make_recorder({"kind": "csv"}, out_dir=tmp_path, run_id="z")
    with pytest.raises(ValueError, match=r"logger\.mcap.*chunksize"):
        make_recorder({"kind": "mcap", "mcap": {"chunksize": 1}}, out_dir=tmp_path, run_id="z")
    with pytest.raises(ValueError, match=r"logger\.decimate"):
        make_recorder({"kind": "mcap", "decimate": 0}, out_dir=tmp_path, run_id="z")
    with pytest.raises(ValueError, match="compression"):
        make_recorder({"kind": "mcap", "mcap": {"compression": "gz"}}, out_dir=tmp_path, run_id="z")
    with pytest.raises(ValueError, match="nothing to record"):
        make_recorder({"kind": "rerun", "rerun": {"save": False}}, out_dir=tmp_path, run_id="z")
    assert not list(tmp_path.glob("*.mcap"))  # nothing half-built left behind
    rec = make_recorder(None, out_dir=tmp_path, run_id="z")
    assert isinstance(rec, FanOut) and rec.recorders == []


def test_written_files_can_be_copied_while_open(tmp_path):
    """A snapshot of run.mcap taken mid-run (as a crash leaves it) is readable up to then."""
    chunks = _stream()
    rec = McapRecorder(tmp_path / "run.mcap", threaded=False, chunk_seconds=0.25)
    for c in chunks[:8]:
        rec.log_chunk(c)
    snap = tmp_path / "snap.mcap"
    shutil.copy(tmp_path / "run.mcap", snap)
    got = read_mcap(snap)
    assert not got.complete and got.messages
    done = {m.topic for m in got.messages}
    assert state_topic("iss_only", 0) in done
    rec.close()


def test_process_recorder_reports_child_errors(tmp_path):
    chunks = _stream()
    bad = SimChunk(
        "ism",
        chunks[0].t,
        chunks[0].step,
        INDEX,
        chunks[0].x,
        chunks[0].sigma[:, :2],
        chunks[0].u,
        chunks[0].aggregates,
    )
    cfg = {"kind": "mcap", "process": True, "mcap": {"chunk_seconds": 0}}
    rec = make_recorder(cfg, out_dir=tmp_path, run_id="e")
    rec.log_chunk(chunks[0])
    rec.log_chunk(bad)
    with pytest.raises(RuntimeError, match="inconsistent chunk shapes"):
        rec.recorders[0].flush()
    rec.close()  # still closes the child and completes the file
    assert mcap_is_complete(tmp_path / "run.mcap")


_CRASH_SCRIPT = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from test_recorders import _design, _stream
from ddism_lab.recorders import make_recorder
rec = make_recorder(
    {{"kind": "all", "process": True}}, out_dir={out!r}, run_id="crash", config={{}}, version=""
)
rec.log_design(*_design())
chunks = _stream()
half = len(chunks) // 2
for c in chunks[:half]:
    rec.log_chunk(c)
rec.recorders[0].flush()  # the child has all of the first half
for c in chunks[half:]:
    rec.log_chunk(c)  # the second half may still be in this process's pipe buffer
print(rec.recorders[0]._proc.pid, flush=True)
os.kill(os.getpid(), signal.SIGKILL)  # no close, no atexit, no flush
"""


def test_killed_run_still_leaves_complete_files(tmp_path):
    """SIGKILL of the simulating process: the recorder process finishes both files."""
    import subprocess
    import sys
    import time

    script = _CRASH_SCRIPT.format(tests=str(Path(__file__).parent), out=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    child = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 60
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert mcap_is_complete(tmp_path / "run.mcap")  # summary and footer written by the child
    chunks = _stream()
    exp = _expected(chunks, "ism")
    first = _expected(chunks[: len(chunks) // 2], "ism")
    got = [d["t"] for d in _mcap_by_topic(tmp_path / "run.mcap")[state_topic("ism", 11)]]
    assert len(first.t) <= len(got) <= len(exp.t)
    assert np.array_equal(got, exp.t[: len(got)])
    frames = read_rrd(tmp_path / "run.rrd", recover=False)  # footer written: no repair needed
    x = rrd_scalars(frames["/ism/subsystem/11/state"])
    assert len(first.t) <= len(x) and np.array_equal(x, exp.x[: len(x), 2, :])
