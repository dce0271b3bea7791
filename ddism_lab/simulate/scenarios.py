"""The ``sim.scenarios`` of a designed network: the pipeline's entry point.

Scenarios run one after another (``sim.n_jobs = 1``) or in worker processes
(:class:`ScenarioPool`); either way every chunk reaches the callbacks (the recorders, the
figure collector, the progress display) while its scenario runs: the workers put each block's
chunk on a queue that this process drains. The pipeline starts the workers with the run, so
that one of them compiles the kernel while the design runs (once: the others wait for it and
load it from the on-disk cache) and the scenarios start as soon as the design ends; the
workers then also draw each scenario's figures as it ends and run the equivalent-control
check beside the scenarios.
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

__all__ = [
    "ScenarioPool",
    "discard_workers",
    "prestart_workers",
    "scenario_workers",
    "simulate_from_config",
    "take_workers",
]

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


# ------------------------------------------------------------------ the scenario workers
# worker side: set by _pool_init in each worker process
_CHUNKS: Any = None
_COMPILED: Any = None
_LOG_FILTER: dict[str, bool] = {"compile_only": False}


class _OnlyCompileLines(logging.Filter):
    """While the stand-in run loads the kernel only the engine's compile lines go out."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not _LOG_FILTER["compile_only"] or "compil" in record.getMessage()


def _pool_init(parent: int, chunks: Any, logs: Any, compiled: Any) -> None:
    """Worker start: die with the run, send chunks and log records to it."""
    import logging.handlers

    from ddism_lab.util import die_with_parent

    global _CHUNKS, _COMPILED
    die_with_parent(parent)
    _CHUNKS, _COMPILED = chunks, compiled
    handler = logging.handlers.QueueHandler(logs)
    handler.addFilter(_OnlyCompileLines())
    lg = logging.getLogger("ddism_lab")
    lg.handlers[:] = [handler]
    lg.setLevel(logging.DEBUG)  # the run's handlers decide
    lg.propagate = False


def _warm_imports() -> None:
    """Worker side, at its start: import what the kernel needs (numba, the simulator)."""
    import numba  # noqa: F401

    import ddism_lab.simulate.engines  # noqa: F401


def _standin_blocks(network: Any) -> Any:
    """A design of the network's shapes (``A_i = -I``, ``K_i = 0``, ``C_i = B_i^T``) that
    makes the simulator load or compile the same kernel as the real design: the kernel
    depends on the plant, the dictionary and the coupling kind, never on the numbers."""
    import numpy as np

    from ddism_lab.design.algorithm import DesignBlock

    def one(plant: Any, dictionary: Any, S: int) -> Any:
        n, m, z = plant.n_states, plant.n_inputs, dictionary.n_features
        B = np.asarray(plant.B, float).reshape(n, m)
        b = DesignBlock.empty(np.arange(S), n, m, z)
        b.K[:] = 0.0
        b.F[:] = 0.0
        b.F[:, :, :n] = -np.eye(n)
        b.C[:] = B.T
        b.P[:] = np.eye(n)
        b.B_hat[:] = B
        b.scalars["Theta"][:] = 1.0
        return b

    if is_class_network(network):
        return [one(c.plant, c.dictionary, len(c.members)) for c in network.classes]
    return one(network.plant, network.dictionary, int(network.n_subsystems))


