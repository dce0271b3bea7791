"""Rerun recorder: one recording per run (``run.rrd``), optionally streamed to a live viewer.

Recording: application id ``ddism_lab``, recording id = the run's id. Timelines:

* ``sim_time`` (duration; the simulation time, ns resolution) and ``step`` (sequence; the
  integration step) for everything simulated;
* ``subsystem`` (sequence; the subsystem index) for the design.

Entities::

    /{scenario}/subsystem/{i}/state   Scalars, one series per state component (x1, x2, ...)
    /{scenario}/subsystem/{i}/sigma   Scalars, the sliding variable
    /{scenario}/subsystem/{i}/input   Scalars, the applied input
    /{scenario}/network/{name}        Scalars, every aggregate (V, norm_x, max_abs_sigma, ...)
    /{scenario}/network/log10_V       Scalars, log10 V (Rerun's plots have no log axis)
    /design/{alpha1,alpha2,rho,Xi,Theta,kappa_i,mu_i,verified}   Scalars over ``subsystem``
    /design/status                    TextLog over ``subsystem``
    /design/bars/{alpha1,rho,Xi}      BarChart (static), for the design view
    /design/network                   TextDocument (static): the network summary
    /topology                         GraphNodes + GraphEdges (static); a sample if large
    /run/config                       TextDocument (static): the composed config

Samples are sent with ``send_columns`` (columnar), in blocks of whole simulated seconds once at
least ``flush_rows`` samples or ``flush_seconds`` of simulated time are buffered, and at ``close``
(every send costs ~0.5 ms whatever its size, so few large sends keep logging cheap). The default
blueprint lays out, per scenario, the states, sigma, inputs and log10 V like the paper's figures,
with a second tab for the design and the topology.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.recorders.base import SimChunk
from ddism_lab.recorders.payload import (
    BinBuffer,
    concat_chunks,
    config_json,
    design_columns,
    edge_arrays,
    summary_scalars,
    time_ns,
)

__all__ = ["RerunRecorder", "APP_ID", "DESIGN_SCALARS", "BAR_CHARTS"]

APP_ID = "ddism_lab"
TIME = "sim_time"
STEP = "step"
SUBSYSTEM = "subsystem"
#: Design columns logged as scalars over the ``subsystem`` timeline (when present).
DESIGN_SCALARS = ("alpha1", "alpha2", "rho", "Xi", "Theta", "kappa_i", "mu_i")
#: Design columns also drawn as bar charts.
BAR_CHARTS = ("alpha1", "rho", "Xi")


class RerunRecorder:
    """Record the design and the simulation stream with the Rerun SDK.

    Parameters
    ----------
    run_id : str
        Recording id.
    path : path, optional
        Save the recording to this file (``run.rrd``); ``None`` saves nothing.
    spawn : bool
        Start a local Rerun viewer (listening on ``port``) and stream to it.
    port : int
        Port of the spawned viewer.
    connect : str, optional
        gRPC url of a running viewer (``rerun+http://host:9876/proxy``) to stream to.
    flush_seconds : float
        Send at the latest once this many simulated seconds are buffered (``<= 0``: every chunk).
    flush_rows : int
        Send as soon as this many samples (per scenario) are buffered, in whole seconds.
    blueprint : bool
        Send the default layout.
    max_graph_nodes, max_graph_edges : int
        Limits of the drawn topology (a sample beyond them).
    decimate : int
        Keep only steps with ``step % decimate == 0``.
    config : mapping, optional
        The composed config, stored as a text document.
    version : str
        Package version, stored as a recording property.
    recording : rerun.RecordingStream, optional
        Use this stream (e.g. a memory recording in tests) instead of creating sinks.

    Raises
    ------
    ValueError
        If nothing would receive the data (no file, no viewer).
    """

    def __init__(
        self,
        *,
        run_id: str,
        path: str | Path | None = None,
        spawn: bool = False,
        port: int = 9876,
        connect: str | None = None,
        flush_seconds: float = 5.0,
        flush_rows: int = 5000,
        blueprint: bool = True,
        max_graph_nodes: int = 200,
        max_graph_edges: int = 2000,
        decimate: int = 1,
        config: Mapping | None = None,
        version: str = "",
        recording: Any = None,
    ) -> None:
        import rerun as rr

        self.path = Path(path) if path is not None else None
        self._closed = False
        self._buf = BinBuffer(1.0 if flush_seconds > 0 else 0.0, decimate)
        self._flush_seconds = float(flush_seconds)
        self._flush_rows = int(flush_rows)
        self._ready: dict[str, list[SimChunk]] = {}
        self._blueprint = bool(blueprint)
        self._max_nodes = int(max_graph_nodes)
        self._max_edges = int(max_graph_edges)
        self._scenarios: dict[str, list[int]] = {}
        self._series_named: set[str] = set()
        self._design_keys: list[str] = []
        if recording is not None:
            self._rec = recording
        else:
            sinks = []
            if self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(str(self.path)))
            if spawn:
                rr.spawn(port=port, connect=False)
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{int(port)}/proxy"))
            if connect:
                sinks.append(rr.GrpcSink(str(connect)))
            if not sinks:
                raise ValueError(
                    "logger.rerun: nothing to record to (save: false, spawn: false, connect: null)"
                )
            self._rec = rr.RecordingStream(APP_ID, recording_id=str(run_id))
            self._rec.set_sinks(*sinks)
        self._rec.send_recording_name(str(run_id))
        self._rec.send_property("ddism_lab", rr.AnyValues(run_id=str(run_id), version=version))
        self._rec.log(
            "/run/config",
            rr.TextDocument(
                "```json\n" + json.dumps(json.loads(config_json(config)), indent=2) + "\n```",
                media_type="text/markdown",
            ),
            static=True,
        )

    # -- Recorder protocol
    def log_design(self, table: Any, network_summary: Mapping | None) -> None:
        """Design scalars over the ``subsystem`` timeline, bar charts, summary and topology."""
        import rerun as rr

        self._check_open()
        cols = design_columns(table)
        idx = np.asarray(cols["i"], dtype=np.int64)
        order = np.argsort(idx, kind="stable")
        idx = idx[order]
        timeline = [rr.TimeColumn(SUBSYSTEM, sequence=idx)]
        keys = [k for k in DESIGN_SCALARS if k in cols]
        if "verified" in cols:
            keys.append("verified")
        for k in keys:
            vals = np.asarray(cols[k], dtype=np.float64)[order]
            if len(vals):
                self._rec.send_columns(
                    f"/design/{k}", indexes=timeline, columns=rr.Scalars.columns(scalars=vals)
                )
                self._rec.log(f"/design/{k}", rr.SeriesPoints(names=[k]), static=True)
        if "status" in cols and len(idx):
            status = np.asarray(cols["status"]).astype(str)[order]
            ok = np.isin(status, ["ok", "certified", "OK"])
            self._rec.send_columns(
                "/design/status",
                indexes=timeline,
                columns=rr.TextLog.columns(
                    text=status.tolist(), level=np.where(ok, "INFO", "WARN").tolist()
                ),
            )
        for k in BAR_CHARTS:
            if k in cols and len(idx):
                vals = np.nan_to_num(np.asarray(cols[k], dtype=np.float64)[order], nan=0.0)
                self._rec.log(
                    f"/design/bars/{k}",
                    rr.BarChart(vals, abscissa=idx.astype(np.float64)),
                    static=True,
                )
        self._design_keys = keys
        summary = summary_scalars(network_summary)
        if summary:
            lines = ["| quantity | value |", "|---|---|"]
            lines += [f"| {k} | {v} |" for k, v in summary.items()]
            self._rec.log(
                "/design/network",
                rr.TextDocument("\n".join(lines), media_type="text/markdown"),
                static=True,
            )
        self._log_topology(network_summary, cols)
        if self._blueprint:
            self._send_blueprint()

    def log_chunk(self, chunk: SimChunk) -> None:
        """Buffer a chunk; send every complete simulated second columnar."""
        self._check_open()
        for b in self._buf.push(chunk):
            self._ready.setdefault(b.scenario, []).append(b)
        for sc, blocks in list(self._ready.items()):
            rows = sum(len(b) for b in blocks)
            span = float(blocks[-1].t[-1] - blocks[0].t[0]) if rows else 0.0
            if rows >= self._flush_rows or span >= self._flush_seconds - 1e-9:
                self._send(blocks)
                del self._ready[sc]

    def flush(self) -> None:
        """Send everything buffered and wait until the SDK has written it."""
        self._check_open()
        self._send_pending()
        self._rec.flush()

    def close(self) -> None:
        """Send what is buffered, flush and close the sinks (writes the .rrd footer); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send_pending()
        finally:
            self._rec.flush()
            self._rec.disconnect()

    # -- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("RerunRecorder is closed")

    def _send_pending(self) -> None:
        blocks = [b for bs in self._ready.values() for b in bs] + self._buf.drain()
        self._ready.clear()
        if blocks:
            self._send(blocks)

    def _send(self, blocks: list[SimChunk]) -> None:
        import rerun as rr

        by_scenario: dict[str, list[SimChunk]] = {}
        for b in blocks:
            by_scenario.setdefault(b.scenario, []).append(b)
        for parts in by_scenario.values():
            # Merge consecutive blocks with the same index set: fewer, larger sends.
            runs: list[list[SimChunk]] = []
            for p in parts:
                if runs and np.array_equal(runs[-1][-1].index, p.index):
                    runs[-1].append(p)
                else:
                    runs.append([p])
            for run in runs:
                self._send_block(concat_chunks(run), rr)

    def _send_block(self, c: SimChunk, rr: Any) -> None:
        K, R, n = c.x.shape
        m = c.sigma.shape[2]
        if c.sigma.shape != (K, R, m) or c.u.shape != (K, R, m) or len(c.index) != R:
            raise ValueError(
                f"inconsistent chunk shapes: x {c.x.shape}, sigma {c.sigma.shape}, "
                f"u {c.u.shape}, index {np.shape(c.index)}"
            )
        sc = c.scenario
        index = [int(i) for i in c.index]
        new_scenario = sc not in self._scenarios
        known = self._scenarios.setdefault(sc, [])
        added = [i for i in index if i not in known]
        known.extend(added)
        times = [
            rr.TimeColumn(TIME, duration=time_ns(c.t).astype("timedelta64[ns]")),
            rr.TimeColumn(STEP, sequence=np.asarray(c.step, dtype=np.int64)),
        ]
        for r, i in enumerate(index):
            base = f"/{sc}/subsystem/{i}"
            for name, arr, label in (
                ("state", c.x, "x"),
                ("sigma", c.sigma, "sigma"),
                ("input", c.u, "u"),
            ):
                ent = f"{base}/{name}"
                self._rec.send_columns(
                    ent, indexes=times, columns=rr.Scalars.columns(scalars=arr[:, r, :])
                )
                if ent not in self._series_named:
                    self._series_named.add(ent)
                    width = arr.shape[2]
                    names = [f"{label}{j + 1}[{i}]" for j in range(width)]
                    self._rec.log(ent, rr.SeriesLines(names=names), static=True)
        aggs = dict(c.aggregates)
        if "V" in aggs:
            v = np.asarray(aggs["V"], dtype=np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                aggs["log10_V"] = np.where(v > 0, np.log10(np.where(v > 0, v, 1.0)), np.nan)
        for name, vals in aggs.items():
            ent = f"/{sc}/network/{name}"
            self._rec.send_columns(
                ent,
                indexes=times,
                columns=rr.Scalars.columns(scalars=np.asarray(vals, dtype=np.float64)),
            )
            if ent not in self._series_named:
                self._series_named.add(ent)
                self._rec.log(ent, rr.SeriesLines(names=[name]), static=True)
        if self._blueprint and (new_scenario or added):
            self._send_blueprint()

    def _log_topology(self, summary: Mapping | None, cols: dict[str, np.ndarray]) -> None:
        import rerun as rr

        edges = edge_arrays(summary)
        n_total = int((summary or {}).get("n_subsystems") or len(cols.get("i", [])) or 0)
        if edges is None and n_total == 0:
            return
        if edges is None:
            rec = snd = np.zeros(0, dtype=np.int64)
        else:
            rec, snd, _ = edges
        if n_total and n_total <= self._max_nodes:
            nodes = np.arange(n_total)
        else:
            involved = np.unique(np.concatenate([snd, rec]))
            nodes = (
                involved[: self._max_nodes]
                if len(involved)
                else np.arange(min(n_total, self._max_nodes))
            )
        keep = np.isin(rec, nodes) & np.isin(snd, nodes)
        rec, snd = rec[keep][: self._max_edges], snd[keep][: self._max_edges]
        ids = [str(int(i)) for i in nodes]
        sampled = len(nodes) < n_total or (edges is not None and keep.sum() > len(rec))
        self._rec.log(
            "/topology",
            rr.GraphNodes(ids, labels=ids),
            rr.GraphEdges(
                [(str(int(s)), str(int(r))) for s, r in zip(snd, rec, strict=True)],
                graph_type="directed",
            ),
            static=True,
        )
        if sampled:
            self._rec.log(
                "/topology/note",
                rr.TextDocument(
                    f"Sample: {len(nodes)} of {n_total} subsystems, {len(rec)} edges drawn."
                ),
                static=True,
            )

    def _send_blueprint(self) -> None:
        self._rec.send_blueprint(
            default_blueprint(self._scenarios, self._design_keys), make_active=True
        )


def default_blueprint(scenarios: Mapping[str, list[int]], design_keys: list[str] | None = None):
    """The default layout: one column per scenario (states, sigma, inputs, log10 V, |x| and
    max|sigma|) like the paper's figures, and a design tab (bar charts, topology, summary).

    Parameters
    ----------
    scenarios : mapping of scenario -> representative indices
    design_keys : list of str, optional
        Design scalars that exist (unused keys are simply empty views).

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    import rerun.blueprint as rrb

    columns = []
    for sc, index in scenarios.items():

        def view(kind: str, title: str, sc: str = sc, index: list[int] = index):
            return rrb.TimeSeriesView(
                origin=f"/{sc}",
                contents=[f"+ /{sc}/subsystem/{i}/{kind}" for i in index] or [f"+ /{sc}/**"],
                name=f"{sc}: {title}",
            )

        columns.append(
            rrb.Vertical(
                view("state", "states x_i"),
                view("sigma", "sliding variables sigma_i"),
                view("input", "inputs u_i"),
                rrb.TimeSeriesView(
                    origin=f"/{sc}/network",
                    contents=[f"+ /{sc}/network/log10_V"],
                    name=f"{sc}: log10 V (network CLF)",
                ),
                rrb.TimeSeriesView(
                    origin=f"/{sc}/network",
                    contents=[f"+ /{sc}/network/norm_x", f"+ /{sc}/network/max_abs_sigma"],
                    name=f"{sc}: |x| and max|sigma|",
                ),
                name=sc,
            )
        )
    sim = rrb.Horizontal(*columns, name="Simulation") if columns else None
    design_views: list = [
        rrb.BarChartView(origin=f"/design/bars/{k}", name=f"{k} per subsystem") for k in BAR_CHARTS
    ]
    design_views.append(rrb.GraphView(origin="/topology", name="topology"))
    design_views.append(rrb.TextDocumentView(origin="/design/network", name="network"))
    if design_keys:
        design_views.append(
            rrb.TimeSeriesView(
                origin="/design",
                contents=[f"+ /design/{k}" for k in design_keys],
                name="design over subsystem index (timeline 'subsystem')",
            )
        )
    design = rrb.Grid(*design_views, name="Design")
    tabs = rrb.Tabs(*([sim] if sim is not None else []), design)
    return rrb.Blueprint(tabs, rrb.TimePanel(timeline=TIME), collapse_panels=False)
