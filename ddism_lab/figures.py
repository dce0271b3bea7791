"""Figures of Section V built from the streamed simulation chunks (never by re-simulating).

A :class:`ChunkCollector` is a chunk callback of :func:`ddism_lab.simulate.simulate`; it keeps
the (small) representative trajectories and the network aggregates. :func:`make_figures`
draws, for every scenario, in the paper's style (single IEEE column, serif fonts):

* ``<scenario>_states``: the representative trajectories ``x_i(t)`` (one panel per state
  component). The ISS-only run from ``[-1, 1]`` is the paper's Fig. 3, the ISM run from
  ``[-5e5, 5e5]`` Fig. 4, and on the line network the ISM run from ``[-5000, 5000]`` Fig. 6(a);
* ``<scenario>_sliding`` (ISM scenarios): the sliding-variable components of one subsystem with
  the quasi-sliding band ``+-eps`` (Fig. 5 and Fig. 6(b));
* ``lyapunov``: ``V(x(t))`` of every scenario on a log axis with the bound
  ``V(x(0)) e^{-kappa t} + V_floor`` of the CLF test.

Files are written as PNG and PDF into the given directory. Matplotlib is used through its
object-oriented Agg canvas (no pyplot state), so figures can be made from worker processes.

Examples
--------
>>> import numpy as np
>>> from ddism_lab.recorders.base import SimChunk
>>> col = ChunkCollector()
>>> col(SimChunk("ism", np.array([0.0, 0.1]), np.array([0, 1000]), np.array([0, 5]),
...              np.zeros((2, 2, 2)), np.zeros((2, 2, 1)), np.zeros((2, 2, 1)),
...              {"V": np.array([2.0, 1.0])}))
>>> traj = col.trajectory("ism")
>>> traj.x.shape, col.scenarios
((2, 2, 2), ['ism'])
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddism_lab.recorders.base import SimChunk

__all__ = [
    "ChunkCollector",
    "Trajectory",
    "make_figures",
    "scenario_figures",
    "lyapunov_figure",
    "lyapunov_part",
    "PAPER_STYLE",
]

PAPER_STYLE: dict[str, object] = {
    "font.family": "serif",
    "font.serif": ["STIXGeneral", "DejaVu Serif", "Times New Roman"],
    "mathtext.fontset": "stix",
    "font.size": 8,
    "axes.labelsize": 8,
    "axes.titlesize": 8,
    "legend.fontsize": 6,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 0.8,
    "axes.linewidth": 0.6,
    "axes.grid": True,
    "grid.linewidth": 0.3,
    "grid.alpha": 0.5,
    "savefig.dpi": 300,
}
"""Matplotlib rc settings of the figures (IEEE single column, serif)."""

_WIDTH_IN = 3.5


@dataclass
class Trajectory:
    """One scenario's recorded series, concatenated over its chunks.

    Attributes
    ----------
    scenario : str
    t : ndarray, shape (K,)
    step : ndarray, shape (K,)
    index : ndarray, shape (R,)
        Global indices of the representatives.
    x : ndarray, shape (K, R, n)
    sigma : ndarray, shape (K, R, m)
    u : ndarray, shape (K, R, m)
    aggregates : dict of str -> ndarray (K,)
    """

    scenario: str
    t: np.ndarray
    step: np.ndarray
    index: np.ndarray
    x: np.ndarray
    sigma: np.ndarray
    u: np.ndarray
    aggregates: dict[str, np.ndarray]


class ChunkCollector:
    """A chunk callback that keeps every chunk per scenario (in arrival order).

    Memory is what the simulator streams: representatives times recorded steps, not ``N``.
    """

    def __init__(self) -> None:
        self._chunks: dict[str, list[SimChunk]] = {}

    def __call__(self, chunk: SimChunk) -> None:
        """Store one chunk."""
        self._chunks.setdefault(chunk.scenario, []).append(chunk)

    @property
    def scenarios(self) -> list[str]:
        """Scenario labels in order of first arrival."""
        return list(self._chunks)

    def trajectory(self, scenario: str) -> Trajectory:
        """Concatenate the chunks of ``scenario``.

        Raises
        ------
        KeyError
            If no chunk of that scenario was received.
        """
        chunks = self._chunks.get(scenario)
        if not chunks:
            raise KeyError(f"no chunks recorded for scenario {scenario!r}; have {self.scenarios}")
        names = list(chunks[0].aggregates)
        return Trajectory(
            scenario=scenario,
            t=np.concatenate([c.t for c in chunks]),
            step=np.concatenate([c.step for c in chunks]),
            index=np.asarray(chunks[0].index),
            x=np.concatenate([c.x for c in chunks]),
            sigma=np.concatenate([c.sigma for c in chunks]),
            u=np.concatenate([c.u for c in chunks]),
            aggregates={k: np.concatenate([c.aggregates[k] for c in chunks]) for k in names},
        )


def _box_text(box: Sequence[float] | None) -> str:
    if not box:
        return ""
    lo, hi = box

    def fmt(v: float) -> str:
        if v == 0:
            return "0"
        e = int(np.floor(np.log10(abs(v))))
        mant = v / 10**e
        if abs(v) >= 1e4 and abs(mant - round(mant)) < 1e-9:
            head = ("-" if mant < 0 else "") if abs(mant) == 1 else f"{round(mant)}" + r"\times "
            return f"{head}10^{{{e}}}"
        return f"{v:g}"

    return rf"$x(0) \in [{fmt(lo)},\, {fmt(hi)}]$"


def _save(fig, out_dir: Path, stem: str, formats: Sequence[str]) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    paths = []
    for fmt in formats:
        p = out_dir / f"{stem}.{fmt}"
        fig.savefig(p, format=fmt, bbox_inches="tight")
        paths.append(p)
    return paths


def _title(network_name: str, meta: Mapping, scenario: str) -> str:
    ctrl = meta.get("controller", "")
    label = {"ism": r"$u_i = u_i^\ast + u_i^{\mathrm{ISM}}$", "iss_only": r"$u_i = u_i^\ast$"}.get(
        ctrl, scenario
    )
    box = _box_text(meta.get("x0_box"))
    head = f"{network_name} (N={meta['N']}): " if network_name and "N" in meta else ""
    status = meta.get("status", "ok")
    tail = f" [{status.upper().replace('_', ' ')}]" if status not in ("ok", "") else ""
    return f"{head}{label}" + (f", {box}" if box else "") + tail


def _states_figure(traj: Trajectory, meta: Mapping, network_name: str):
    from matplotlib.figure import Figure

    n = traj.x.shape[2]
    panels = min(n, 4)
    fig = Figure(figsize=(_WIDTH_IN, 1.25 * panels + 0.5))
    axes = fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0]
    for a, ax in enumerate(axes):
        ax.plot(traj.t, traj.x[:, :, a])
        ax.set_ylabel(rf"$x_{{i_{a + 1}}}$")
    axes[-1].set_xlabel("Time (s)")
    axes[-1].set_xlim(traj.t[0], traj.t[-1])
    axes[0].set_title(_title(network_name, meta, traj.scenario))
    fig.align_ylabels(axes)
    return fig


def _sliding_figure(traj: Trajectory, meta: Mapping, network_name: str):
    from matplotlib.figure import Figure

    m = traj.sigma.shape[2]
    fig = Figure(figsize=(_WIDTH_IN, 1.8))
    ax = fig.subplots()
    i = int(traj.index[0])
    for c in range(m):
        label = rf"$\sigma_{{{i + 1}}}$" if m == 1 else rf"$\sigma_{{{i + 1},{c + 1}}}$"
        ax.plot(traj.t, traj.sigma[:, 0, c], label=label)
    band = float(meta.get("sigma_band") or 0.0)
    if band > 0:
        for sgn in (-1, 1):
            ax.axhline(sgn * band, color="k", ls="--", lw=0.5)
        ax.plot([], [], "k--", lw=0.5, label=r"$\pm h\,|C_i B_i|(\Theta_i+\Gamma_i)$")
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("Sliding variable")
    ax.set_xlim(traj.t[0], traj.t[-1])
    if band > 0 and np.abs(traj.sigma).max() <= 1.5 * band:
        ax.set_ylim(-2.2 * band, 2.2 * band)
    ax.legend(loc="upper right", ncol=2, frameon=False)
    ax.set_title(_title(network_name, meta, traj.scenario))
    return fig


def _lyapunov_figure(trajs: Sequence[Trajectory], metrics: Mapping, network_name: str):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(_WIDTH_IN, 2.2))
    ax = fig.subplots()
    for traj in trajs:
        V = traj.aggregates.get("V")
        if V is None:
            continue
        meta = metrics.get(traj.scenario, {})
        (line,) = ax.semilogy(traj.t, np.maximum(V, 1e-300), label=traj.scenario)
        kappa, floor = meta.get("kappa"), meta.get("clf_floor")
        ism = meta.get("controller", "ism") == "ism"  # Corollary 1's claim; ISS-only is looser
        if ism and kappa and floor is not None and np.isfinite(floor) and V.size:
            bound = V[0] * np.exp(-kappa * traj.t) + floor
            ax.semilogy(traj.t, bound, ls="--", color=line.get_color(), lw=0.6)
    ax.plot([], [], "k--", lw=0.6, label=r"$V(x(0))e^{-\kappa t} + V_{\mathrm{floor}}$")
    ax.set_xlabel("Time (s)")
    ax.set_ylabel(r"$V(x(t))$")
    ax.legend(loc="best", frameon=False)
    if network_name:
        ax.set_title(f"{network_name}: network CLF (eq. New9)")
    return fig


def scenario_figures(
    traj: Trajectory,
    out_dir: str | Path,
    *,
    meta: Mapping | None = None,
    network_name: str = "",
    formats: Sequence[str] = ("png", "pdf"),
    which: Sequence[str] = ("states", "sliding"),
) -> list[Path]:
    """Write one scenario's figures: ``<scenario>_states`` and (ISM) ``<scenario>_sliding``.

    What :func:`make_figures` draws for that scenario, on its own (``which`` selects the
    figures): a run draws a scenario's figures as soon as that scenario is done, in any
    process (the arguments pickle).

    Returns
    -------
    list of Path
        The written files.
    """
    from matplotlib import rc_context

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = meta or {}
    paths: list[Path] = []
    with rc_context(PAPER_STYLE):
        if "states" in which:
            fig = _states_figure(traj, meta, network_name)
            paths += _save(fig, out, f"{traj.scenario}_states", formats)
        if "sliding" in which and meta.get("controller", "ism") == "ism" and np.any(traj.sigma):
            fig = _sliding_figure(traj, meta, network_name)
            paths += _save(fig, out, f"{traj.scenario}_sliding", formats)
    return paths


def lyapunov_figure(
    trajs: Sequence[Trajectory],
    out_dir: str | Path,
    *,
    metrics: Mapping[str, Mapping] | None = None,
    network_name: str = "",
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Write ``lyapunov``: ``V(x(t))`` of every scenario with the CLF bound (none if no
    trajectory). Only ``t`` and the ``V`` aggregate of each trajectory are read."""
    from matplotlib import rc_context

    if not trajs:
        return []
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with rc_context(PAPER_STYLE):
        fig = _lyapunov_figure(trajs, metrics or {}, network_name)
        return _save(fig, out, "lyapunov", formats)


