"""Rerun recorder: one recording per run (``run.rrd``), optionally streamed to a live viewer.

Recording: application id ``ddism_lab``, recording id = the run's id. Timelines:

* ``sim_time`` (duration; the simulation time, ns resolution) and ``step`` (sequence; the
  integration step) for everything simulated;
* ``subsystem`` (sequence; the subsystem index) for the design.

Entities::

    /{scenario}/subsystem/{i}/state       Scalars, one series per state component (x1, x2, ...)
    /{scenario}/subsystem/{i}/sigma       Scalars, the sliding variable
    /{scenario}/subsystem/{i}/sigma_band  Scalars +eps_i, -eps_i (ISM scenarios; the band)
    /{scenario}/subsystem/{i}/input       Scalars, the applied input
    /{scenario}/network/{name}            Scalars, every aggregate the simulator streams (V,
                                          norm_x, max_abs_sigma, ..., sigma_band, clf_bound)
    /{scenario}/network/log10_V           log10 V (Rerun's plots have no log axis)
    /{scenario}/network/log10_clf_bound   log10(V(0) e^{-kappa t} + V_floor) (the CLF test)
    /{scenario}/network/sigma_ratio       max|sigma| / sigma_band (<= 1 inside the band)
    /{scenario}/network/ratio_limit       the constant 1
    /design/{alpha1,alpha2,rho,Xi,Theta,kappa_i,mu_i,K_norm,sigma_band,verified}
                                          Scalars over ``subsystem``
    /design/{Xi_max,zero}                 the small-gain margin max_j Xi_j and 0 over ``subsystem``
    /design/status                        TextLog over ``subsystem``
    /design/hist/{alpha1,rho,Xi,K_norm,Theta}  BarChart (static): distributions
    /design/bars/{alpha1,rho,Xi}          BarChart (static): per-subsystem values
    /design/summary                       TextDocument (static): certificate, margin, statistics
    /topology, /topology/note             GraphNodes + GraphEdges with positions, sampling note
    /run/config                           TextDocument (static): the composed config

The band of each representative is ``eps_i = h |C_i B_i| (Theta_i + Gamma_i)``
(:func:`ddism_lab.simulate.sigma_band_of` of its design row; ``h`` from ``sim.dt`` /
``sim.control_period``, ``Gamma`` = ``plant.gamma_bound`` of the composed config) plus the
simulator's measured ``h max|delta|`` so far, the part of the streamed ``sigma_band`` aggregate
above the largest nominal band; at the end the largest is the ``sigma_band`` metric (the
figures' line). A network of classes takes each class's ``Gamma`` from
``classes[k].plant.gamma_bound``. Without a design row or config it is the streamed network band.
The CLF bound is the simulator's ``clf_bound`` aggregate (``V(0) e^{-kappa t} + V_floor``, the
series ``clf_bound_ok`` is tested against).

Samples are sent with ``send_columns`` (columnar), in blocks of whole simulated seconds once at
least ``flush_rows`` samples or ``flush_seconds`` of simulated time are buffered, and at ``close``
(every send costs ~0.5 ms whatever its size, so few large sends keep logging cheap). The default
blueprint (:func:`ddism_lab.recorders.rerun_layout.default_blueprint`) lays out one column per
scenario in the configured order, and a Design tab.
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
from ddism_lab.recorders.rerun_layout import (
    BAND_COLOR,
    BOUND_COLOR,
    HISTOGRAMS,
    RATIO_COLOR,
    STEP,
    SUBSYSTEM,
    TIME,
    ScenarioLayout,
    default_blueprint,
    design_summary,
    histogram,
    rep_colors,
    topology_layout,
    view_bounds,
)

__all__ = ["RerunRecorder", "APP_ID", "DESIGN_SCALARS", "BAR_CHARTS", "default_blueprint"]

APP_ID = "ddism_lab"
#: Design columns logged as scalars over the ``subsystem`` timeline (when present).
DESIGN_SCALARS = (
    "alpha1", "alpha2", "rho", "Xi", "Theta", "kappa_i", "mu_i", "K_norm", "sigma_band",
)  # fmt: skip
#: Design columns also drawn as per-subsystem bar charts.
BAR_CHARTS = ("alpha1", "alpha2", "Theta", "rho", "Xi")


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
        # A file keeps the blueprint of the design (read if the run dies) and the final one; a
        # live viewer also gets one whenever a scenario or representative appears.
        self._live = bool(spawn or connect)
        self._max_nodes = int(max_graph_nodes)
        self._max_edges = int(max_graph_edges)
        self._scenarios: dict[str, list[int]] = {}
        self._series_named: set[str] = set()
        self._design_keys: list[str] = []
        self._hists: list[str] = []
        self._bars: list[str] = []
        self._has_topology = False
        self._topo_bounds: tuple | None = None
        self._topo_note = ""
        self._facts: dict[str, Any] = {}
        self._band: dict[int, float] = {}
        self._band_max = 0.0
        controllers, self._h, self._gamma = _scenario_settings(config)
        self._gammas = _class_gammas(config)
        self._configured = {name: k for k, name in enumerate(controllers)}
        self._layouts: dict[str, ScenarioLayout] = {
            name: ScenarioLayout(name, ctrl) for name, ctrl in controllers.items()
        }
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
        """Design scalars over ``subsystem``, distributions, the summary text and the topology."""
        import rerun as rr

        self._check_open()
        cols = design_columns(table)
        idx = np.asarray(cols["i"], dtype=np.int64)
        order = np.argsort(idx, kind="stable")
        idx = idx[order]
        cols = {k: np.asarray(v)[order] for k, v in cols.items()}
        mats = _matrix_columns(table, ("K", "C", "B_hat"))
        mats = {k: v[order] for k, v in mats.items() if len(v) == len(order)}
        if "K" in mats:
            cols["K_norm"] = np.full(len(idx), np.nan)
            for _cls, rows in _class_rows(cols):
                K = _stacked(mats["K"], rows)
                if K is not None:
                    cols["K_norm"][rows] = _rows_norm(K)
        band = self._band_of(cols, mats)
        if band is not None:
            cols["sigma_band"] = band
            self._band = dict(zip(idx.tolist(), band.tolist(), strict=True))
            self._band_max = float(np.nanmax(band)) if np.isfinite(band).any() else 0.0
        timeline = [rr.TimeColumn(SUBSYSTEM, sequence=idx)]
        keys = [k for k in DESIGN_SCALARS if k in cols]
        if "verified" in cols:
            keys.append("verified")
        for k in keys:
            vals = np.asarray(cols[k], dtype=np.float64)
            if len(vals):
                self._rec.send_columns(
                    f"/design/{k}", indexes=timeline, columns=rr.Scalars.columns(scalars=vals)
                )
        if "Xi" in cols and len(idx):  # the small-gain margin against 0, beside Xi_j
            xi = np.asarray(cols["Xi"], dtype=np.float64)
            max_xi = float(np.nanmax(xi)) if np.isfinite(xi).any() else float("nan")
            for name, val, color in (("Xi_max", max_xi, BOUND_COLOR), ("zero", 0.0, BAND_COLOR)):
                self._rec.send_columns(
                    f"/design/{name}",
                    indexes=[rr.TimeColumn(SUBSYSTEM, sequence=idx[[0, -1]])],
                    columns=rr.Scalars.columns(scalars=np.full(2, val)),
                )
                label = "max_j Xi_j (margin)" if name == "Xi_max" else "0"
                self._rec.log(
                    f"/design/{name}", rr.SeriesLines(names=[label], colors=[color]), static=True
                )
                keys.append(name)
        if "status" in cols and len(idx):
            status = np.asarray(cols["status"]).astype(str)
            ok = np.isin(status, ["ok", "certified", "OK"])
            self._rec.send_columns(
                "/design/status",
                indexes=timeline,
                columns=rr.TextLog.columns(
                    text=status.tolist(), level=np.where(ok, "INFO", "WARN").tolist()
                ),
            )
        bars = []
        for k in BAR_CHARTS:  # per-subsystem values, grouped by scale in the Design tab
            if k in cols and len(idx):
                bars.append(k)
                vals = np.nan_to_num(np.asarray(cols[k], dtype=np.float64), nan=0.0)
                self._rec.log(
                    f"/design/bars/{k}",
                    rr.BarChart(vals, abscissa=idx.astype(np.float64)),
                    static=True,
                )
        hists = []
        for k, _title in HISTOGRAMS:
            if k in cols and len(idx):
                counts, centres, width = histogram(
                    np.asarray(cols[k], dtype=np.float64), include=0.0 if k == "Xi" else None
                )
                if len(counts):
                    self._rec.log(
                        f"/design/hist/{k}",
                        rr.BarChart(counts, abscissa=centres, widths=np.full(len(counts), width)),
                        static=True,
                    )
                    hists.append(k)
        self._design_keys, self._hists, self._bars = keys, hists, bars
        note = self._log_topology(network_summary, cols)
        text, self._facts = design_summary(
            cols, summary_scalars(network_summary), topology_note=note
        )
        self._rec.log(
            "/design/summary", rr.TextDocument(text, media_type="text/markdown"), static=True
        )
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
            if self._blueprint and self._scenarios:
                self._send_blueprint()  # every scenario, and the figures' sigma zoom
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
        lay = self._layouts.setdefault(sc, ScenarioLayout(sc))
        new_scenario = sc not in self._scenarios
        known = self._scenarios.setdefault(sc, [])
        added = [i for i in index if i not in known]
        known.extend(added)
        lay.index = list(known)
        aggs = dict(c.aggregates)
        net_band = aggs.get("sigma_band")
        has_band = net_band is not None and bool(np.nanmax(net_band, initial=0.0) > 0)
        changed = has_band != lay.has_band or ("clf_bound" in aggs) != lay.has_bound
        lay.has_band, lay.has_bound = has_band, "clf_bound" in aggs
        times = [
            rr.TimeColumn(TIME, duration=time_ns(c.t).astype("timedelta64[ns]")),
            rr.TimeColumn(STEP, sequence=np.asarray(c.step, dtype=np.int64)),
        ]
        ends = [0, K - 1] if K > 1 else [0]  # a constant line needs only its ends
        end_times = [
            rr.TimeColumn(TIME, duration=time_ns(c.t[ends]).astype("timedelta64[ns]")),
            rr.TimeColumn(STEP, sequence=np.asarray(c.step, dtype=np.int64)[ends]),
        ]
        for r, i in enumerate(index):
            base = f"/{sc}/subsystem/{i}"
            k = known.index(i)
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
                    self._rec.log(
                        ent, rr.SeriesLines(names=names, colors=rep_colors(k, width)), static=True
                    )
            if has_band:
                eps = self._eps(i, net_band)
                ent = f"{base}/sigma_band"
                self._rec.send_columns(
                    ent,
                    indexes=end_times,
                    columns=rr.Scalars.columns(scalars=np.outer(np.ones(len(ends)), [eps, -eps])),
                )
                if ent not in self._series_named:
                    self._series_named.add(ent)
                    self._rec.log(
                        ent,
                        rr.SeriesLines(
                            names=[f"+eps[{i}]", f"-eps[{i}]"],
                            colors=[BAND_COLOR, BAND_COLOR],
                            widths=[1.0, 1.0],
                        ),
                        static=True,
                    )
        with np.errstate(divide="ignore", invalid="ignore"):
            for src, dst in (("V", "log10_V"), ("clf_bound", "log10_clf_bound")):
                if src in aggs:
                    v = np.asarray(aggs[src], dtype=np.float64)
                    aggs[dst] = np.where(v > 0, np.log10(np.where(v > 0, v, 1.0)), np.nan)
            if has_band and "max_abs_sigma" in aggs:
                aggs["sigma_ratio"] = np.asarray(aggs["max_abs_sigma"], float) / net_band
                aggs["ratio_limit"] = np.ones(len(ends))  # logged at the block's ends
                top = float(np.nanmax(aggs["sigma_ratio"], initial=0.0))
                lay.max_ratio = float(np.nanmax([lay.max_ratio, top]))
                lay.band = max(lay.band, max(self._eps(i, net_band) for i in known))
        style = {
            "log10_V": ("log10 V", (31, 119, 180)),
            "log10_clf_bound": ("log10(V(0) e^(-kappa t) + V_floor)", BOUND_COLOR),
            "clf_bound": ("V(0) e^(-kappa t) + V_floor", BOUND_COLOR),
            "sigma_ratio": ("max|sigma| / band", RATIO_COLOR),
            "ratio_limit": ("1 (band edge)", BOUND_COLOR),
            "sigma_band": ("band (max_i eps_i)", BAND_COLOR),
        }
        for name, vals in aggs.items():
            ent = f"/{sc}/network/{name}"
            self._rec.send_columns(
                ent,
                indexes=end_times if name == "ratio_limit" else times,
                columns=rr.Scalars.columns(scalars=np.asarray(vals, dtype=np.float64)),
            )
            if ent not in self._series_named:
                self._series_named.add(ent)
                label, color = style.get(name, (name, None))
                self._rec.log(
                    ent,
                    rr.SeriesLines(names=[label], colors=[color] if color else None),
                    static=True,
                )
        if self._blueprint and self._live and (new_scenario or added or changed):
            self._send_blueprint()

    def _log_topology(self, summary: Mapping | None, cols: dict[str, np.ndarray]) -> str:
        """Draw the topology with positions that fit it; returns the sampling note."""
        import rerun as rr

        edges = edge_arrays(summary)
        n_total = int((summary or {}).get("n_subsystems") or len(cols.get("i", [])) or 0)
        if edges is None and n_total == 0:
            self._has_topology = False
            return ""
        rec, snd = (edges[0], edges[1]) if edges is not None else (np.zeros(0, int),) * 2
        d = topology_layout(
            str((summary or {}).get("name", "")),
            str((summary or {}).get("kind", "")),
            n_total,
            rec,
            snd,
            max_nodes=self._max_nodes,
            max_edges=self._max_edges,
        )
        ids = [str(int(i)) for i in d.nodes]
        self._rec.log(
            "/topology",
            rr.GraphNodes(
                ids,
                labels=ids,
                positions=d.positions,
                show_labels=len(ids) <= 60,
                radii=np.full(len(ids), 4.0 if len(ids) > 60 else 8.0),
            ),
            rr.GraphEdges(
                [(str(int(s)), str(int(r))) for s, r in zip(d.senders, d.receivers, strict=True)],
                graph_type="directed" if d.directed else "undirected",
            ),
            static=True,
        )
        self._rec.log("/topology/note", rr.TextDocument(d.note), static=True)
        self._has_topology = True
        self._topo_bounds = view_bounds(d.positions)
        self._topo_note = d.note
        return d.note

    def _send_blueprint(self) -> None:
        self._rec.send_blueprint(
            default_blueprint(
                self._ordered_scenarios(),
                design_keys=self._design_keys,
                histograms=self._hists,
                bars=self._bars,
                topology=self._has_topology,
                topology_bounds=self._topo_bounds,
                topology_note=self._topo_note,
            ),
            make_active=True,
        )

    def _ordered_scenarios(self) -> list[ScenarioLayout]:
        """Scenarios with data, configured ones first (in ``sim.scenarios`` order), then others
        as seen; before any data arrived (a live viewer) the configured ones."""
        known = [s for s in self._layouts.values() if s.index]
        if not known:
            known = [s for s in self._layouts.values() if s.name in self._configured]
        return sorted(known, key=lambda s: self._configured.get(s.name, len(self._configured)))

    def _eps(self, i: int, net_band: np.ndarray) -> float:
        """Band of representative i in this block: its nominal ``h |C_i B_i| (Theta_i +
        Gamma_i)`` plus the simulator's measured ``h max|delta|`` (the part of the streamed
        ``sigma_band`` above the largest nominal band); the network's band without a design row."""
        held = float(np.nanmax(net_band))
        if i not in self._band:
            return held
        return self._band[i] + max(0.0, held - self._band_max)

    def _band_of(self, cols: dict[str, np.ndarray], mats: dict[str, np.ndarray]):
        """``eps_i`` of every subsystem (``ddism_lab.simulate.sigma_band_of``), or None."""
        if self._h is None or "Theta" not in cols or "C" not in mats or "B_hat" not in mats:
            return None
        from ddism_lab.simulate.bounds import sigma_band_of

        theta = np.asarray(cols["Theta"], float)
        eps = np.full(len(theta), np.nan)
        for cls, rows in _class_rows(cols):
            gamma = self._gammas.get(cls, self._gamma) if cls is not None else self._gamma
            C, B = _stacked(mats["C"], rows), _stacked(mats["B_hat"], rows)
            if gamma is None or C is None or B is None:
                continue  # no Gamma for this class: its representatives get the network band
            ok = _finite_rows(C) & _finite_rows(B) & np.isfinite(theta[rows])  # failed: NaN
            if ok.any():
                eps[rows[ok]] = sigma_band_of(C[ok], B[ok], theta[rows][ok], gamma, self._h)
        return eps if np.isfinite(eps).any() else None


