"""Readers: Parquet, CSV and MCAP files -> one table in the recorded-data format.

MCAP files hold one topic per subsystem (or per subsystem and experiment), with JSON or ROS 2
(CDR) messages; the ``data.mcap`` block maps topics to subsystems::

    data:
      source: recorded
      path: lab.mcap
      mcap:
        pattern: "/node{i}/{experiment}"   # {i}: subsystem index; {experiment} optional
        topics: {"/arm/state": 0}          # or explicit topic -> subsystem (or [i, experiment])
        fields: {x: x, u: u, w: w, dx: dx, t: t, experiment: experiment, round: round}

Each message carries the arrays ``x`` (n), ``u`` (m) and optionally ``w``, ``dx``; the fields
``experiment`` (when the topic does not name it), ``t`` (seconds; default: the message's
log time) and ``round``. ``fields`` renames them (defaults shown).

Examples
--------
>>> parse_mcap_config(None)["pattern"]
'/subsystem{i}/{experiment}'
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ddism_lab.recorded.schema import EXPERIMENTS, RecordedDataError

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["resolve_paths", "read_file", "read_mcap", "parse_mcap_config"]

SUFFIXES = (".parquet", ".pq", ".csv", ".mcap")
_FIELDS = {
    "x": "x",
    "u": "u",
    "w": "w",
    "dx": "dx",
    "t": "t",
    "experiment": "experiment",
    "round": "round",
}


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def resolve_paths(path: Any) -> list[Path]:
    """``data.path`` (a file, a folder, or a list of them) -> existing files, in order.

    A relative path is taken from the working directory, else from the repository root (so
    ``examples/data/...`` works from anywhere). A folder contributes its data files sorted by
    name.
    """
    if isinstance(path, str | Path):
        items = [path]
    elif isinstance(path, Sequence) and all(isinstance(p, str | Path) for p in path):
        items = list(path)
    else:
        raise RecordedDataError(
            f"data.path={path!r}: give a file, a folder or a list of them (strings)"
        )
    if not items:
        raise RecordedDataError("data.source=recorded needs data.path=<file, folder or list>")
    out: list[Path] = []
    for item in items:
        p = Path(str(item)).expanduser()
        if not p.is_absolute() and not p.exists() and (_repo_root() / p).exists():
            p = _repo_root() / p
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in SUFFIXES)
            if not files:
                raise RecordedDataError(f"data.path: folder {p} holds no {SUFFIXES} file")
            out.extend(files)
        elif p.is_file():
            if p.suffix.lower() not in SUFFIXES:
                raise RecordedDataError(
                    f"data.path: {p} is not a recorded-data file; use one of {SUFFIXES}"
                )
            out.append(p)
        else:
            raise RecordedDataError(f"data.path: {p} does not exist; give the recorded data file")
    return out


def read_file(path: Path, *, mcap: Mapping | None = None) -> pa.Table:
    """One file -> a pyarrow Table (columns as in the file; MCAP flattened to the format)."""
    import pyarrow as pa

    suffix = path.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            return pq.read_table(path)
        if suffix == ".csv":
            import pyarrow.csv as pcsv

            return pcsv.read_csv(
                path,
                convert_options=pcsv.ConvertOptions(
                    column_types={"experiment": pa.string(), "subsystem": pa.int64()}
                ),
            )
        return read_mcap(path, mcap)
    except RecordedDataError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unreadable file is one line naming it
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RecordedDataError(f"data.path: cannot read {path}: {first}") from None


def parse_mcap_config(cfg: Mapping | None) -> dict:
    """Defaults of the ``data.mcap`` block, checked."""
    if cfg is not None and not isinstance(cfg, Mapping):
        raise RecordedDataError(f"data.mcap={cfg!r}: give a mapping (pattern, topics, fields)")
    cfg = dict(cfg or {})
    unknown = set(cfg) - {"pattern", "topics", "fields"}
    if unknown:
        raise RecordedDataError(
            f"data.mcap has unknown key(s) {sorted(unknown)}; use pattern, topics, fields"
        )
    fields = dict(_FIELDS)
    for k, v in dict(cfg.get("fields") or {}).items():
        if k not in _FIELDS:
            raise RecordedDataError(f"data.mcap.fields.{k}: unknown; choose from {list(_FIELDS)}")
        fields[k] = str(v)
    topics = {}
    for topic, target in dict(cfg.get("topics") or {}).items():
        if isinstance(target, Sequence) and not isinstance(target, str):
            if len(target) != 2 or str(target[1]) not in EXPERIMENTS:
                raise RecordedDataError(
                    f"data.mcap.topics[{topic!r}] = {target!r}: give a subsystem index or "
                    f"[index, experiment] with experiment in {EXPERIMENTS}"
                )
            topics[str(topic)] = (int(target[0]), str(target[1]))
        else:
            topics[str(topic)] = (int(target), None)
    pattern = str(cfg.get("pattern", "/subsystem{i}/{experiment}"))
    if "{i}" not in pattern:
        raise RecordedDataError(f"data.mcap.pattern={pattern!r} must contain {{i}}")
    rx = re.escape(pattern).replace(r"\{i\}", r"(?P<i>\d+)")
    rx = rx.replace(r"\{experiment\}", "(?P<experiment>" + "|".join(EXPERIMENTS) + ")")
    return {"pattern": pattern, "regex": re.compile(f"^{rx}$"), "topics": topics, "fields": fields}


def _get(msg: Any, name: str) -> Any:
    if isinstance(msg, Mapping):
        return msg.get(name)
    return getattr(msg, name, None)


def read_mcap(path: Path, cfg: Mapping | None) -> pa.Table:
    """An MCAP file (JSON or ROS 2 CDR messages) -> a pyarrow Table in the format."""
    import pyarrow as pa
    from mcap.reader import make_reader

    conf = parse_mcap_config(cfg)
    f = conf["fields"]
    factories = []
    try:
        from mcap_ros2.decoder import DecoderFactory

        factories.append(DecoderFactory())
    except ImportError:  # pragma: no cover - CDR needs mcap-ros2-support
        pass
    rows: dict[str, list] = {"subsystem": [], "experiment": [], "t": [], "round": []}
    arrays: dict[str, list] = {"x": [], "u": [], "w": [], "dx": []}
    seen_round = False
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=factories)
        for schema, channel, message in reader.iter_messages():
            topic = channel.topic
            if topic in conf["topics"]:
                i, exp = conf["topics"][topic]
            else:
                mt = conf["regex"].match(topic)
                if not mt:
                    continue  # other topics (e.g. camera images) are not experiment data
                i = int(mt.group("i"))
                exp = mt.groupdict().get("experiment")
            enc = channel.message_encoding
            if enc == "json":
                msg = json.loads(message.data)
            elif enc == "cdr":
                if not factories:
                    raise RecordedDataError(
                        f"{path}: CDR topic {topic!r} needs the mcap-ros2-support package"
                    )
                msg = factories[0].decoder_for(enc, schema)(message.data)
            else:
                raise RecordedDataError(
                    f"{path}: topic {topic!r} has message encoding {enc!r}; use json or cdr"
                )
            e = exp or _get(msg, f["experiment"])
            if e not in EXPERIMENTS:
                raise RecordedDataError(
                    f"{path}: topic {topic!r}: experiment {e!r} (from the topic or the "
                    f"{f['experiment']!r} field) must be one of {EXPERIMENTS}"
                )
            t = _get(msg, f["t"])
            rows["subsystem"].append(i)
            rows["experiment"].append(str(e))
            rows["t"].append(float(t) if t is not None else message.log_time * 1e-9)
            r = _get(msg, f["round"])
            seen_round |= r is not None
            rows["round"].append(int(r or 0))
            for k in arrays:
                v = _get(msg, f[k])
                arrays[k].append(None if v is None else np.asarray(v, float).reshape(-1))
    if not rows["subsystem"]:
        raise RecordedDataError(
            f"{path}: no topic matches data.mcap (pattern {conf['pattern']!r}, "
            f"topics {list(conf['topics'])}); set data.mcap.pattern or data.mcap.topics"
        )
    cols: dict[str, Any] = {
        "subsystem": pa.array(rows["subsystem"], pa.int64()),
        "experiment": pa.array(rows["experiment"], pa.string()),
        "t": pa.array(rows["t"], pa.float64()),
    }
    if seen_round:
        cols["round"] = pa.array(rows["round"], pa.int64())
    prefix = {"x": "x", "u": "u", "w": "w", "dx": "dx"}
    for k, vals in arrays.items():
        width = max((v.size for v in vals if v is not None), default=0)
        if width == 0:
            if k in ("x", "u"):
                raise RecordedDataError(f"{path}: no message carries the field {f[k]!r}")
            continue
        a = np.full((len(vals), width), np.nan)
        for r, v in enumerate(vals):
            if v is not None:
                a[r, : v.size] = v
        for c in range(width):
            cols[f"{prefix[k]}{c + 1}"] = pa.array(a[:, c])
    return pa.table(cols)