def lyapunov_part(traj: Trajectory) -> Trajectory:
    """The part of ``traj`` the Lyapunov figure reads (``t`` and ``V``; small to send)."""
    empty = np.zeros((traj.t.size, 0, 0))
    V = {"V": traj.aggregates["V"]} if "V" in traj.aggregates else {}
    return Trajectory(traj.scenario, traj.t, traj.step, traj.index, empty, empty, empty, V)


def make_figures(
    collector: ChunkCollector,
    out_dir: str | Path,
    *,
    metrics: Mapping[str, Mapping] | None = None,
    network_name: str = "",
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Write the Section V figures of every collected scenario.

    Parameters
    ----------
    collector : ChunkCollector
        Filled by the simulation's chunk stream.
    out_dir : path
        Directory (created if needed), e.g. ``<run>/figures``.
    metrics : mapping, optional
        ``{scenario: metrics}`` from :func:`ddism_lab.simulate.simulate` (titles, bands, the
        CLF bound).
    network_name : str
        Topology name for the titles.
    formats : sequence of str
        File formats (``png``, ``pdf``, ``svg``).

    Returns
    -------
    list of Path
        The written files: per scenario (:func:`scenario_figures`), then ``lyapunov``
        (:func:`lyapunov_figure`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = metrics or {}
    paths: list[Path] = []
    trajs = [collector.trajectory(s) for s in collector.scenarios]
    from ddism_lab.progress import progress

    bar = progress(total=2 * len(trajs) + bool(trajs), desc="figures", unit="figure")
    with bar:
        for traj in trajs:
            meta = metrics.get(traj.scenario, {})
            paths += scenario_figures(
                traj, out, meta=meta, network_name=network_name, formats=formats
            )
            bar.update(2)
        paths += lyapunov_figure(
            trajs, out, metrics=metrics, network_name=network_name, formats=formats
        )
        bar.update(bool(trajs))
    return paths