def _object_rows(rows: list) -> np.ndarray:
    out = np.empty(len(rows), dtype=object)
    for k, v in enumerate(rows):
        a = np.asarray(v if v is not None else np.nan, float)
        out[k] = a[None, :] if a.ndim == 1 else a
    return out


def _class_rows(cols: dict[str, np.ndarray]) -> list[tuple[str | None, np.ndarray]]:
    """Row indices per class (``class`` column of a network of classes), or all rows."""
    n = len(cols.get("i", []))
    if "class" not in cols:
        return [(None, np.arange(n))]
    names = np.asarray(cols["class"]).astype(str)
    return [(str(c), np.flatnonzero(names == c)) for c in dict.fromkeys(names.tolist())]


def _stacked(a: np.ndarray, rows: np.ndarray) -> np.ndarray | None:
    """The rows of a matrix column as one (len(rows), r, c) float array, or None."""
    if a.dtype != object:
        return a[rows]
    try:
        return np.stack([a[r] for r in rows]).astype(float)
    except ValueError:  # different shapes within the rows
        return None


def _finite_rows(a: np.ndarray) -> np.ndarray:
    return np.isfinite(a.reshape(len(a), -1)).all(axis=1)


def _rows_norm(a: np.ndarray) -> np.ndarray:
    """Spectral norm of every finite matrix row (NaN for a failed subsystem's)."""
    out = np.full(len(a), np.nan)
    ok = _finite_rows(a)
    if ok.any():
        out[ok] = np.linalg.norm(a[ok], 2, axis=(1, 2))
    return out


