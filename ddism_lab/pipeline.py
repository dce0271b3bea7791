"""``run(cfg) -> RunResult``: the only place where the stages are wired together.

One path for every network (one class or several): validate the config, build the network,
design it (Algorithm 1 per class, Theorem 3 over all ``N``), write ``design.parquet`` and
``metrics.json`` (simulation pending), simulate and record, rewrite ``metrics.json``, mark the
run ``COMPLETE``. A run killed at any point keeps what the finished stages wrote.

With ``sim.n_jobs > 1`` the scenario workers start with the run: one compiles the simulation
kernel while the design runs (the log says when and for how long), the scenarios start as the
design ends, and as each one ends its metrics go into ``metrics.json`` (``sim.status``
``running``) before a worker draws its figures; the first free worker runs the
equivalent-control re-simulation of the checks meanwhile. The artefacts and their numbers are
those of a run in one process.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddism_lab import __version__, recorded
from ddism_lab.artefacts import (
    SIM_RUNNING,
    design_metrics,
    design_table,
    network_summary,
    network_table,
    write_config,
    write_json_atomic,
    write_table_atomic,
)
from ddism_lab.config import RunSettings, to_plain
from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.design.compose import NetworkCertificate, NetworkCLF
from ddism_lab.design.status import HINTS, Status
from ddism_lab.metrics import PeakRSS
from ddism_lab.network import Network
from ddism_lab.network_config import network_from_config, root_settings
from ddism_lab.network_design import (
    NetworkDesign,
    design_classes,
    design_network,
    design_shard_task,
    tune_kappa,
)

__all__ = [
    "RunResult",
    "run",
    "design_network",
    "design_classes",
    "design_shard_task",
    "design_table",
    "network_summary",
    "tune_kappa",
    "write_json_atomic",
    "failure_reason",
]

log = logging.getLogger("ddism_lab")


@dataclass
class RunResult:
    """What a run produced.

    Attributes
    ----------
    metrics : dict
        The content of ``metrics.json``.
    design : NetworkDesign
        Per-class blocks and the network certificate.
    out_dir : Path or None
    log : list of str
        The run's log lines.
    """

    metrics: dict
    design: NetworkDesign
    out_dir: Path | None
    log: list[str] = field(default_factory=list)

    @property
    def network(self) -> Network:
        """The designed network."""
        return self.design.network

    @property
    def certificate(self) -> NetworkCertificate:
        """Theorem 3 over the whole network."""
        return self.design.certificate

    @property
    def block(self) -> DesignBlock:
        """The design block of a one-class network (``design.blocks[k]`` otherwise)."""
        return self.design.block

    @property
    def blocks(self) -> list[DesignBlock]:
        """One design block per class."""
        return self.design.blocks

    @property
    def clf(self) -> NetworkCLF:
        """The network CLF of a one-class network."""
        return self.design.clf()

    @property
    def rounds(self) -> list:
        """Algorithm 1's round reports of a one-class network."""
        return self.design.reports[0] if len(self.design.reports) == 1 else self.design.reports


