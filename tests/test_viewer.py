"""What the viewers show, checked on the files of a smoke run (not hoped).

The Rerun recording is read back with ``rerun.chunk.RrdReader``: its data and its active
blueprint. Every view's entities must exist on the timeline that view uses (the time panel's for
time series, the query's for tables, static data for bar charts, graphs and texts); the band
``+-eps_i`` and the CLF bound must be there with the simulator's numbers; the scenario columns must
come in the configured order. The Foxglove layout must name only topics and fields the MCAP file
holds.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ddism_lab.config import compose
from ddism_lab.pipeline import run
from ddism_lab.recorders.base import SimChunk
from ddism_lab.recorders.foxglove_layout import LAYOUT_FILE, foxglove_layout, layout_paths
from ddism_lab.recorders.recovery import read_mcap, read_rrd, rrd_scalars
from ddism_lab.recorders.rerun_layout import fmt4, layout_of_recording, topology_layout
from ddism_lab.recorders.rerun_recorder import APP_ID, RerunRecorder
from ddism_lab.simulate import sigma_band_of

SMOKE = ["experiment=smoke", "sim.figures=false", "logger=all"]
SUBSYSTEM_TAB = "select timeline 'subsystem'"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    res = run(compose(SMOKE), out_dir=out)
    return out, res


# ------------------------------------------------------------------ reading the blueprint back
def _components(chunks) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for c in chunks:
        rb = c.to_record_batch()
        d = out.setdefault(c.entity_path, {})
        for name in rb.schema.names:
            if ":" in name:
                vals = [v for v in rb.column(name).to_pylist() if v is not None]
                if vals:
                    d[name] = vals[-1]
    return out


def read_blueprint(path: Path) -> dict[str, dict]:
    """The active blueprint (the last one sent) as {entity: {component: value}}."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    best, latest = None, None
    for store in reader.blueprints():
        assert store.application_id == APP_ID
        chunks = reader.stream(store=store).to_chunks()
        t = max(max(c.to_record_batch().column("log_time").to_pylist()) for c in chunks)
        if latest is None or t > latest:
            best, latest = chunks, t
    assert best is not None, "the recording has no blueprint"
    return _components(best)


def _first(v):
    return v[0] if isinstance(v, list) and len(v) == 1 else v


def views_by_tab(bp: dict[str, dict]) -> dict[str, list[dict]]:
    """{tab name: [view, ...]} with each view's class, name, origin, query, timeline."""
    tabs_ent = next(e for e, c in bp.items() if "ContainerBlueprint:active_tab" in c)

    def walk(ent: str) -> list[str]:
        comp = bp[ent]
        if "ViewBlueprint:class_identifier" in comp:
            return [ent]
        kids = comp.get("ContainerBlueprint:contents") or []
        return [v for k in kids for v in walk("/" + k.lstrip("/"))]

    out: dict[str, list[dict]] = {}
    for tab in bp[tabs_ent]["ContainerBlueprint:contents"]:
        tab = "/" + tab.lstrip("/")
        name = _first(bp[tab].get("ContainerBlueprint:display_name", ["?"]))
        views = []
        for v in walk(tab):
            comp = bp[v]
            views.append(
                {
                    "class": _first(comp["ViewBlueprint:class_identifier"]),
                    "name": _first(comp.get("ViewBlueprint:display_name")),
                    "origin": _first(comp["ViewBlueprint:space_origin"]),
                    "query": bp.get(f"{v}/ViewContents", {}).get("ViewContents:query", []),
                    "timeline": _first(
                        bp.get(f"{v}/DataframeQuery", {}).get("DataframeQuery:timeline")
                    ),
                    "y_range": bp.get(f"{v}/ScalarAxis", {}).get("ScalarAxis:range"),
                }
            )
        out[name] = views
    return out


def _included(view: dict, entities: set[str]) -> set[str]:
    """Entities a view's query includes (``+ path``, ``+ path/**``; ``$origin`` expanded)."""
    got: set[str] = set()
    for expr in view["query"]:
        expr = expr.replace("$origin", view["origin"].rstrip("/")).strip()
        assert not expr.startswith("-"), f"{view['name']}: unexpected exclusion {expr!r}"
        path = expr.removeprefix("+").strip()
        if path.endswith("/**"):
            base = path[:-3]
            hit = {e for e in entities if e == base or e.startswith(base + "/")}
        else:
            hit = {path} & entities
        assert hit, f"view {view['name']!r}: {path} matches no entity of the recording"
        got |= hit
    return got


