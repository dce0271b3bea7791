"""Recorded data: design from trajectories recorded elsewhere, and export what a run collected.

``data.source=recorded data.path=<file>`` replaces step 2 of Algorithm 1 (collection) by
reading the two experiments of every subsystem from a table (format:
:mod:`ddism_lab.recorded.schema`; Parquet, CSV or MCAP via :mod:`ddism_lab.recorded.readers`).
The workers build the same :class:`~ddism_lab.data.Dataset` the collector builds
(:mod:`ddism_lab.recorded.shard`), so the design path is unchanged. Bad data of one subsystem
are its status; a file that cannot be used at all is a one-line config error. The run cannot
collect again, so it designs once and writes ``data_request.csv``
(:mod:`ddism_lab.recorded.request`). ``data.export=true`` writes ``<run>/data.parquet``
(:mod:`ddism_lab.recorded.export`).

The pipeline calls :func:`prepare` before the design, :func:`design_recorded_shard` /
:func:`export_shard` in the workers and :func:`finish` after the design.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ddism_lab.recorded.export import PARTS, export_shard, merge_export
from ddism_lab.recorded.readers import read_mcap, resolve_paths
from ddism_lab.recorded.request import data_request, write_data_request
from ddism_lab.recorded.schema import EXPERIMENTS, RecordedDataError, check_columns
from ddism_lab.recorded.shard import design_recorded_shard, load_shard
from ddism_lab.recorded.source import open_source, read_recorded

__all__ = [
    "EXPERIMENTS",
    "RecordedDataError",
    "check_columns",
    "data_request",
    "design_recorded_shard",
    "export_shard",
    "finish",
    "load_shard",
    "prepare",
    "read_mcap",
    "read_recorded",
    "recorded_dataset",
    "resolve_paths",
]

# annotations only; the settings (RunSettings) and the design (NetworkDesign) stay untyped here,
# since their modules import this one (no import circle, tests/test_imports.py)
if TYPE_CHECKING:
    from ddism_lab.data import Dataset
    from ddism_lab.network import Network

log = logging.getLogger("ddism_lab")
#: what :func:`prepare` learnt about the recorded input, by canonical path (for :func:`finish`)
_SOURCES: dict = {}


def prepare(settings: Any, network: Network, out: Path | None) -> Any:
    """Settings for a run with recorded data and/or export (called before the design).

    ``data.source=recorded``: the files are read and checked once and canonicalised for the
    workers (``data.path`` then names that table) and Algorithm 1 runs one round
    (``design.max_rounds=1``: it cannot collect again). ``data.export=true``: the workers write
    their records under ``<out>/data.parts`` (no run folder: a warning, no export).
    """
    data = settings.data
    classes = list(getattr(network, "classes", ()))
    own = [c.settings.data for c in classes if getattr(c, "settings", None) is not None]
    wanted = [d for d in [data, *own] if d.source == "recorded" or d.export]
    if not wanted:
        return settings
    if len(classes) > 1:
        raise RecordedDataError(
            "data.source=recorded and data.export support networks of one subsystem class; "
            "drop the classes list or record/export per class"
        )
    changes: dict = {}
    design = settings.design
    if data.source == "recorded":
        src = open_source(settings, network, out)
        changes["path"] = str(src.path)
        if design.max_rounds != 1:
            design = dataclasses.replace(design, max_rounds=1)
        _SOURCES[str(src.path)] = src
    if data.export:
        if out is None:
            log.warning("data.export=true needs a run folder (out_dir); nothing exported")
            changes["export"] = False
        elif data.source == "plant":
            parts = Path(out) / PARTS
            shutil.rmtree(parts, ignore_errors=True)
            parts.mkdir(parents=True)
            changes["export"] = str(parts)
    new = dataclasses.replace(settings, data=dataclasses.replace(data, **changes), design=design)
    if classes:  # the one class designs with the run's settings
        classes[0].settings = new
    return new


def finish(
    settings: Any, design: Any, out: Path | None, metrics: dict | None = None
) -> dict | None:
    """After the design: merge the export, write ``data_request.csv`` for recorded data.

    Parameters
    ----------
    settings : RunSettings
        As returned by :func:`prepare`.
    design : NetworkDesign
        The design (one class: ``design.block``, ``design.certificate``, ``design.network``).
    out : path or None
    metrics : dict, optional
        Receives ``metrics["recorded"]``.

    Returns the ``metrics["recorded"]`` entry, or None when neither option is on.
    """
    data = settings.data
    if data.source != "recorded" and not data.export:
        return None
    network, block, cert = design.network, design.block, design.certificate
    info: dict = {"source": data.source}
    if out is not None and data.export:
        target = Path(out) / "data.parquet"
        meta = {
            "n": network.n_states,
            "m": network.plant.n_inputs,
            "N": network.n_subsystems,
            "tau": data.tau,
            "derivative": data.derivative,
            "noise_std": data.noise_std,
            "seed": settings.seed,
            "topology": network.interconnection.name,
            "source": data.source,
        }
        if data.source == "recorded":
            shutil.copyfile(data.path, target)
        else:
            merge_export(Path(str(data.export)), block, target, meta)
        info["export"] = str(target)
    if data.source == "recorded":
        src = _SOURCES.pop(str(data.path), None)
        if src is not None:
            info.update(src.summary())
        rows = data_request(
            block,
            cert,
            z=network.dictionary.n_features,
            m=network.plant.n_inputs,
            margins=data.margins,
            T_growth=settings.design.T_growth,
        )
        Ts, counts = np.unique(block.T[block.T > 0], return_counts=True)
        info["T"] = {int(T): int(c) for T, c in zip(Ts, counts, strict=True)}
        info["n_requested"] = len(rows)
        if out is not None:
            write_data_request(Path(out) / "data_request.csv", rows)
            info["request"] = "data_request.csv"
            if rows:
                log.info(
                    "data_request.csv: %d subsystem(s) need new experiments (first: %s)",
                    len(rows),
                    rows[0]["reason"],
                )
    if metrics is not None:
        metrics["recorded"] = info
    return info


def recorded_dataset(settings: Any, network: Network, index: np.ndarray) -> Dataset:
    """The largest usable group of recorded data among ``index`` (for ``design.tune_kappa``)."""
    index = np.asarray(index, np.int64)
    D, Dn = network.coupling_for(index)
    sd = load_shard(
        str(settings.data.path),
        index,
        D,
        Dn,
        network.plant.gamma_bound,
        settings.data,
        network.n_states,
        network.plant.n_inputs,
        network.dictionary.n_features,
    )
    if not sd.groups:
        raise RecordedDataError(
            "design.tune_kappa: none of the sampled subsystems has usable recorded data; "
            f"first problem: {next(iter(sd.bad.values()))[1] if sd.bad else 'no rows'}"
        )
    return max(sd.groups, key=lambda g: g[0].size)[2]