def run(cfg: Any, out_dir: str | Path | None = None, *, mark_complete: bool = True) -> RunResult:
    """Run one experiment: validate, design (Algorithm 1), compose, simulate, write artefacts.

    Parameters
    ----------
    cfg : DictConfig or dict
        The composed config (see ``conf/``); a ``classes`` list makes the network
        heterogeneous (see :mod:`ddism_lab.network`).
    out_dir : path, optional
        Where artefacts go; defaults to Hydra's run directory, or no files when neither.
    mark_complete : bool
        Write ``COMPLETE`` at the end (the CLI passes False and writes it itself, last).

    Returns
    -------
    RunResult
    """
    plain = to_plain(cfg)
    out = Path(out_dir) if out_dir is not None else _output_dir()
    settings = root_settings(plain)
    network = network_from_config(plain, settings)
    settings = recorded.prepare(settings, network, out)  # data.source=recorded, data.export
    lines: list[str] = []

    def log_fn(msg: str) -> None:
        lines.append(msg)
        log.info(msg)

    _start(out, plain)
    with _scenario_workers(network, settings) as pool:  # they compile the kernel meanwhile
        design, memory = _design(network, settings, plain, log_fn)
        _start_scenarios(pool, design, settings)  # they run while the design is written
        metrics = design_metrics(design, settings, memory=memory)
        recorded.finish(settings, design, out, metrics)  # data.parquet, data_request.csv
        table = network_table(design)
        _write_design(out, table, metrics)  # design.parquet, metrics.json (simulation pending)
        work = _Background(pool, design, settings, plain, out, metrics)
        metrics["sim"], draw = _simulate_and_record(
            design, settings, table, out, plain, log_fn=log_fn, work=work
        )
        _write_metrics(out, metrics)  # the simulation's results (figures pending)
        if draw is not None:
            metrics["sim"]["figures"] = draw()
        metrics["guarantees"] = _guarantees(design, settings, plain, out, work)
    _finish(out, metrics, mark_complete)  # metrics.json with the figures, COMPLETE
    return RunResult(metrics, design, out, lines)


# ---------------------------------------------------------------- the stages
def _output_dir() -> Path | None:
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except Exception:  # noqa: BLE001 - not running under Hydra
        return None


def _start(out: Path | None, plain: dict) -> None:
    """``config.yaml`` first; an old ``COMPLETE`` goes (the run is not complete yet)."""
    if out is None:
        return
    out.mkdir(parents=True, exist_ok=True)
    write_config(out / "config.yaml", plain)
    (out / "COMPLETE").unlink(missing_ok=True)


def _design(network: Network, settings: RunSettings, plain: dict, log_fn):
    """Algorithm 1 per class and Theorem 3, measuring the memory it takes."""
    design_cfg = dict(plain.get("design") or {})
    tune = int(design_cfg.get("tune_samples", 8)) if design_cfg.get("tune_kappa") else None
    with PeakRSS() as memory:
        design = design_classes(network, settings, tune_samples=tune, log_fn=log_fn)
    return design, memory


def _write_design(out: Path | None, table: Any, metrics: dict) -> None:
    """``design.parquet`` and ``metrics.json`` (simulation pending), as soon as they exist."""
    if out is None:
        return
    write_table_atomic(out / "design.parquet", table)
    write_json_atomic(out / "metrics.json", metrics)


def _guarantees(
    design: NetworkDesign, settings: RunSettings, plain: dict, out, work: _Background
) -> dict:
    """The a-posteriori checks of the certificate (the guarantees checked, not only simulated);
    the equivalent-control re-simulation has run beside the scenarios when it could."""
    from ddism_lab.checks import posterior_checks

    return posterior_checks(design, settings, plain, out, equivalent=work.equivalent_result())


@contextlib.contextmanager
def _scenario_workers(network: Network, settings: RunSettings) -> Iterator[Any]:
    """The scenario worker processes, started now so that one of them compiles (or loads)
    the simulation kernel while the design runs; None when the scenarios run in this
    process (``sim.n_jobs = 1``), the simulator is off or the engine is numpy. Ended at the
    end (idle by then) or on an error (whatever they do)."""
    from ddism_lab.simulate.scenarios import discard_workers, scenario_workers, take_workers
    from ddism_lab.simulate.settings import SimSettings

    try:
        sim = SimSettings.from_config(settings.sim)
        n = scenario_workers(sim) if sim.engine == "numba" else 0
    except Exception:  # noqa: BLE001 - a bad sim group is reported where it is used
        n = 0
    if n <= 1:
        discard_workers()  # started by the CLI for another config
        yield None
        return
    pool = take_workers(n)  # started by the CLI already, or now
    try:
        pool.prepare(network, sim, seed=settings.seed)
        yield pool
    finally:
        pool.close()