# ------------------------------------------------------------------ the recording
def test_every_view_shows_data_on_the_timeline_it_uses(smoke):
    out, _ = smoke
    rrd = out / "run.rrd"
    timed = read_rrd(rrd)
    static = read_rrd(rrd, static=True)
    entities = set(timed) | set(static)
    bp = read_blueprint(rrd)
    panel_timeline = _first(bp["/time_panel"]["TimePanelBlueprint:timeline"])
    assert panel_timeline == "sim_time"
    tabs = views_by_tab(bp)
    assert list(tabs)[:2] == ["Simulation", "Design"]
    n_views = 0
    for tab, views in tabs.items():
        for view in views:
            ents = _included(view, entities)
            n_views += 1
            kind = view["class"]
            if kind in ("TimeSeries", "Dataframe"):
                timeline = view["timeline"] or panel_timeline
                if kind == "TimeSeries" and SUBSYSTEM_TAB in tab:
                    timeline = "subsystem"  # the tab asks to switch the time panel
                for e in ents:
                    frame = timed.get(e)
                    assert frame is not None and timeline in frame, (
                        f"{tab} / {view['name']}: {e} has no data on timeline {timeline!r}"
                    )
                    assert frame[timeline].notna().any()
            elif kind == "BarChart":
                for e in ents:
                    assert "BarChart:values" in static.get(e, {}), f"{e}: no bar chart"
            elif kind == "Graph":
                assert any("GraphNodes:node_ids" in static.get(e, {}) for e in ents)
            elif kind == "TextDocument":
                assert all("TextDocument:text" in static.get(e, {}) for e in ents)
            else:
                pytest.fail(f"unexpected view class {kind}")
    assert n_views >= 20
    # the per-subsystem design table uses the subsystem timeline by itself
    (table,) = [v for v in tabs["Design"] if v["class"] == "Dataframe"]
    assert table["timeline"] == "subsystem"
    assert any(v["origin"] == "/topology/note" for v in tabs["Design"])
    (graph,) = [v for v in tabs["Design"] if v["class"] == "Graph"]
    assert graph["name"] == "topology: All 8 subsystems and 8 edges drawn (ring, as a circle)."