def _prepare(job: _Job, compiler: bool) -> dict:
    """Worker side, at the pool's start: load the kernel (one step of a stand-in design).

    The ``compiler`` compiles it when it is not in the on-disk cache; the other workers wait
    for it and load it from the cache (never a second compile). Figure code is not warmed
    up here: that would take CPU from the design (a worker's first figure pays it). Returns
    what it did; never raises (the scenarios then load the kernel themselves).
    """
    import time
    import warnings

    t0 = time.perf_counter()
    out: dict = {"compiler": compiler, "error": None}
    try:
        if not compiler:  # imports after the compile (byte-compiled once, by the compiler)
            _COMPILED.wait(timeout=900)
        _LOG_FILTER["compile_only"] = True
        one_step = replace(job.scenario, horizon=job.settings.dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            replace(job, block=_standin_blocks(job.network), scenario=one_step).run([])
    except Exception as exc:  # noqa: BLE001 - the scenarios load (or compile) it themselves
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        _LOG_FILTER["compile_only"] = False
        if compiler:
            _COMPILED.set()
    out["wall_s"] = time.perf_counter() - t0
    return out


def _run_job(job: _Job) -> dict:
    """Worker side: run one scenario, sending every chunk to the run as it is made, then
    an end marker (after the last chunk on the same queue)."""

    def put(chunk: SimChunk) -> None:
        _CHUNKS.put(("chunk", chunk))

    try:
        return job.run([put])
    finally:
        _CHUNKS.put(("end", job.scenario.name))


class ScenarioPool:
    """Worker processes for the scenarios, started before the design so they are ready by
    the time it ends.

    At the start one worker compiles the simulation kernel of the network (one step of the
    first scenario on a stand-in design of the network's shapes: the kernel depends on the
    plant, the dictionary, the coupling kind and the ``sim`` settings, not on the design) and
    writes it to numba's on-disk cache; the others wait for it and load it from the cache.
    So the kernel is compiled once, beside the design, and the scenarios, queued behind that
    preparation as the design ends (:meth:`start`), begin as soon as a worker is ready. Scenario chunks and the workers' log records (the compile
    lines, with their own time stamps) come back through queues; the workers also draw
    figures and run the checks they are given (:meth:`submit`). They ignore Ctrl-C and die
    with this process, also on SIGKILL.

    Parameters
    ----------
    n_workers : int
        Worker processes (at most the number of scenarios is useful); they start and import
        the simulator at once, :meth:`prepare` gives them the network's kernel.
    """

    def __init__(self, n_workers: int) -> None:
        import threading

        # loky's executor (not joblib's shared one): like multiprocessing's spawn, but the
        # workers never re-run the launching script (an unguarded script stays safe)
        from joblib.externals.loky.backend.context import get_context
        from joblib.externals.loky.process_executor import ProcessPoolExecutor

        from ddism_lab.util import worker_initializer

        self.n_workers = max(1, int(n_workers))
        ctx = get_context("loky")
        self._chunks = ctx.Queue()
        self._logs = ctx.Queue()
        compiled = ctx.Event()
        self._events = (compiled,)
        _, (parent,) = worker_initializer()
        self._executor = ProcessPoolExecutor(
            self.n_workers,
            context=ctx,
            initializer=_pool_init,
            initargs=(parent, self._chunks, self._logs, compiled),
        )
        self._forwarder = threading.Thread(target=self._forward_logs, daemon=True)
        self._forwarder.start()
        self._ready: list[Any] = []
        self._started: dict[str, Any] = {}
        # the workers start now; one imports the simulator (the others wait for its compile
        # first: on a fresh machine two at once would both byte-compile numba)
        self._executor.submit(_warm_imports)

    def prepare(self, network: Network, sim_cfg: Any, *, seed: int) -> None:
        """Load (or compile) the kernel of ``network`` in the workers, in the background."""
        sim = sim_cfg if isinstance(sim_cfg, SimSettings) else SimSettings.from_config(sim_cfg)
        if sim.engine != "numba" or not sim.scenarios or self._ready:
            return
        job = _Job(network, None, sim, sim.scenarios[0], seed, None, 0.0)
        self._ready = [self._executor.submit(_prepare, job, k == 0) for k in range(self.n_workers)]
        log.info(
            "%d scenario worker(s) started; one loads or compiles the simulation kernel while "
            "the design runs",
            self.n_workers,
        )

    def _forward_logs(self) -> None:
        while True:
            try:
                record = self._logs.get()
            except (EOFError, OSError, ValueError):
                return
            if record is None:
                return
            target = logging.getLogger(record.name)
            if target.isEnabledFor(record.levelno):  # the workers send every level
                target.handle(record)

    def _check_ready(self) -> None:
        """Warn about a worker that could not load the kernel ahead (once it is known)."""
        for f in [f for f in self._ready if f.done()]:
            self._ready.remove(f)
            err = None if f.exception() is not None else f.result().get("error")
            if f.exception() is not None or err:
                log.warning(
                    "a scenario worker could not load the kernel ahead: %s", err or f.exception()
                )

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run ``fn(*args, **kwargs)`` in a worker (after the work submitted before it)."""
        return self._executor.submit(fn, *args, **kwargs)

    def start(
        self,
        network: Network,
        block: Any,
        certificate: Any,
        sim_cfg: Mapping,
        *,
        seed: int,
        ism_region: float = 0.0,
    ) -> None:
        """Start the scenarios now (as :func:`simulate_from_config` would with this pool);
        their chunks wait in the queue until it collects them. Nothing starts when the
        settings are refused (:func:`simulate_from_config` then raises)."""
        try:
            _, jobs = _scenario_jobs(network, block, certificate, sim_cfg, seed, ism_region)
        except Exception:  # noqa: BLE001 - reported by simulate_from_config
            return
        if jobs:
            self._started = self._submit(jobs)

    def _submit(self, jobs: Sequence[_Job]) -> dict[str, Any]:
        """Queue the scenarios (the longest first) behind the kernel's preparation: no
        waiting here; a worker takes one as soon as it has loaded the kernel."""
        order = sorted(jobs, key=lambda j: -float(j.scenario.horizon))  # the longest first
        return {j.scenario.name: self.submit(_run_job, j) for j in order}

    def run(
        self,
        jobs: Sequence[_Job],
        sinks: Sequence[Callback],
        on_done: Callable[[str, dict], None] | None = None,
    ) -> dict[str, dict]:
        """Run the scenarios (the longest first); every chunk reaches ``sinks`` here while
        they run; ``on_done(name, metrics)`` is called as each one ends (its chunks all
        delivered). Returns ``{name: metrics}`` in the order of ``jobs``."""
        started = self._started
        self._started = {}
        if not started:
            started = self._submit(jobs)
        elif set(started) != {j.scenario.name for j in jobs}:
            raise RuntimeError(
                f"the pool started the scenarios {sorted(started)}, not these: call start() "
                "with the arguments of simulate_from_config"
            )
        futures = started
        results: dict[str, dict] = {}
        while len(results) < len(futures):
            try:
                kind, payload = self._chunks.get(timeout=0.05)
            except queue_mod.Empty:
                self._check_ready()
                for f in futures.values():  # a scenario raised or its worker died
                    if f.done() and f.exception() is not None:
                        raise f.exception() from None  # type: ignore[misc]
                continue
            if kind == "chunk":
                for cb in sinks:
                    cb(payload)
            elif kind == "end":
                results[payload] = futures[payload].result()
                if on_done is not None:
                    on_done(payload, results[payload])
        return {j.scenario.name: results[j.scenario.name] for j in jobs}

    def close(self) -> None:
        """End the workers at once (idle at the end of a run; on an error or for an unused
        pool, e.g. still compiling for an uncertified network, whatever they were doing):
        an idle worker's interpreter teardown takes seconds (numba). Then the queues'
        semaphores are released (a run ends with ``os._exit``: none is left to the
        resource tracker)."""
        import gc

        if self._executor is None:
            return
        try:
            self._logs.put(None)
        except (OSError, ValueError):
            pass
        self._forwarder.join(timeout=1.0)
        try:
            self._executor.shutdown(wait=True, kill_workers=True)
        except Exception:  # noqa: BLE001 - a broken pool is already down
            pass
        for q in (self._chunks, self._logs):
            q.close()
            q.cancel_join_thread()
        self._executor = self._chunks = self._logs = self._events = None
        self._ready, self._started = [], {}
        gc.collect()

    def __enter__(self) -> ScenarioPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_PRESTARTED: list[ScenarioPool] = []


def prestart_workers(n_workers: int) -> None:
    """Start ``n_workers`` scenario workers now, before the run's network is built (the CLI
    does so right after composing the config); the run adopts them (:func:`take_workers`)."""
    discard_workers()
    _PRESTARTED.append(ScenarioPool(n_workers))


def take_workers(n_workers: int) -> ScenarioPool:
    """The pre-started workers when there are ``n_workers`` of them, else a new pool."""
    pool = _PRESTARTED.pop() if _PRESTARTED else None
    if pool is not None and pool.n_workers == n_workers:
        return pool
    if pool is not None:
        pool.close()
    return ScenarioPool(n_workers)


def discard_workers() -> None:
    """End pre-started workers no run took (e.g. the job was refused or skipped)."""
    while _PRESTARTED:
        _PRESTARTED.pop().close()


def _run_here(
    jobs: Sequence[_Job], sinks: Sequence[Callback], on_done: Callable[[str, dict], None]
) -> dict[str, dict]:
    results = {}
    for job in jobs:
        results[job.scenario.name] = job.run(sinks)
        on_done(job.scenario.name, results[job.scenario.name])
    return results


def _scenario_jobs(
    network: Network, block: Any, certificate: Any, sim_cfg: Any, seed: int, ism_region: float
) -> tuple[SimSettings, list[_Job]]:
    """The validated ``sim`` group and one job per scenario (none when it is off)."""
    settings = sim_cfg if isinstance(sim_cfg, SimSettings) else SimSettings.from_config(sim_cfg)
    if not settings.enabled:
        return settings, []
    settings.check(n_subsystems=network.n_subsystems, gamma_bound=_gamma_bound(network))
    kappa = None
    if certificate is not None and getattr(certificate, "certified", False):
        kappa = float(certificate.kappa)
    jobs = [
        _Job(network, block, settings, sc, seed, kappa, float(ism_region))
        for sc in settings.scenarios
    ]
    return settings, jobs


def scenario_workers(sim_cfg: Any) -> int:
    """How many worker processes the scenarios of ``sim_cfg`` run in (1: in this process).

    ``sim.n_jobs`` (0: the cores), at most one per scenario; 0 when the simulation is off.
    """
    sim = sim_cfg if isinstance(sim_cfg, SimSettings) else SimSettings.from_config(sim_cfg)
    if not sim.enabled or not sim.scenarios:
        return 0
    n = sim.n_jobs if sim.n_jobs > 0 else (os.cpu_count() or 1)
    return max(1, min(n, len(sim.scenarios)))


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
    pool: ScenarioPool | None = None,
    on_scenario: Callable[[str, dict], None] | None = None,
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
    pool : ScenarioPool, optional
        Workers started earlier (the pipeline starts them before the design, so the kernel
        is compiled beside it); with ``sim.n_jobs > 1`` and none given, a pool is started
        here and stopped at the end.
    on_scenario : callable, optional
        ``on_scenario(name, metrics)`` as each scenario ends (all its chunks delivered).

    Returns
    -------
    dict
        ``{"settings": ..., "scenarios": {name: metrics}, "figures": [paths]}`` (JSON-able);
        ``{"enabled": False, ...}`` with no scenarios when ``sim.enabled`` is false.
    """
    settings, jobs = _scenario_jobs(network, block, certificate, sim_cfg, seed, ism_region)
    if not settings.enabled:
        return {"enabled": False, "settings": settings.to_dict(), "scenarios": {}, "figures": []}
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

    def done(name: str, metrics: dict) -> None:
        progress.finish(name, metrics["status"], metrics["t_final"])
        if on_scenario is not None:
            on_scenario(name, metrics)

    n_jobs = scenario_workers(settings)
    with progress:
        if n_jobs <= 1:
            results = _run_here(jobs, sinks, done)
        elif pool is not None:
            results = pool.run(jobs, sinks, done)
        else:
            with ScenarioPool(n_jobs) as own:
                own.prepare(network, settings, seed=seed)
                results = own.run(jobs, sinks, done)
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
