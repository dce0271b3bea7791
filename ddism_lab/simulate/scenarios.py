"""The ``sim.scenarios`` of a designed network: the pipeline's entry point."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ddism_lab.network import Network
from ddism_lab.recorders.base import SimChunk
from ddism_lab.simulate.loop import simulate
from ddism_lab.simulate.settings import ScenarioSettings, SimSettings

log = logging.getLogger("ddism_lab")


def _run_scenario(
    network: Network,
    block: Any,
    settings: SimSettings,
    sc: ScenarioSettings,
    seed: int,
    kappa: float | None,
    callbacks: Sequence[Callable[[SimChunk], None]],
    ism_region: float = 0.0,
) -> dict:
    res = simulate(
        network,
        block,
        scenario=sc.name,
        controller=sc.controller,
        x0=sc.x0_box,
        horizon=sc.horizon,
        dt=settings.dt,
        control_period=settings.control_period,
        integrator=settings.integrator,
        engine=settings.engine,
        perturbation=sc.perturbation,
        boundary_layer=settings.boundary_layer,
        representatives=settings.representatives,
        decimate=settings.decimate,
        block_steps=settings.block_steps,
        seed=seed,
        draw=sc.draw,
        kappa=kappa,
        clf_floor_factor=settings.clf_floor_factor,
        converge_tol=settings.converge_tol,
        divergence_threshold=settings.divergence_threshold,
        threads=settings.threads,
        ism_region=ism_region,
        callbacks=callbacks,
    )
    return res.metrics


def _scenario_task(args: tuple) -> tuple[dict, list[SimChunk]]:
    """Worker side: run one scenario, buffer its (representative, decimated) chunks."""
    network, block, settings, sc, seed, kappa, region = args
    chunks: list[SimChunk] = []
    metrics = _run_scenario(network, block, settings, sc, seed, kappa, [chunks.append], region)
    return metrics, chunks


def simulate_from_config(
    network: Network,
    block: Any,
    certificate: Any,
    sim_cfg: Mapping,
    *,
    seed: int,
    out_dir: Path | None = None,
    callbacks: Sequence[Callable[[SimChunk], None]] = (),
    ism_region: float = 0.0,
) -> dict:
    """Run the ``sim.scenarios`` of a designed network; the pipeline's entry point.

    Parameters
    ----------
    network, block : Network, DesignBlock
        The designed network (``RunResult.network``, ``RunResult.block``).
    certificate : NetworkCertificate
        Its ``kappa`` is the decay rate of the CLF test.
    sim_cfg : mapping
        The ``sim`` config group (validated by :meth:`SimSettings.from_config`).
    seed : int
        Root seed of the run.
    out_dir : Path, optional
        Run directory; figures go to ``out_dir/figures`` when ``sim.figures`` is true.
    callbacks : sequence of callable
        Receive every chunk of every scenario (scenario by scenario, in time order). With
        ``sim.n_jobs > 1`` the scenarios run in worker processes and their chunks (only the
        representatives, decimated) are replayed here after each scenario.
    ism_region : float
        The design's ``ism.region``: ISM scenarios starting outside it warn before they start.

    Returns
    -------
    dict
        ``{"settings": ..., "scenarios": {name: metrics}, "figures": [paths]}`` (JSON-able);
        ``{"enabled": False, ...}`` with no scenarios when ``sim.enabled`` is false.
    """
    settings = SimSettings.from_config(sim_cfg)
    if not settings.enabled:
        return {"enabled": False, "settings": settings.to_dict(), "scenarios": {}, "figures": []}
    settings.check(n_subsystems=network.n_subsystems, gamma_bound=network.plant.gamma_bound)
    kappa = None
    if certificate is not None and getattr(certificate, "certified", False):
        kappa = float(certificate.kappa)
    want_figs = settings.figures and out_dir is not None
    collector = None
    sinks = list(callbacks)
    if want_figs:
        from ddism_lab.figures import ChunkCollector

        collector = ChunkCollector()
        sinks.append(collector)
    results: dict[str, dict] = {}
    n_jobs = settings.n_jobs if settings.n_jobs > 0 else (os.cpu_count() or 1)
    n_jobs = min(n_jobs, len(settings.scenarios))
    if n_jobs <= 1:
        for sc in settings.scenarios:
            results[sc.name] = _run_scenario(
                network, block, settings, sc, seed, kappa, sinks, ism_region
            )
    else:
        from joblib import Parallel, delayed

        tasks = [
            (network, block, settings, sc, seed, kappa, ism_region) for sc in settings.scenarios
        ]
        outs = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator")(
            delayed(_scenario_task)(t) for t in tasks
        )
        for sc, (metrics, chunks) in zip(settings.scenarios, outs, strict=True):
            results[sc.name] = metrics
            for ch in chunks:
                for cb in sinks:
                    cb(ch)
    figures: list[str] = []
    if want_figs and collector is not None:
        from ddism_lab.figures import make_figures

        paths = make_figures(
            collector,
            Path(out_dir) / "figures",
            metrics=results,
            network_name=network.interconnection.name,
            formats=settings.figure_formats,
        )
        figures = [str(p) for p in paths]
    return {
        "enabled": True,
        "settings": settings.to_dict(),
        "scenarios": results,
        "figures": figures,
    }