def test_band_and_clf_bound_are_the_simulators(smoke):
    out, res = smoke
    rrd = out / "run.rrd"
    frames = read_rrd(rrd)
    sims = res.metrics["sim"]["scenarios"]
    table = pq.read_table(out / "design.parquet")
    cfg = compose(SMOKE)
    h = float(cfg.sim.control_period or cfg.sim.dt)
    C = np.array(table.column("C").to_pylist(), float)
    B = np.array(table.column("B_hat").to_pylist(), float)
    eps = sigma_band_of(C, B, table.column("Theta").to_numpy(), cfg.plant.gamma_bound, h)
    tabs = views_by_tab(read_blueprint(rrd))
    sim_views = {v["name"]: v for v in tabs["Simulation"]}
    ism = sims["ism"]
    reps = ism["representatives"]
    # eps_i = h |C_i B_i| (Theta_i + Gamma_i) plus the simulator's measured h max|delta|
    measured = ism["sigma_band"] - ism["sigma_band_nominal"]
    assert ism["sigma_band_nominal"] == pytest.approx(eps.max(), rel=1e-12)
    got = []
    for i in reps:
        band = rrd_scalars(frames[f"/ism/subsystem/{i}/sigma_band"])
        assert np.all(band[:, 0] >= eps[i] * (1 - 1e-12)) and np.array_equal(
            band[:, 1], -band[:, 0]
        )
        assert band[-1, 0] == pytest.approx(eps[i] + measured, rel=1e-12)
        sigma = rrd_scalars(frames[f"/ism/subsystem/{i}/sigma"])
        assert np.all(np.abs(sigma[1:]) <= ism["sigma_band"] * (1 + 1e-9)), "sigma left its band"
        got.append(band[-1, 0])
    # the same number as the simulator's metric and the figures' line
    assert max(got) == pytest.approx(ism["sigma_band"], rel=1e-12)
    (sigma_view,) = [v for n, v in sim_views.items() if n.startswith("ism: sigma_i")]
    shown = _included(sigma_view, set(frames))
    assert {f"/ism/subsystem/{i}/sigma_band" for i in reps} <= shown
    lo, hi = _first(sigma_view["y_range"])  # the figures' zoom: max|sigma| <= 1.5 eps
    assert lo == pytest.approx(-2.2 * max(got), rel=1e-6) and hi == pytest.approx(-lo)
    ratio = rrd_scalars(frames["/ism/network/sigma_ratio"])[:, 0]
    mas = rrd_scalars(frames["/ism/network/max_abs_sigma"])[:, 0]
    net_band = rrd_scalars(frames["/ism/network/sigma_band"])[:, 0]
    assert net_band[-1] == pytest.approx(ism["sigma_band"], rel=1e-12)
    assert np.allclose(ratio, mas / net_band) and ratio[1:].max() <= 1 + 1e-9
    assert "/iss_only/network/sigma_ratio" not in frames  # no band without the ISM
    for name, sm in sims.items():
        f = frames[f"/{name}/network/log10_clf_bound"]
        t = f["sim_time"].to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
        bound = sm["V0"] * np.exp(-sm["kappa"] * t) + sm["clf_floor"]
        assert np.allclose(rrd_scalars(f)[:, 0], np.log10(bound), rtol=1e-12, atol=1e-12)
        logv = rrd_scalars(frames[f"/{name}/network/log10_V"])[:, 0]
        assert sm["clf_bound_ok"] and np.all(logv <= np.log10(bound) + 1e-9)
        (vview,) = [v for n, v in sim_views.items() if n.startswith(f"{name}: log10 V")]
        assert f"/{name}/network/log10_clf_bound" in _included(vview, set(frames))


def test_design_tab_texts_and_topology(smoke):
    out, res = smoke
    static = read_rrd(out / "run.rrd", static=True)
    text = static["/design/summary"]["TextDocument:text"][0][0]
    xi = res.certificate.Xi
    assert f"max_j Xi_j = **{fmt4(float(np.max(xi)))}**" in text
    assert "the small-gain condition holds" in text
    binding = [int(b) for b in res.certificate.binding]
    named = re.search(r"Binding subsystems \(largest Xi_j\): (.*)", text).group(1)
    assert [int(m) for m in re.findall(r"(\d+) \(", named)] == binding
    table = text.split("### Small-gain")[0]
    assert f"| kappa | {fmt4(res.certificate.kappa)} |" in table
    for number in re.findall(r"\| (-?[0-9.]+(?:e[-+]?\d+)?) \|", table):
        digits = re.sub(r"e.*|[-.]", "", number).lstrip("0")
        assert len(digits) <= 4, f"{number} has more than 4 significant digits"
    topo = static["/topology"]
    pos = np.array([list(p) for p in topo["GraphNodes:positions"][0]], float)
    radius = np.hypot(*(pos - pos.mean(axis=0)).T)
    assert np.allclose(radius, radius[0], rtol=1e-5), "the ring is not drawn as a circle"
    assert "All 8 subsystems" in static["/topology/note"]["TextDocument:text"][0][0]


def test_scenario_columns_follow_the_configuration(tmp_path):
    """Columns in ``sim.scenarios`` order whatever order the scenarios' chunks arrive in."""
    cfg = {"sim": {"scenarios": [{"name": "zeta", "controller": "ism"},
                                 {"name": "alpha", "controller": "iss_only"}]}}  # fmt: skip
    path = tmp_path / "run.rrd"
    rec = RerunRecorder(run_id="order", path=path, config=cfg)
    rec.log_design({"i": np.arange(3), "alpha1": np.ones(3)}, {"n_subsystems": 3})
    for sc in ("alpha", "zeta"):  # the configured last arrives first
        t = np.arange(5) * 1e-3
        rec.log_chunk(
            SimChunk(sc, t, np.arange(5), np.array([0, 2]), np.zeros((5, 2, 2)),
                     np.zeros((5, 2, 1)), np.zeros((5, 2, 1)), {"V": np.ones(5)})
        )  # fmt: skip
    rec.close()
    tabs = views_by_tab(read_blueprint(path))
    columns = [v["name"].split(":")[0] for v in tabs["Simulation"]]
    assert columns == sorted(columns, key=["zeta", "alpha"].index)
    assert columns.count("zeta") > 0 and columns.count("alpha") > 0
    from rerun.chunk import RrdReader

    (entry,) = RrdReader(str(path)).recordings()
    assert entry.application_id == "ddism_lab"