def _sim_design(design: NetworkDesign) -> tuple[Any, Any]:
    """The block(s) and certificate the simulator takes."""
    one = design.network.n_classes == 1
    return (design.block if one else design.blocks), design.certificate


def _ism_region(design: NetworkDesign, settings: RunSettings) -> float:
    """The smallest ``ism.region`` of the classes (0: no screen, nothing to warn about)."""
    regions = [(c.settings or settings).design.ism.region for c in design.network.classes]
    return min([r for r in regions if r > 0], default=0.0)


def _start_scenarios(pool: Any, design: NetworkDesign, settings: RunSettings) -> None:
    """With scenario workers and a certified network: start the scenarios at once."""
    if pool is None or not design.certificate.certified:
        return
    if not settings.sim.get("enabled", False):
        return
    pool.start(
        design.network, *_sim_design(design), settings.sim, seed=settings.seed,
        ism_region=_ism_region(design, settings),
    )  # fmt: skip


class _Background:
    """What the scenario workers do for the run besides the scenarios.

    As each scenario ends its metrics go into ``metrics.json`` and its figures are drawn
    by a free worker (so a figure on disk always has its scenario's metrics beside it); the
    first free worker also runs the equivalent-control re-simulation of the checks. Without
    workers (``pool`` None) nothing runs here: figures and checks run after the scenarios.
    """

    def __init__(self, pool, design, settings, plain, out, metrics) -> None:
        self.pool, self.design, self.settings, self.plain = pool, design, settings, plain
        self.out, self.metrics = out, metrics
        self.done: dict[str, dict] = {}
        self.figures: dict[str, Any] = {}  # figure stage -> future of its paths
        self._equivalent: Any = None
        from ddism_lab.checks import CheckSettings

        self._equivalent_on = pool is not None and bool(
            CheckSettings.from_config(plain.get("checks")).equivalent.enabled
        )

    def scenario_done(self, name: str, sm: dict, collector, sim, network_name: str) -> None:
        """A scenario ended: record it, draw its figures, start the equivalent check."""
        self.done[name] = sm
        if self.out is not None:
            self.metrics["sim"] = {**SIM_RUNNING, "scenarios": dict(self.done)}
            write_json_atomic(self.out / "metrics.json", self.metrics)
        if self.pool is None:
            return
        if collector is not None and name in collector.scenarios:
            from ddism_lab.figures import scenario_figures

            traj = collector.trajectory(name)
            for which in ("states", "sliding"):  # two tasks: both workers draw at the end
                self.figures[f"{name}_{which}"] = self.pool.submit(
                    scenario_figures, traj, self.out / "figures", meta=sm, which=(which,),
                    network_name=network_name, formats=sim.figure_formats,
                )  # fmt: skip
        from ddism_lab.checks import equivalent_check

        if self._equivalent is None and self._equivalent_on:
            self._equivalent = self.pool.submit(
                equivalent_check, self.design, self.settings, self.plain, self.out
            )

    def equivalent_result(self) -> dict | None:
        """The equivalent check's result when it ran in a worker, else None."""
        return None if self._equivalent is None else self._equivalent.result()


def _write_metrics(out: Path | None, metrics: dict) -> None:
    if out is not None:
        write_json_atomic(out / "metrics.json", metrics)


def _finish(out: Path | None, metrics: dict, mark_complete: bool = True) -> None:
    if out is None:
        return
    write_json_atomic(out / "metrics.json", metrics)
    if mark_complete:
        (out / "COMPLETE").write_text("ok\n")


