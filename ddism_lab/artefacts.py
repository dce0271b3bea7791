"""What a run leaves on disk: ``design.parquet``, ``metrics.json``, ``config.yaml``.

``design.parquet`` has one row per subsystem, every class in one table (a ``class`` column;
``i`` is the global index). Its columns are generic: every per-subsystem field of
:class:`~ddism_lab.design.algorithm.DesignBlock` becomes a column (arrays of shape (S,) as
numbers, (S, a, b) as nested lists; every ``scalars`` entry under its own name, ``kappa``
and ``mu`` as ``kappa_i``/``mu_i``; every ``timings`` entry as ``t_<stage>_s``), so a field
added to the designer appears without edits here. ``metrics.json`` summarises the design per
class and for the network, with the extremes (min/max) of every per-subsystem scalar; it is
written when the design is done (``sim`` pending) and again when the run ends.

Files are replaced atomically (a temporary file, fsync, rename): a killed run never leaves a
half-written ``metrics.json``. JSON is strict (:func:`ddism_lab.util.dumps_strict`): a
non-finite number (an uncertified run's ``kappa``, a bound that does not exist) is written as
``null``, never as ``NaN``/``Infinity``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab import __version__
from ddism_lab.config import RunSettings
from ddism_lab.design.algorithm import DesignBlock, design_summary
from ddism_lab.design.compose import NetworkCertificate
from ddism_lab.design.status import Status
from ddism_lab.network_design import NetworkDesign
from ddism_lab.util import write_json_atomic

__all__ = [
    "design_table",
    "network_table",
    "design_metrics",
    "extremes",
    "network_summary",
    "write_json_atomic",
    "write_config",
    "SIM_PENDING",
    "SIM_RUNNING",
]

#: ``metrics["sim"]`` between the design and the end of the simulation
SIM_PENDING = {"status": "pending", "note": "the simulation has not finished"}
#: ``metrics["sim"]`` while scenarios run, with the ``scenarios`` that have ended so far.
SIM_RUNNING = {"status": "running", "note": "the simulation has not finished"}

_RENAMED = {"kappa": "kappa_i", "mu": "mu_i"}


# ---------------------------------------------------------------- files
# ``write_json_atomic`` is :func:`ddism_lab.util.write_json_atomic` (imported above): strict JSON,
# every non-finite number (NaN, +-inf: an uncertified run's kappa, an unset bound) as ``null``,
# so ``metrics.json`` parses with strict readers (JavaScript's JSON.parse, ``jq``, Python's
# ``json.loads(text, parse_constant=...)`` raising).


def write_config(path: Path, plain: Any) -> None:
    """The composed config as YAML (atomically)."""
    from omegaconf import OmegaConf

    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(OmegaConf.to_yaml(OmegaConf.create(plain)))
    os.replace(tmp, path)


def write_table_atomic(path: Path, table: Any) -> None:
    """A parquet file via a temporary file and rename."""
    import pyarrow.parquet as pq

    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------- design.parquet
def _fixed_list(a: np.ndarray):
    """(S, *shape) -> nested fixed-size list arrow column (arrays as lists, no Python loop)."""
    import pyarrow as pa

    a = np.ascontiguousarray(a, dtype=float)
    arr = pa.array(a.reshape(-1))
    for size in reversed(a.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr


def design_table(
    block: DesignBlock,
    cert: NetworkCertificate,
    *,
    class_name: str | None = None,
    members: np.ndarray | None = None,
):
    """One class's arrow table (one row per subsystem, every per-subsystem field a column).

    Parameters
    ----------
    block : DesignBlock
    cert : NetworkCertificate
        Its ``Xi`` (global order) gives the ``Xi`` column.
    class_name : str, optional
        The ``class`` column (omitted when None).
    members : ndarray, optional
        Global index of every local index (default: the identity).
    """
    import pyarrow as pa

    S = len(block)
    idx = np.asarray(block.index, np.int64)
    gidx = idx if members is None else np.asarray(members, np.int64)[idx]
    labels = np.array([s.label for s in Status])
    cols: dict[str, Any] = {"i": pa.array(gidx)}
    if class_name is not None:
        cols["class"] = pa.array([class_name] * S, pa.string())
    cols["status"] = pa.array(labels[block.status.astype(int)])
    arrays, tail = {}, {}
    for f in dataclasses.fields(block):
        v = getattr(block, f.name)
        if f.name in ("index", "status"):
            continue
        if f.name == "messages":
            tail["message"] = pa.array([str(x) for x in v], pa.string())
        elif f.name == "scalars":
            for k, a in v.items():
                cols[_RENAMED.get(k, k)] = np.asarray(a)
        elif f.name == "timings":
            for k, a in v.items():
                tail[f"t_{k}_s"] = np.asarray(a)
        elif isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == S:
            arrays[f.name] = v
        elif isinstance(v, dict):  # a future dict of per-subsystem arrays
            for k, a in v.items():
                a = np.asarray(a)
                if a.ndim >= 1 and a.shape[0] == S:
                    arrays[f"{f.name}_{k}"] = a
    for name, v in arrays.items():
        cols[name] = _fixed_list(v) if v.ndim > 1 else v
    cols["Xi"] = np.asarray(cert.Xi)[gidx]
    cols.update(tail)
    return pa.table({k: (v if isinstance(v, pa.Array) else pa.array(v)) for k, v in cols.items()})


def _variable_lists(table):
    """Fixed-size list columns as variable lists (classes of other sizes share one schema)."""
    import pyarrow as pa

    def as_list(t: pa.DataType) -> pa.DataType:
        if pa.types.is_fixed_size_list(t):
            return pa.list_(as_list(t.value_type))
        return t

    return table.cast(pa.schema([pa.field(f.name, as_list(f.type)) for f in table.schema]))


def network_table(design: NetworkDesign):
    """``design.parquet``: every class's rows in one table (``class`` column, global ``i``).

    Classes of different sizes (``n``, ``m``, ``z``) store ``K``, ``P``, ... as variable
    lists; one class keeps fixed-size lists.
    """
    import pyarrow as pa

    tables = [
        design_table(b, design.certificate, class_name=c.name, members=c.members)
        for c, b in zip(design.network.classes, design.blocks, strict=True)
    ]
    if len(tables) == 1:
        return tables[0]
    if any(t.schema != tables[0].schema for t in tables[1:]):
        tables = [_variable_lists(t) for t in tables]
    return pa.concat_tables(tables, promote_options="default")


# ---------------------------------------------------------------- metrics.json
def extremes(blocks: list[DesignBlock]) -> dict[str, dict[str, float | None]]:
    """Min and max (NaN ignored) of every per-subsystem scalar over ``blocks``."""
    keys: list[str] = []
    for b in blocks:
        keys += [k for k in _scalar_fields(b) if k not in keys]
    out: dict[str, dict[str, float | None]] = {}
    for k in keys:
        vals = [a for b in blocks if (a := _scalar_fields(b).get(k)) is not None]
        v = np.concatenate(vals).astype(float) if vals else np.zeros(0)
        v = v[np.isfinite(v)] if v.size else v
        out[k] = {
            "min": float(v.min()) if v.size else None,
            "max": float(v.max()) if v.size else None,
        }
    return out


def _scalar_fields(block: DesignBlock) -> dict[str, np.ndarray]:
    """Every 1-D float per-subsystem array of a block (its scalars and float fields)."""
    S = len(block)
    out = {k: np.asarray(v) for k, v in block.scalars.items()}
    for f in dataclasses.fields(block):
        v = getattr(block, f.name)
        if isinstance(v, np.ndarray) and v.shape == (S,) and v.dtype.kind == "f":
            out[f.name] = v
    return out


def _failures(blocks: list[DesignBlock]) -> dict[str, int]:
    counts = sum(np.bincount(b.status.astype(int), minlength=len(Status)) for b in blocks)
    return {Status(k).label: int(c) for k, c in enumerate(counts) if c and k != 0}


def _class_metrics(c, b: DesignBlock, reports: list, s: RunSettings) -> dict:
    return {
        "name": c.name,
        "n_subsystems": c.n_subsystems,
        "n_states": c.n_states,
        "n_inputs": c.n_inputs,
        "dictionary": list(c.dictionary.feature_names),
        "z": c.dictionary.n_features,
        "T": s.data.T,
        "T_used": sorted({int(t) for t in b.T}),
        "tau": s.data.tau,
        "formulation": s.design.iss.formulation,
        "objective": s.design.iss.objective,
        "kappa_i": s.kappa,
        "mu_i": s.mu,
        "n_certified": int(b.ok.sum()),
        "n_failed": int((~b.ok).sum()),
        "failures": _failures([b]),
        "rounds": [r.to_dict() for r in reports],
        "extremes": extremes([b]),
        "design": design_summary(b, reports),
    }


def _first_failure(design: NetworkDesign, classes: list[dict]) -> str:
    """The first cause of Algorithm 1 (its first round with failures), else the first failure."""
    several = design.network.n_classes > 1
    for k, (c, b, cm) in enumerate(
        zip(design.network.classes, design.blocks, classes, strict=True)
    ):
        where = f"class {c.name}, " if several else ""
        cause = (cm.get("design") or {}).get("first_cause")
        if cause and not b.ok.all():
            i = int(c.members[int(cause["subsystem"])])
            return (
                f"{where}{cause['status']} (round {cause['round']}, subsystem {i}): "
                f"{cause['message']}"
            )
        bad = np.flatnonzero(~b.ok)
        if bad.size:
            return f"{where}subsystem {int(design.global_index(k)[bad[0]])}: {b.messages[bad[0]]}"
    return ""


def design_metrics(design: NetworkDesign, settings: RunSettings, *, memory: Any = None) -> dict:
    """``metrics.json`` of a finished design (``sim`` still pending).

    Network-level keys (certificate, counts, timings, memory) first; ``classes`` holds one
    entry per class; a one-class network also carries its class's keys at the top level
    (``n_states``, ``dictionary``, ``T``, ...) as the paper's tables read them.
    """
    from ddism_lab.metrics import to_mbit

    net = design.network
    N = net.n_subsystems
    cert = design.certificate
    ok = design.ok()
    held = np.concatenate([b.scalars.get("held_bytes", np.zeros(len(b))) for b in design.blocks])
    classes = [
        _class_metrics(c, b, r, c.settings or settings)
        for c, b, r in zip(net.classes, design.blocks, design.reports, strict=True)
    ]
    m: dict[str, Any] = {
        "experiment": settings.experiment,
        "version": __version__,
        "seed": settings.seed,
        "topology": net.interconnection.name,
        "N": N,
        "n_classes": net.n_classes,
    }
    if net.n_classes == 1:
        one = classes[0]
        m.update({k: one[k] for k in ("n_states", "n_inputs", "dictionary", "z", "T", "tau")})
        m.update({k: one[k] for k in ("formulation", "objective", "kappa_i", "mu_i", "design")})
    cd = cert.to_dict()
    m.update(
        {
            "certified": bool(cert.certified),
            "kappa": cert.kappa,
            "alpha1": cert.alpha1,
            "alpha2": cert.alpha2,
            "max_Xi": cd["max_Xi"],
            "binding": cd["binding"],
            "composition_message": cert.message,
            "n_certified": int(ok.sum()),
            "n_failed": int((~ok).sum()),
            "failures": _failures(design.blocks),
            "first_failure": _first_failure(design, classes),
            "rounds": classes[0]["rounds"] if net.n_classes == 1 else None,
            "lost_shards": design.lost_shards,
            "rt_s_per_subsystem": sum(design.stage_s.values()) / N,
            "held_bytes_per_subsystem": float(np.mean(held)) if held.size else 0.0,
            "design_wall_s": design.wall_s,
            "stage_s": design.stage_s,
            "parallel": {
                "backend": settings.parallel.backend,
                "n_jobs": settings.parallel.n_jobs,
                "shard_size": settings.parallel.shard_size,
            },
            "paper": settings.paper,
            "tuning": design.tuning,
            "extremes": extremes(design.blocks),
            "classes": classes,
            "sim": dict(SIM_PENDING) if settings.sim.get("enabled", False) else None,
        }
    )
    if memory is not None:
        m["mu_mbit_per_subsystem"] = to_mbit(memory.above_baseline) / N
        m["peak_rss_mb"] = memory.peak / 2**20
        m["baseline_rss_mb"] = memory.baseline / 2**20
    return m


def network_summary(network: Any, cert: NetworkCertificate, *, max_edges: int = 5000) -> dict:
    """What the recorders draw: the topology (all edges, or a sample) and the certificate."""
    net = network.interconnection
    recv, send, w = net.edges(max_edges=max_edges)
    return {
        "name": net.name,
        "n_subsystems": net.n_subsystems,
        "kind": net.kind,
        "n_edges": int(net.n_edges),
        "edges": (recv, send, w),
        "certified": bool(cert.certified),
        "kappa": float(cert.kappa),
        "alpha1": float(cert.alpha1),
        "alpha2": float(cert.alpha2),
        "classes": [c.name for c in network.classes],
    }