def test_a_network_with_failed_subsystems_is_drawn_not_a_crash(tmp_path):
    """NaN design rows (failed subsystems): the summary says so, the plots skip them."""
    import pyarrow as pa

    N = 6
    nan = np.nan
    lst = pa.FixedSizeListArray.from_arrays
    C = np.tile([0.0, 1.0], N)
    C[:2] = nan
    table = pa.table(
        {
            "i": np.arange(N),
            "status": ["certified"] * 5 + ["sdp_infeasible"],
            "verified": [True] * 5 + [False],
            "alpha1": [0.27] * 5 + [nan],
            "rho": [1e-4] * 5 + [nan],
            "Theta": [20.1] * 5 + [nan],
            "Xi": [-0.9, -0.8, -0.7, -0.95, -0.5, nan],
            "C": lst(lst(pa.array(C), 2), 1),
            "B_hat": lst(lst(pa.array(np.tile([0.0, 1.0], N)), 1), 2),
        }
    )
    cfg = {"sim": {"enabled": False}, "plant": {"gamma_bound": 20.0}}
    path = tmp_path / "run.rrd"
    rec = RerunRecorder(run_id="failed", path=path, config=cfg)
    rec.log_design(table, {"n_subsystems": N, "certified": False, "kappa": nan})
    rec.close()
    static = read_rrd(path, static=True)
    text = static["/design/summary"]["TextDocument:text"][0][0]
    assert "1 subsystem(s) without a certificate" in text and "not certified" in text
    assert "Binding subsystems (largest Xi_j): 4 (-0.5), 2 (-0.7)" in text
    assert "| kappa |  |" in text  # non-finite: blank, not 'nan'
    hist = static["/design/hist/Xi"]
    assert sum(hist["BarChart:values"][0][0]["buffer"]) == 5  # the finite ones
    tabs = views_by_tab(read_blueprint(path))
    assert "Simulation" not in tabs  # no simulation, no empty columns


def test_networks_of_classes_get_each_class_band(tmp_path):
    """Per-class shapes (list columns) and per-class Gamma_i from ``classes[k].plant``."""
    import pyarrow as pa

    rng = np.random.default_rng(3)
    Ca, Ba = rng.random((2, 1, 2)), rng.random((2, 2, 1))  # class a: n = 2, m = 1
    Cb, Bb = rng.random((2, 2, 3)), rng.random((2, 3, 2))  # class b: n = 3, m = 2
    table = pa.table(
        {
            "i": np.arange(4),
            "class": ["a", "b", "a", "b"],
            "Theta": [20.1, 15.0, 20.1, 15.0],
            "C": [Ca[0].tolist(), Cb[0].tolist(), Ca[1].tolist(), Cb[1].tolist()],
            "B_hat": [Ba[0].tolist(), Bb[0].tolist(), Ba[1].tolist(), Bb[1].tolist()],
        }
    )
    cfg = {
        "sim": {"dt": 1e-4, "control_period": 2e-4, "enabled": False},
        "plant": {"gamma_bound": 20.0},  # the default group, not the classes' bound
        "classes": [
            {"name": "a", "plant": {"gamma_bound": 20.0}},
            {"name": "b", "plant": {"gamma_bound": 14.15}},
        ],
    }
    path = tmp_path / "run.rrd"
    rec = RerunRecorder(run_id="classes", path=path, config=cfg)
    rec.log_design(table, {"n_subsystems": 4})
    rec.close()
    got = rrd_scalars(read_rrd(path)["/design/sigma_band"])[:, 0]
    want_a = sigma_band_of(Ca, Ba, np.array([20.1, 20.1]), 20.0, 2e-4)
    want_b = sigma_band_of(Cb, Bb, np.array([15.0, 15.0]), 14.15, 2e-4)
    assert np.allclose(got, [want_a[0], want_b[0], want_a[1], want_b[1]], rtol=1e-12)