def _matrix_columns(table: Any, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Matrix-valued design columns (``K``, ``C``, ``B_hat``) as (N, rows, cols) arrays, or as
    object arrays of per-row matrices when their shapes differ (networks of classes)."""
    out: dict[str, np.ndarray] = {}
    if table is None:
        return out
    try:
        import pyarrow as pa
    except ImportError:  # pragma: no cover
        pa = None
    for name in names:
        try:
            if pa is not None and isinstance(table, pa.Table | pa.RecordBatch):
                if name not in table.column_names:
                    continue
                col = table.column(name)
                if isinstance(col, pa.ChunkedArray):
                    col = col.combine_chunks()
                if not pa.types.is_fixed_size_list(col.type):  # one shape per class
                    out[name] = _object_rows(col.to_pylist())
                    continue
                shape = [len(col)]
                while pa.types.is_fixed_size_list(col.type):
                    shape.append(col.type.list_size)
                    col = col.flatten()
                arr = np.asarray(col.to_numpy(zero_copy_only=False), float).reshape(shape)
            else:
                if name not in table:
                    continue
                rows = [np.asarray(v, float) for v in table[name]]
                try:
                    arr = np.asarray(rows, float)
                except ValueError:  # ragged: one shape per class
                    out[name] = _object_rows(rows)
                    continue
        except (ValueError, TypeError, KeyError):
            continue
        if arr.ndim == 2:
            arr = arr[:, None, :]
        if arr.ndim == 3:
            out[name] = arr
    return out


def _scenario_settings(config: Mapping | None) -> tuple[dict[str, str], float | None, float | None]:
    """Configured scenario order and controllers, the control period h and plant.gamma_bound
    (None for a network of classes: see :func:`_class_gammas`)."""
    cfg = dict(config or {})
    sim = cfg.get("sim") or {}
    order: dict[str, str] = {}
    h = gamma = None
    try:
        from ddism_lab.simulate.settings import SimSettings

        s = SimSettings.from_config(sim)
        order = {sc.name: sc.controller for sc in s.scenarios} if s.enabled else {}
        h = s.control_every * s.dt
    except Exception:  # noqa: BLE001 - a recorder draws what it can; the simulator validates
        for sc in sim.get("scenarios") or []:
            if isinstance(sc, Mapping) and sc.get("name"):
                order[str(sc["name"])] = str(sc.get("controller", sc["name"]))
    g = (cfg.get("plant") or {}).get("gamma_bound")
    try:
        gamma = float(g) if g is not None and not cfg.get("classes") else None
    except (TypeError, ValueError):
        gamma = None
    return order, h, gamma


def _class_gammas(config: Mapping | None) -> dict[str, float]:
    """``classes[k].plant.gamma_bound`` by class name (networks of classes)."""
    out: dict[str, float] = {}
    for c in (config or {}).get("classes") or []:
        try:
            out[str(c["name"])] = float(c["plant"]["gamma_bound"])
        except (KeyError, TypeError, ValueError):
            continue
    return out
