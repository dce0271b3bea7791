"""What the Rerun viewer shows: the default blueprint, the topology drawing and the design texts.

Kept apart from :mod:`ddism_lab.recorders.rerun_recorder` (which streams the data) so that the
layout can be read, tested and changed on its own. Everything here is pure (no recording): the
recorder calls these functions and logs what they return.

* :func:`default_blueprint` -- two tabs. **Simulation**: one column per scenario, in the order of
  ``sim.scenarios``: states, sliding variables with their band ``+-eps_i`` (ISM scenarios),
  inputs, ``log10 V`` with the CLF bound ``log10(V(0) e^{-kappa t} + V_floor)``, ``max|sigma| /
  band`` (ISM) and ``|x|``. **Design**: the summary (network certificate to 4 significant digits,
  the small-gain margin ``max_j Xi_j`` against 0 and the binding subsystems, per-quantity
  min/median/max), distributions of ``alpha1``, ``rho``, ``Xi`` and the gains, the topology with
  its sampling note, a per-subsystem table on the ``subsystem`` timeline and per-subsystem plots
  grouped by scale.
* :func:`topology_layout` -- node positions that fit the topology (ring: circle, line: rows,
  binary tree: levels, star: hub and circle, grid/torus: the grid, all-to-all: a small circle).
* :func:`design_summary` -- the Design tab's text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "TIME",
    "STEP",
    "SUBSYSTEM",
    "SCALE_GROUPS",
    "HISTOGRAMS",
    "BAR_GROUPS",
    "ScenarioLayout",
    "default_blueprint",
    "topology_layout",
    "design_summary",
    "histogram",
    "fmt4",
    "rep_colors",
    "layout_of_recording",
    "view_bounds",
]

TIME = "sim_time"
STEP = "step"
SUBSYSTEM = "subsystem"
#: Per-subsystem plots on the ``subsystem`` timeline, grouped by scale (title, entities).
SCALE_GROUPS = (
    ("alpha2 and Theta (O(10))", ("alpha2", "Theta")),
    ("alpha1, kappa_i, mu_i (O(1))", ("alpha1", "kappa_i", "mu_i")),
    ("Xi_j, its max (margin) and 0", ("Xi", "Xi_max", "zero")),
    ("rho (O(1e-4))", ("rho",)),
)
#: Per-subsystem bar charts of the Design tab, grouped by scale (title, columns).
BAR_GROUPS = (
    ("alpha2 and Theta_i", ("alpha2", "Theta")),
    ("alpha1", ("alpha1",)),
    ("rho", ("rho",)),
    ("Xi_j (all < 0; the bar nearest 0 is the margin)", ("Xi",)),
)
#: Distributions drawn as histograms (design column, title).
HISTOGRAMS = (
    ("alpha1", "alpha1"),
    ("rho", "rho"),
    ("Xi", "Xi_j, up to 0"),
    ("K_norm", "|K_i|"),
    ("Theta", "Theta_i"),
)
_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
BAND_COLOR = (200, 200, 200)
#: Smallest extent (scene units) of a drawn topology.
MIN_EXTENT = 400.0
BOUND_COLOR = (255, 80, 80)
RATIO_COLOR = (148, 103, 189)


def fmt4(v: Any) -> str:
    """A number to 4 significant digits (``nan``/``inf`` and non-numbers as text).

    >>> fmt4(0.9996292830905965), fmt4(26.974761), fmt4(1e-4), fmt4(True), fmt4("ring")
    ('0.9996', '26.97', '0.0001', 'yes', 'ring')
    """
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return f"{float(v):.4g}"
    return "" if v is None else str(v)


def rep_colors(k: int, n_series: int) -> list[tuple[int, int, int]]:
    """Colours of the ``n_series`` series of the k-th representative: its hue, lighter per series.

    >>> rep_colors(0, 2)
    [(31, 119, 180), (132, 180, 214)]
    """
    base = np.array(_PALETTE[k % len(_PALETTE)], float)
    out = []
    for j in range(n_series):
        mix = min(0.75, 0.45 * j)
        c = base + (255.0 - base) * mix
        out.append(tuple(int(round(v)) for v in c))
    return out


@dataclass
class ScenarioLayout:
    """What the blueprint needs to know about one scenario."""

    name: str
    controller: str = "ism"
    index: list[int] = field(default_factory=list)
    has_band: bool = False
    has_bound: bool = False
    band: float = 0.0
    max_ratio: float = float("nan")


# ------------------------------------------------------------------------------ blueprint
def default_blueprint(
    scenarios: Sequence[ScenarioLayout],
    *,
    design_keys: Sequence[str] = (),
    histograms: Sequence[str] = (),
    bars: Sequence[str] = (),
    topology: bool = True,
    topology_bounds: Sequence[float] | None = None,
    topology_note: str = "",
    active_tab: int | str = 0,
    timeline: str = TIME,
):
    """The default layout (see the module docstring).

    Parameters
    ----------
    scenarios : sequence of ScenarioLayout
        In the configured order (``sim.scenarios``); each becomes a column.
    design_keys : sequence of str
        Per-subsystem series logged under ``/design/{key}`` on the ``subsystem`` timeline.
    histograms : sequence of str
        Distributions logged under ``/design/hist/{key}``.
    bars : sequence of str
        Per-subsystem bar charts logged under ``/design/bars/{key}``.
    topology : bool
        Whether ``/topology`` was logged.
    topology_bounds : (xmin, xmax, ymin, ymax), optional
        What the topology view shows (the drawn positions and a margin).
    topology_note : str
        The sampling note, also shown in the topology view's title.
    active_tab : int or str
        The tab shown first (``"Simulation"`` / ``"Design"`` or an index).
    timeline : str
        The time panel's timeline (``sim_time``; ``subsystem`` for the per-subsystem plots).

    Returns
    -------
    rerun.blueprint.Blueprint
    """
    import rerun.blueprint as rrb

    hidden = rrb.PlotLegend(visible=False)
    columns = []
    for sc in scenarios:
        name = sc.name
        reps = list(sc.index)

        def reps_of(kind: str, reps: list[int] = reps, name: str = name) -> list[str]:
            return [f"+ /{name}/subsystem/{i}/{kind}" for i in reps]

        views = [
            rrb.TimeSeriesView(
                origin=f"/{name}",
                contents=reps_of("state") or [f"+ /{name}/subsystem/**"],
                # the representatives are named once, here; one colour per representative
                # in every panel (lighter for x2, x3, ...), hover a curve for its name
                name=f"{name}: states x_i of {_short(reps)} (colour = subsystem)",
                plot_legend=hidden,
            )
        ]
        if sc.controller == "ism" or sc.has_band:  # without the ISM sigma is identically 0
            band_title = ", band +-h|C_i B_i|(Theta_i+Gamma_i) (grey)" if sc.has_band else ""
            # like the figures: zoom to +-2.2 eps when |sigma| stayed within 1.5 eps
            zoom = sc.has_band and sc.band > 0 and sc.max_ratio <= 1.5
            views.append(
                rrb.TimeSeriesView(
                    origin=f"/{name}",
                    contents=(reps_of("sigma") + (reps_of("sigma_band") if sc.has_band else []))
                    or [f"+ /{name}/subsystem/**"],
                    name=f"{name}: sigma_i{band_title}",
                    plot_legend=hidden,
                    axis_y=rrb.ScalarAxis(range=(-2.2 * sc.band, 2.2 * sc.band)) if zoom else None,
                )
            )
        views.append(
            rrb.TimeSeriesView(
                origin=f"/{name}",
                contents=reps_of("input") or [f"+ /{name}/subsystem/**"],
                name=f"{name}: inputs u_i",
                plot_legend=hidden,
            )
        )
        v_contents = [f"+ /{name}/network/log10_V"]
        v_title = f"{name}: log10 V (network CLF, blue)"
        if sc.has_bound:
            v_contents.append(f"+ /{name}/network/log10_clf_bound")
            v_title += ", CLF bound (red)"
        views.append(
            rrb.TimeSeriesView(
                origin=f"/{name}/network",
                contents=v_contents,
                name=v_title,
                plot_legend=hidden,  # the title names the colours
            )
        )
        if sc.has_band:
            views.append(
                rrb.TimeSeriesView(
                    origin=f"/{name}/network",
                    contents=[f"+ /{name}/network/sigma_ratio", f"+ /{name}/network/ratio_limit"],
                    name=f"{name}: max|sigma| / band (red: 1, above it the band is left)",
                    plot_legend=hidden,
                )
            )
        views.append(
            rrb.TimeSeriesView(
                origin=f"/{name}/network",
                contents=[f"+ /{name}/network/norm_x"],
                name=f"{name}: |x| (whole network)",
                plot_legend=hidden,
            )
        )
        columns.append(rrb.Vertical(*views, name=name))
    tabs = []
    if columns:
        tabs.append(rrb.Horizontal(*columns, name="Simulation"))
    tabs.append(
        _design_tab(design_keys, histograms, bars, topology, topology_bounds, topology_note)
    )
    index_tab = _index_tab(design_keys)
    if index_tab is not None:
        tabs.append(index_tab)
    if isinstance(active_tab, str):
        names = [str(t.name) for t in tabs]
        match = [k for k, n in enumerate(names) if n.startswith(active_tab)]
        active_tab = match[0] if match else 0
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=min(int(active_tab), len(tabs) - 1)),
        rrb.TimePanel(timeline=timeline, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _design_tab(
    design_keys: Sequence[str],
    histograms: Sequence[str],
    bars: Sequence[str],
    topology: bool,
    bounds: Sequence[float] | None,
    note: str = "",
):
    import rerun.blueprint as rrb
    import rerun.blueprint.archetypes as rba

    titles = dict(HISTOGRAMS)
    left = [rrb.TextDocumentView(origin="/design/summary", name="design summary (Theorem 3)")]
    if topology:
        left.append(
            rrb.GraphView(
                origin="/topology",
                contents=["+ /topology"],
                name=f"topology: {note}" if note else "topology",
                force_link=rba.ForceLink(enabled=False),
                force_many_body=rba.ForceManyBody(enabled=False),
                force_position=rba.ForcePosition(enabled=False),
                force_center=rba.ForceCenter(enabled=False),
                force_collision_radius=rba.ForceCollisionRadius(enabled=False),
                visual_bounds=rrb.VisualBounds2D(
                    x_range=[bounds[0], bounds[1]], y_range=[bounds[2], bounds[3]]
                )
                if bounds is not None
                else None,
            )
        )
        left.append(rrb.TextDocumentView(origin="/topology/note", name="topology: drawn nodes"))
    hists = [
        rrb.BarChartView(
            origin=f"/design/hist/{k}",
            name=f"histogram: {titles.get(k, k)}",
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for k in histograms
    ]
    per = []
    have_bars = set(bars)
    for title, keys in BAR_GROUPS:
        have = [k for k in keys if k in have_bars]
        if have:
            per.append(
                rrb.BarChartView(
                    origin="/design/bars",
                    contents=[f"+ /design/bars/{k}" for k in have],
                    name=f"{title} per subsystem",
                    plot_legend=rrb.PlotLegend(rrb.Corner2D.RightBottom, visible=len(have) > 1),
                )
            )
    table = rrb.DataframeView(
        origin="/design",
        contents=[f"+ /design/{k}" for k in design_keys if k not in ("zero", "Xi_max")]
        or ["+ /design/**"],
        name="per subsystem (timeline 'subsystem')",
        query=rba.DataframeQuery(timeline=SUBSYSTEM),
    )
    cols = [rrb.Vertical(*left, row_shares=[5, 4, 1][: len(left)])]
    if hists:
        cols.append(rrb.Grid(*hists, grid_columns=2, name="distributions"))
    cols.append(rrb.Vertical(table, *per, name="per subsystem"))
    return rrb.Horizontal(*cols, name="Design", column_shares=[4, 4, 5][: len(cols)])


def _index_tab(design_keys: Sequence[str]):
    """Per-subsystem plots on the ``subsystem`` timeline, grouped by scale (zoom and hover)."""
    import rerun.blueprint as rrb

    present = set(design_keys)
    series = []
    for title, keys in SCALE_GROUPS:
        have = [k for k in keys if k in present]
        if have:
            series.append(
                rrb.TimeSeriesView(
                    origin="/design",
                    contents=[f"+ /design/{k}" for k in have],
                    name=f"{title} over the subsystem index",
                    plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop, visible=True),
                )
            )
    if not series:
        return None
    return rrb.Grid(*series, grid_columns=2, name="Over subsystem (select timeline 'subsystem')")


def _short(index: Sequence[int], limit: int = 6) -> str:
    idx = [int(i) for i in index]
    if len(idx) <= limit:
        return ", ".join(map(str, idx))
    return ", ".join(map(str, idx[:limit])) + f", ... ({len(idx)})"


def layout_of_recording(
    entities: Sequence[str], order: Sequence[str] = ()
) -> tuple[list[ScenarioLayout], list[str], list[str], list[str], bool]:
    """Rebuild :func:`default_blueprint`'s arguments from a recording's entity paths.

    Used to render a saved recording with another active tab, and by the tests to compare the
    file's blueprint with what its data support.

    Parameters
    ----------
    entities : sequence of str
        Entity paths of the recording.
    order : sequence of str
        Configured scenario order (others follow alphabetically).

    Returns
    -------
    scenarios, design_keys, histograms, bars, topology

    Examples
    --------
    >>> sc, keys, hists, bars, topo = layout_of_recording(
    ...     ["/ism/subsystem/3/sigma", "/ism/subsystem/3/sigma_band", "/ism/network/clf_bound",
    ...      "/design/rho", "/design/hist/rho", "/design/bars/rho", "/topology"])
    >>> [(s.name, s.index, s.has_band, s.has_bound) for s in sc], keys, hists, bars, topo
    ([('ism', [3], True, True)], ['rho'], ['rho'], ['rho'], True)
    """
    found: dict[str, ScenarioLayout] = {}
    keys: list[str] = []
    hists: list[str] = []
    bars: list[str] = []
    for e in entities:
        parts = e.strip("/").split("/")
        if parts[0] == "design" and len(parts) == 2 and parts[1] not in ("summary", "status"):
            keys.append(parts[1])
        elif parts[:2] == ["design", "hist"] and len(parts) == 3:
            hists.append(parts[2])
        elif parts[:2] == ["design", "bars"] and len(parts) == 3:
            bars.append(parts[2])
        elif len(parts) >= 3 and parts[1] in ("subsystem", "network") and parts[0] != "design":
            lay = found.setdefault(parts[0], ScenarioLayout(parts[0]))
            if parts[1] == "subsystem" and parts[2].isdigit() and int(parts[2]) not in lay.index:
                lay.index.append(int(parts[2]))
            lay.has_band |= parts[-1] == "sigma_band" and parts[1] == "subsystem"
            lay.has_bound |= parts[-1] == "clf_bound"
    for lay in found.values():
        lay.index.sort()
    rank = {n: k for k, n in enumerate(order)}
    scen = sorted(found.values(), key=lambda s: (rank.get(s.name, len(rank)), s.name))
    key_order = [k for _, ks in SCALE_GROUPS for k in ks] + ["K_norm", "sigma_band", "verified"]
    keys = sorted(set(keys), key=lambda k: (key_order.index(k) if k in key_order else 99, k))
    hist_order = [k for k, _ in HISTOGRAMS]
    hists = sorted(set(hists), key=lambda k: (hist_order.index(k) if k in hist_order else 99, k))
    bars = sorted(set(bars), key=lambda k: (key_order.index(k) if k in key_order else 99, k))
    return scen, keys, hists, bars, "/topology" in entities


# ------------------------------------------------------------------------------ design texts
def histogram(
    values: np.ndarray, bins: int = 30, *, include: float | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Counts and bin centres of the finite values; all-equal values give one bar.

    ``include`` extends the range to that value (``0`` for ``Xi``: the gap between the bars and
    0 is the small-gain margin).

    Returns
    -------
    counts, centres : ndarray
    width : float
        Bar width.

    >>> c, x, w = histogram(np.array([1.0, 1.0, 1.0]))
    >>> c.tolist(), x.tolist()
    ([3.0], [1.0])
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return np.zeros(0), np.zeros(0), 1.0
    lo, hi = float(v.min()), float(v.max())
    same = not hi - lo > 1e-6 * max(abs(lo), abs(hi), 1e-300)
    if include is not None and not lo <= include <= hi:
        lo, hi = min(lo, include), max(hi, include)
    elif same:
        return np.array([float(v.size)]), np.array([lo]), max(abs(lo) * 0.05, 1e-12)
    counts, edges = np.histogram(
        v, bins=min(bins, max(5, int(np.sqrt(v.size)))) if not same else 20, range=(lo, hi)
    )
    return counts.astype(float), 0.5 * (edges[1:] + edges[:-1]), float(edges[1] - edges[0])


def design_summary(
    cols: Mapping[str, np.ndarray],
    summary: Mapping[str, Any],
    *,
    n_binding: int = 5,
    topology_note: str = "",
) -> tuple[str, dict[str, Any]]:
    """The Design tab's markdown: certificate, small-gain margin, binding subsystems, statistics.

    Parameters
    ----------
    cols : mapping
        The design table's 1-D columns (``i``, ``alpha1``, ``Xi``, ...).
    summary : mapping
        The network summary's scalars (``certified``, ``kappa``, ...).
    n_binding : int
        How many binding subsystems (largest ``Xi_j``) to name.
    topology_note : str
        The sampling note of the topology drawing.

    Returns
    -------
    text : str
    facts : dict
        ``max_Xi``, ``binding`` (subsystem indices), ``margin_ok``.
    """
    idx = np.asarray(cols.get("i", []), dtype=np.int64)
    lines = ["### Network certificate (Theorem 3)", "", "| quantity | value |", "|---|---|"]
    lines += [f"| {k} | {fmt4(v)} |" for k, v in summary.items()]
    facts: dict[str, Any] = {"max_Xi": None, "binding": [], "margin_ok": None}
    if "Xi" in cols and len(idx):
        xi = np.asarray(cols["Xi"], float)
        order = np.argsort(np.nan_to_num(-xi, nan=np.inf), kind="stable")
        binding = [int(idx[j]) for j in order[:n_binding] if np.isfinite(xi[j])]
        finite = np.isfinite(xi)
        max_xi = float(np.max(xi[finite])) if finite.any() else float("nan")
        ok = bool(finite.all() and max_xi < 0)
        facts.update(max_Xi=max_xi, binding=binding, margin_ok=ok)
        if not finite.all():
            verdict = "over the certified subsystems only; the network is not certified"
        elif ok:
            verdict = "< 0: the small-gain condition holds"
        else:
            verdict = "NOT < 0: the small-gain condition fails"
        lines += [
            "",
            "### Small-gain margin (eq. comp con)",
            "",
            f"max_j Xi_j = **{fmt4(max_xi)}** ({verdict}); kappa = -max_j Xi_j.",
            "",
            "Binding subsystems (largest Xi_j): "
            + ", ".join(f"{b} ({fmt4(xi[order[k]])})" for k, b in enumerate(binding)),
        ]
        if finite.any():
            tol = 1e-6 * max(abs(max_xi), 1e-300)
            ties = int(np.sum(xi[finite] >= max_xi - tol))
            if ties > len(binding):
                lines[-1] += f" ({ties} subsystems within 1e-6 of the largest: a tie)"
        if not finite.all():
            lines.append(f"\n{int((~finite).sum())} subsystem(s) without a certificate (Xi NaN).")
    stats = [k for k in ("alpha1", "alpha2", "rho", "Xi", "Theta", "K_norm", "sigma_band",
                         "kappa_i", "mu_i") if k in cols]  # fmt: skip
    if stats and len(idx):
        lines += [
            "",
            f"### Per subsystem (N = {len(idx)})",
            "",
            "| quantity | min | median | max | argmax |",
            "|---|---|---|---|---|",
        ]
        for k in stats:
            v = np.asarray(cols[k], float)
            f = np.isfinite(v)
            if not f.any():
                lines.append(f"| {k} | - | - | - | - |")
                continue
            j = int(np.flatnonzero(f)[np.argmax(v[f])])
            lines.append(
                f"| {k} | {fmt4(v[f].min())} | {fmt4(np.median(v[f]))} | {fmt4(v[f].max())} "
                f"| {int(idx[j])} |"
            )
    if "status" in cols and len(idx):
        labels, counts = np.unique(np.asarray(cols["status"]).astype(str), return_counts=True)
        lines += [
            "",
            "Status: " + ", ".join(f"{a} {int(c)}" for a, c in zip(labels, counts, strict=True)),
        ]
    if topology_note:
        lines += ["", f"Topology: {topology_note}"]
    return "\n".join(lines), facts


# ------------------------------------------------------------------------------ topology
@dataclass
class TopologyDrawing:
    """Nodes, positions (None: force layout), edges and the sampling note."""

    nodes: np.ndarray
    positions: np.ndarray | None
    senders: np.ndarray
    receivers: np.ndarray
    directed: bool
    note: str
    layout: str


def topology_layout(
    name: str,
    kind: str,
    n_total: int,
    receivers: np.ndarray,
    senders: np.ndarray,
    *,
    max_nodes: int = 200,
    max_edges: int = 2000,
    spacing: float = 30.0,
) -> TopologyDrawing:
    """Choose the drawn nodes and positions that fit the topology.

    ``ring``: a circle (a contiguous arc of ``max_nodes`` nodes with a gap when sampled);
    ``line``: rows read left to right, top to bottom; ``binary_tree``: one level per row;
    ``star``: the hub in the centre and the leaves on a circle; ``grid``/``torus``: the grid
    (a top-left block when sampled; wrap-around edges are not drawn); all-to-all
    (``fully_connected``): at most 24 nodes on a circle with every pair; anything else: the
    first nodes, placed by the viewer's force layout.

    Examples
    --------
    >>> d = topology_layout("ring", "sparse", 4, np.array([1, 2, 3, 0]), np.array([0, 1, 2, 3]))
    >>> d.layout, len(d.nodes), d.note
    ('circle', 4, 'All 4 subsystems and 4 edges drawn (ring, as a circle).')
    """
    rec = np.asarray(receivers, dtype=np.int64)
    snd = np.asarray(senders, dtype=np.int64)
    N = int(n_total)
    lname = str(name or "").lower()
    directed = True
    positions = None
    layout = "force"
    drop_wrap = False
    if kind == "all_to_all" or lname == "fully_connected":
        k = min(N, 24)
        nodes = np.arange(k)
        a, b = np.triu_indices(k, 1)
        rec, snd = a.astype(np.int64), b.astype(np.int64)
        directed = False
        positions = _circle(k, spacing)
        layout = "circle (all pairs)"
        limit = k
    else:
        limit = max_nodes
        if lname == "grid" or lname == "torus":
            cols = _grid_cols(rec, snd, N)
            rows = -(-N // cols)
            c0 = min(cols, max(1, int(math.isqrt(max_nodes))))
            r0 = min(rows, max(1, max_nodes // c0))
            rr_, cc_ = np.meshgrid(np.arange(r0), np.arange(c0), indexing="ij")
            nodes = (rr_ * cols + cc_).ravel()
            nodes = nodes[nodes < N]
            positions = np.stack([(nodes % cols) * spacing, (nodes // cols) * spacing], axis=1)
            layout, drop_wrap = "grid", True
            limit = len(nodes)
        else:
            nodes = np.arange(min(N, max_nodes))
            if lname == "ring":
                frac = 1.0 if N <= max_nodes else 0.92  # a gap shows where the ring was cut
                positions = _circle(len(nodes), spacing, frac=frac)
                layout = "circle"
            elif lname == "line":
                positions = _rows(len(nodes), spacing)
                layout = "rows"
            elif lname == "binary_tree":
                positions = _tree(len(nodes), spacing)
                layout = "levels"
            elif lname == "star":
                positions = np.vstack([[0.0, 0.0], _circle(len(nodes) - 1, spacing)])[: len(nodes)]
                layout = "hub and circle"
            else:
                involved = np.unique(np.concatenate([snd, rec])) if len(rec) else np.zeros(0, int)
                if len(involved) and N > max_nodes:
                    nodes = involved[:max_nodes]
    keep = np.isin(rec, nodes) & np.isin(snd, nodes)
    if drop_wrap and positions is not None:
        pos_of = {int(n): p for n, p in zip(nodes, positions, strict=True)}
        near = np.array(
            [
                bool(keep[e])
                and np.abs(pos_of[int(rec[e])] - pos_of[int(snd[e])]).sum() <= spacing * 1.01
                for e in range(len(rec))
            ],
            dtype=bool,
        )
        keep &= near if len(near) else keep
    n_keep = int(keep.sum())
    rec, snd = rec[keep][:max_edges], snd[keep][:max_edges]
    if positions is not None and len(positions) > 1:
        # small graphs spread over at least MIN_EXTENT scene units (node boxes are fixed in size)
        extent = float(np.max(np.ptp(positions, axis=0)))
        if 0 < extent < MIN_EXTENT:
            positions = positions * (MIN_EXTENT / extent)
    what = {
        "circle": "as a circle",
        "rows": "as rows, left to right",
        "levels": "one level per row",
        "hub and circle": "hub 0 in the centre",
        "grid": "as the grid" + (", wrap-around edges not drawn" if lname == "torus" else ""),
        "circle (all pairs)": "all-to-all: every pair",
        "force": "force layout",
    }[layout]
    if len(nodes) < N or n_keep > len(rec):
        note = f"Sample: {len(nodes)} of {N} subsystems, {len(rec)} edges drawn ({lname}, {what})."
    else:
        note = f"All {N} subsystems and {len(rec)} edges drawn ({lname}, {what})."
    del limit
    return TopologyDrawing(nodes, positions, snd, rec, directed, note, layout)


def view_bounds(positions: np.ndarray | None, margin: float = 0.12) -> tuple | None:
    """(xmin, xmax, ymin, ymax) of drawn positions plus a margin, or None.

    >>> view_bounds(np.array([[0.0, 0.0], [10.0, 5.0]]))
    (-1.2, 11.2, -1.2, 6.2)
    """
    if positions is None or len(positions) == 0:
        return None
    lo, hi = np.min(positions, axis=0), np.max(positions, axis=0)
    pad = margin * float(max(hi - lo)) or 10.0
    return tuple(round(float(v), 9) for v in (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad))


def _circle(k: int, spacing: float, frac: float = 1.0) -> np.ndarray:
    if k <= 0:
        return np.zeros((0, 2))
    r = max(spacing, spacing * k / (2 * math.pi * frac))
    ang = 2 * math.pi * frac * np.arange(k) / k - math.pi / 2
    return np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)


def _rows(k: int, spacing: float) -> np.ndarray:
    width = max(1, min(k, int(math.ceil(math.sqrt(k * 2)))))
    j = np.arange(k)
    return np.stack([(j % width) * spacing, (j // width) * spacing * 1.5], axis=1)


def _tree(k: int, spacing: float) -> np.ndarray:
    j = np.arange(k)
    depth = np.floor(np.log2(j + 1)).astype(int)
    pos = j + 1 - 2**depth
    width = 2 ** int(depth.max()) if k else 1
    x = (pos + 0.5) / 2**depth * width * spacing * 0.6
    y = depth * spacing * max(2.0, width * 0.6 / max(1, depth.max() + 1))
    return np.stack([x, y], axis=1)


def _grid_cols(rec: np.ndarray, snd: np.ndarray, n: int) -> int:
    """Row length of a row-major grid from its edges (the smallest common offset > 1)."""
    if len(rec) == 0:
        return max(1, int(math.isqrt(n)))
    off = np.abs(rec - snd)
    off = off[(off > 1) & (off < n - 1)]
    if len(off) == 0:
        return n  # a single row
    vals, counts = np.unique(off, return_counts=True)
    common = vals[counts >= max(1, counts.max() // 4)]
    return int(common.min())