# ------------------------------------------------------------------ topology drawings
def _ring(n):
    i = np.arange(n)
    return (i + 1) % n, i


def test_topology_positions_fit_the_topology():
    rec, snd = _ring(2000)
    d = topology_layout("ring", "sparse", 2000, rec, snd, max_nodes=200)
    assert d.note.startswith("Sample: 200 of 2000 subsystems, 199 edges drawn")
    r = np.hypot(*d.positions.T)
    assert np.allclose(r, r[0]) and len(d.nodes) == 200
    i = np.arange(1, 30)
    d = topology_layout("line", "sparse", 30, i, i - 1)
    assert d.layout == "rows" and len(set(d.positions[:, 1])) > 1  # wrapped into rows
    i = np.arange(1, 15)
    d = topology_layout("binary_tree", "sparse", 15, i, (i - 1) // 2)
    depth = np.floor(np.log2(np.arange(15) + 1))
    assert np.array_equal(
        np.argsort(d.positions[:, 1], kind="stable"), np.argsort(depth, kind="stable")
    )
    d = topology_layout("star", "sparse", 9, np.arange(1, 9), np.zeros(8, int))
    assert np.allclose(d.positions[0], 0) and np.allclose(
        np.hypot(*d.positions[1:].T), np.hypot(*d.positions[1])
    )
    rows, cols = 4, 6
    idx = np.arange(rows * cols)
    right = idx[(idx % cols) < cols - 1]
    down = idx[idx < (rows - 1) * cols]
    rec = np.r_[right + 1, down + cols]
    snd = np.r_[right, down]
    d = topology_layout("grid", "sparse", rows * cols, rec, snd)
    P = d.positions  # node 7 is row 1, column 1 of the 6-column grid
    assert d.layout == "grid" and np.allclose(P[7] - P[0], (P[1] - P[0]) + (P[6] - P[0]))
    assert P[1][1] == P[0][1] and P[6][0] == P[0][0]
    d = topology_layout("fully_connected", "all_to_all", 1000, np.zeros(0), np.zeros(0))
    assert len(d.nodes) == 24 and len(d.senders) == 24 * 23 // 2 and not d.directed


def test_layout_of_recording_rebuilds_the_default_blueprint_arguments(smoke):
    out, _ = smoke
    ents = sorted(set(read_rrd(out / "run.rrd")) | set(read_rrd(out / "run.rrd", static=True)))
    scen, keys, hists, bars, topo = layout_of_recording(ents, ["iss_only", "ism"])
    assert [s.name for s in scen] == ["iss_only", "ism"]
    assert [s.has_band for s in scen] == [False, True] and all(s.has_bound for s in scen)
    assert {"alpha1", "rho", "Xi"} <= set(hists) and "Xi" in bars and topo


# ------------------------------------------------------------------ Foxglove
def test_foxglove_layout_is_shipped_and_names_what_the_mcap_holds(smoke):
    out, _ = smoke
    shipped = json.loads(LAYOUT_FILE.read_text())
    assert shipped == foxglove_layout(), "run python -m ddism_lab.recorders.foxglove_layout"
    log = read_mcap(out / "run.mcap")
    fields: dict[str, set[str]] = {}
    for topic in {p.split(".")[0] for p in layout_paths(shipped)}:
        frame = log.frame(topic)
        assert len(frame), f"{topic}: no messages in run.mcap"
        fields[topic] = set(frame.columns)
    for path in layout_paths(shipped):
        topic, *rest = path.split(".")
        rest = [r for r in rest if not r.startswith("@")]
        if rest:
            assert rest[0] in fields[topic], f"{path}: no field {rest[0]!r} on {topic}"
    modifiers = {m for p in layout_paths(shipped) for m in re.findall(r"\.@(\w+)", p)}
    assert modifiers <= {"negative", "log10"}
    panels = shipped["configById"]
    assert any(
        any(s["value"].endswith("sigma_band.@negative") for s in c.get("paths", []))
        for c in panels.values()
    )
    assert any(
        any(s["value"].endswith("clf_bound.@log10") for s in c.get("paths", []))
        for c in panels.values()
    )


def test_readme_points_to_the_layout():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "ddism_lab/layouts/foxglove.json" in readme
