"""``run(cfg) -> RunResult``: the only place where the stages are wired together.

One path for every network (one class or several): validate the config, build the network,
design it (Algorithm 1 per class, Theorem 3 over all ``N``), write ``design.parquet`` and
``metrics.json`` (simulation pending), simulate and record, rewrite ``metrics.json``, mark the
run ``COMPLETE``. A run killed at any point keeps what the finished stages wrote.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddism_lab import __version__, recorded
from ddism_lab.artefacts import (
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
    design, memory = _design(network, settings, plain, log_fn)
    metrics = design_metrics(design, settings, memory=memory)
    recorded.finish(settings, design, out, metrics)  # data.parquet, data_request.csv
    table = network_table(design)
    _write_design(out, table, metrics)  # design.parquet, metrics.json (simulation pending)
    metrics["sim"], draw = _simulate_and_record(design, settings, table, out, plain, log_fn=log_fn)
    _write_metrics(out, metrics)  # the simulation's results (figures pending)
    if draw is not None:
        metrics["sim"]["figures"] = draw()
    metrics["guarantees"] = _guarantees(design, settings, plain, out)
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


def _guarantees(design: NetworkDesign, settings: RunSettings, plain: dict, out) -> dict:
    """The a-posteriori checks of the certificate (the guarantees checked, not only simulated)."""
    from ddism_lab.checks import posterior_checks

    return posterior_checks(design, settings, plain, out)


def _write_metrics(out: Path | None, metrics: dict) -> None:
    if out is not None:
        write_json_atomic(out / "metrics.json", metrics)


def _finish(out: Path | None, metrics: dict, mark_complete: bool = True) -> None:
    if out is None:
        return
    write_json_atomic(out / "metrics.json", metrics)
    if mark_complete:
        (out / "COMPLETE").write_text("ok\n")


def _simulate_and_record(design, settings, table, out, plain, *, log_fn):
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
        result, draw = _simulate(design, settings, out, rec)
        result["wall_s"] = time.perf_counter() - t0
    for name, sm in result.get("scenarios", {}).items():
        log_fn(
            f"sim {name}: final |x|_inf={sm.get('final_norm_inf', float('nan')):.3g} "
            f"max|sigma|={sm.get('max_abs_sigma', float('nan')):.3g} "
            f"clf_bound_ok={sm.get('clf_bound_ok')}"
        )
    return result, draw


def _simulate(design: NetworkDesign, settings: RunSettings, out, rec):
    """The fused kernel's scenarios (one block per class); figures from the streamed chunks.

    Returns the ``metrics["sim"]`` entry and the figure stage (None without figures).
    """
    from ddism_lab.figures import ChunkCollector, make_figures
    from ddism_lab.simulate import SimSettings, simulate_from_config

    sim = SimSettings.from_config(settings.sim)
    collector = ChunkCollector() if (out is not None and sim.figures) else None
    sinks = [rec] if collector is None else [rec, collector]
    network, cert = design.network, design.certificate
    regions = [(c.settings or settings).design.ism.region for c in network.classes]
    screened = [r for r in regions if r > 0]  # 0: no screen, nothing to warn about
    result = simulate_from_config(
        network,
        design.block if network.n_classes == 1 else design.blocks,
        cert,
        settings.sim,
        seed=settings.seed,
        callbacks=sinks,
        ism_region=min(screened, default=0.0),
    )
    if collector is None:
        return result, None

    def draw() -> list[str]:
        paths = make_figures(
            collector,
            Path(out) / "figures",
            metrics=result["scenarios"],
            network_name=network.interconnection.name,
            formats=sim.figure_formats,
        )
        return [str(p) for p in paths]

    return result, draw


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