def _simulate_and_record(design, settings, table, out, plain, *, log_fn, work):
    """Closed-loop scenarios (when ``sim.enabled``) streamed to the configured recorders.

    Recorders are always closed, also on error; with ``out_dir`` unset nothing is recorded.
    Returns the ``metrics["sim"]`` entry and the figure stage (a callable returning the
    written paths, or None), which runs after the scenarios' results are on disk.
    """
    from ddism_lab.recorders import FanOut, make_recorder

    network, cert = design.network, design.certificate
    sim_on = bool(settings.sim.get("enabled", False))
    logger_kind = str(settings.logger.get("kind", "none"))
    if not sim_on and (out is None or logger_kind == "none"):
        return None, None
    rec = (
        make_recorder(
            settings.logger,
            out_dir=out,
            run_id=f"{settings.experiment}-{out.parent.name}-{out.name}",
            config=plain,
            version=__version__,
        )
        if out is not None
        else FanOut([])
    )
    with rec:
        rec.log_design(table, network_summary(network, cert))
        if not sim_on:
            return None, None
        if not cert.certified:
            log_fn("simulation skipped: the network is not certified")
            return {"skipped": "the network is not certified; nothing to simulate"}, None
        t0 = time.perf_counter()
        result, draw = _simulate(design, settings, out, rec, work)
        result["wall_s"] = time.perf_counter() - t0
    for name, sm in result.get("scenarios", {}).items():
        log_fn(
            f"sim {name}: final |x|_inf={sm.get('final_norm_inf', float('nan')):.3g} "
            f"max|sigma|={sm.get('max_abs_sigma', float('nan')):.3g} "
            f"clf_bound_ok={sm.get('clf_bound_ok')}"
        )
    return result, draw


def _simulate(design: NetworkDesign, settings: RunSettings, out, rec, work: _Background):
    """The fused kernel's scenarios (one block per class); figures from the streamed chunks.

    Returns the ``metrics["sim"]`` entry and the figure stage (None without figures): with
    scenario workers each scenario's figures are being drawn since it ended and the stage
    adds the Lyapunov figure; without, the stage draws them all.
    """
    from ddism_lab.figures import ChunkCollector, lyapunov_figure, lyapunov_part, make_figures
    from ddism_lab.simulate import SimSettings, simulate_from_config

    sim = SimSettings.from_config(settings.sim)
    collector = ChunkCollector() if (out is not None and sim.figures) else None
    sinks = [rec] if collector is None else [rec, collector]
    network = design.network
    name = network.interconnection.name
    result = simulate_from_config(
        network,
        *_sim_design(design),
        settings.sim,
        seed=settings.seed,
        callbacks=sinks,
        ism_region=_ism_region(design, settings),
        pool=work.pool,
        on_scenario=lambda sc, sm: work.scenario_done(sc, sm, collector, sim, name),
    )
    if collector is None:
        return result, None
    figures = Path(out) / "figures"
    if work.pool is None:

        def draw() -> list[str]:
            paths = make_figures(
                collector, figures, metrics=result["scenarios"], network_name=name,
                formats=sim.figure_formats,
            )  # fmt: skip
            return [str(p) for p in paths]

        return result, draw
    have = [s for s in result["scenarios"] if s in collector.scenarios]
    trajs = [lyapunov_part(collector.trajectory(s)) for s in have]
    work.figures["lyapunov"] = work.pool.submit(
        lyapunov_figure, trajs, figures, metrics=result["scenarios"], network_name=name,
        formats=sim.figure_formats,
    )  # fmt: skip

    def gather() -> list[str]:
        order = [f"{s}_{w}" for s in result["scenarios"] for w in ("states", "sliding")]
        order.append("lyapunov")
        return [str(p) for k in order if k in work.figures for p in work.figures[k].result()]

    return result, gather


def failure_reason(result: RunResult) -> str | None:
    """One-line reason a run did not certify its network, or None."""
    if result.certificate.certified:
        return None
    m = result.metrics
    if m["n_failed"]:
        return (
            f"{m['n_failed']}/{m['N']} subsystem(s) not certified {m['failures']}; "
            f"first: {m['first_failure']}"
        )
    return result.certificate.message or HINTS[Status.SDP_INFEASIBLE]
