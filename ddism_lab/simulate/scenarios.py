"""The ``sim.scenarios`` of a designed network: the pipeline's entry point.

Scenarios run one after another (``sim.n_jobs = 1``) or in worker processes; either way every
chunk reaches the callbacks (the recorders, the figure collector, the progress display) while
its scenario runs: the workers put each block's chunk on a queue that this process drains.
"""

from __future__ import annotations

import logging
import os
import queue as queue_mod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ddism_lab.network import Network
from ddism_lab.recorders.base import SimChunk
from ddism_lab.simulate.context import is_class_network
from ddism_lab.simulate.loop import simulate
from ddism_lab.simulate.progress import ScenarioProgress
from ddism_lab.simulate.settings import ScenarioSettings, SimSettings

__all__ = ["simulate_from_config"]

log = logging.getLogger("ddism_lab")

Callback = Callable[[SimChunk], None]


@dataclass(frozen=True)
class _Job:
    """One scenario of a designed network, ready to run here or in a worker."""

    network: Network
    block: Any
    settings: SimSettings
    scenario: ScenarioSettings
    seed: int
    kappa: float | None
    ism_region: float

    def run(self, callbacks: Sequence[Callback]) -> dict:
        s, sc = self.settings, self.scenario
        res = simulate(
            self.network,
            self.block,
            scenario=sc.name,
            controller=sc.controller,
            x0=sc.x0_box,
            horizon=sc.horizon,
            dt=s.dt,
            control_period=s.control_period,
            integrator=s.integrator,
            engine=s.engine,
            perturbation=sc.perturbation,
            boundary_layer=s.boundary_layer,
            representatives=s.representatives,
            decimate=s.decimate,
            block_steps=s.block_steps,
            seed=self.seed,
            draw=sc.draw,
            kappa=self.kappa,
            clf_floor_factor=s.clf_floor_factor,
            converge_tol=s.converge_tol,
            divergence_threshold=s.divergence_threshold,
            threads=s.threads,
            ism_region=self.ism_region,
            callbacks=callbacks,
        )
        return res.metrics


def _gamma_bound(network: Any) -> float:
    """``Gamma`` of the network (the smallest over its classes)."""
    if is_class_network(network):
        return min(float(c.plant.gamma_bound) for c in network.classes)
    return float(network.plant.gamma_bound)


def _worker(job: _Job, chunks: Any) -> dict:
    """Worker side: run one scenario, sending every chunk to the parent as it is made."""
    return job.run([chunks.put])


def _compile_here(jobs: Sequence[_Job]) -> None:
    """Compile the kernel in this process (one step of the first scenario) before the
    workers start: they then load it from numba's on-disk cache instead of each compiling
    it (every scenario of a run shares one kernel: the controller, the perturbation and the
    initial box are run-time arguments)."""
    job = jobs[0]
    if job.settings.engine != "numba":
        return
    one_step = replace(job.scenario, horizon=job.settings.dt)
    replace(job, scenario=one_step).run([])


def _run_here(jobs: Sequence[_Job], sinks: Sequence[Callback]) -> dict[str, dict]:
    return {job.scenario.name: job.run(sinks) for job in jobs}


def _run_in_workers(
    jobs: Sequence[_Job], sinks: Sequence[Callback], n_jobs: int
) -> dict[str, dict]:
    """Run the jobs in ``n_jobs`` worker processes; drain their chunks here as they come."""
    from multiprocessing.managers import SyncManager

    from joblib.executor import get_memmapping_executor

    from ddism_lab.util import worker_initializer

    init, initargs = worker_initializer()  # the workers die with this process, even on SIGKILL
    manager = SyncManager()
    manager.start(init, initargs)
    try:
        chunks = manager.Queue()
        # joblib's own reusable executor: the workers joblib's loky backend keeps warm (a bare
        # loky executor would replace joblib's singleton with one of another class)
        executor = get_memmapping_executor(n_jobs, initializer=init, initargs=initargs)
        futures = {job.scenario.name: executor.submit(_worker, job, chunks) for job in jobs}

        def deliver(chunk: SimChunk) -> None:
            for cb in sinks:
                cb(chunk)

        while not all(f.done() for f in futures.values()):
            try:
                deliver(chunks.get(timeout=0.05))
            except queue_mod.Empty:
                pass
        while True:  # what was sent before the last worker finished
            try:
                deliver(chunks.get_nowait())
            except queue_mod.Empty:
                break
        return {name: f.result() for name, f in futures.items()}
    finally:
        manager.shutdown()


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
        The designed network (``RunResult.network``, ``RunResult.block``), or a network of
        classes with one block per class (see :func:`~ddism_lab.simulate.simulate`).
    certificate : NetworkCertificate
        Its ``kappa`` is the decay rate of the CLF test.
    sim_cfg : mapping
        The ``sim`` config group (validated by :meth:`SimSettings.from_config`).
    seed : int
        Root seed of the run.
    out_dir : Path, optional
        Run directory; figures go to ``out_dir/figures`` when ``sim.figures`` is true.
    callbacks : sequence of callable
        Receive every chunk of every scenario while it runs (each scenario's chunks in time
        order). With ``sim.n_jobs > 1`` the scenarios run in worker processes that send each
        chunk (the representatives, decimated) here as soon as its block is done, so the
        recorders see them during the run (a kill loses at most one block, ``block_steps *
        dt`` simulated seconds, per scenario); chunks of concurrent scenarios interleave.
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
    settings.check(n_subsystems=network.n_subsystems, gamma_bound=_gamma_bound(network))
    kappa = None
    if certificate is not None and getattr(certificate, "certified", False):
        kappa = float(certificate.kappa)
    jobs = [
        _Job(network, block, settings, sc, seed, kappa, float(ism_region))
        for sc in settings.scenarios
    ]
    sinks = list(callbacks)
    collector = None
    if settings.figures and out_dir is not None:
        from ddism_lab.figures import ChunkCollector

        collector = ChunkCollector()
        sinks.append(collector)
    progress = ScenarioProgress(
        {sc.name: sc.horizon for sc in settings.scenarios}, enabled=settings.progress
    )
    sinks.append(progress)
    n_jobs = settings.n_jobs if settings.n_jobs > 0 else (os.cpu_count() or 1)
    n_jobs = min(n_jobs, len(jobs))
    with progress:
        if n_jobs <= 1:
            results = _run_here(jobs, sinks)
        else:
            _compile_here(jobs)
            results = _run_in_workers(jobs, sinks, n_jobs)
        for name, metrics in results.items():
            progress.finish(name, metrics["status"], metrics["t_final"])
    figures: list[str] = []
    if collector is not None:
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
