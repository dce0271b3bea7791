"""``run(cfg) -> RunResult``: the only place where the stages are wired together."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab import __version__
from ddism_lab.config import RunSettings, to_plain, validate_config
from ddism_lab.data import collect_trajectories
from ddism_lab.design.algorithm import DesignBlock, design_dataset, run_algorithm1
from ddism_lab.design.compose import NetworkCertificate, NetworkCLF, check_small_gain
from ddism_lab.design.status import HINTS, Status
from ddism_lab.design.verify import CHECKS
from ddism_lab.dictionary import Dictionary
from ddism_lab.metrics import PeakRSS, to_mbit
from ddism_lab.network import Network, build_network
from ddism_lab.parallel import execute, plan_shards
from ddism_lab.plant import Plant, PlantSpec

__all__ = ["RunResult", "run", "design_network", "design_shard_task", "write_json_atomic"]

log = logging.getLogger("ddism_lab")


@dataclass
class RunResult:
    """What a run produced."""

    metrics: dict
    block: DesignBlock
    certificate: NetworkCertificate
    network: Network
    clf: NetworkCLF
    out_dir: Path | None
    rounds: list = field(default_factory=list)


# ---------------------------------------------------------------- worker side
_WORKER: dict[str, Any] = {}


def _compiled(plant: dict, dictionary: dict) -> tuple[Plant, Dictionary]:
    key = json.dumps([plant, dictionary], sort_keys=True)
    hit = _WORKER.get(key)
    if hit is None:
        spec = PlantSpec.from_config(plant)
        hit = (Plant(spec), Dictionary.from_spec(dictionary))
        _WORKER[key] = hit
    return hit


def design_shard_task(task: dict) -> DesignBlock:
    """Collect and design one shard (runs in a worker process; plain data in and out)."""
    plant, dictionary = _compiled(task["plant"], task["dictionary"])
    t0 = time.perf_counter()
    ds = collect_trajectories(
        plant,
        task["data"],
        task["index"],
        task["D"],
        task["D_norm"],
        seed=task["seed"],
        round_=task["round"],
    )
    t_data = time.perf_counter() - t0
    block = design_dataset(
        ds,
        dictionary,
        task["kappa"],
        task["mu"],
        task["design"],
        round_=task["round"],
        t_data=t_data,
    )
    block.scalars["held_bytes"] = np.full(len(block), (ds.nbytes() + block.nbytes()) / len(block))
    return block


# ---------------------------------------------------------------- driver side
def design_network(
    network: Network,
    settings: RunSettings,
    *,
    kappa: np.ndarray | None = None,
    mu: np.ndarray | None = None,
    log_fn=None,
) -> tuple[DesignBlock, NetworkCertificate, list, dict]:
    """Algorithm 1 over the whole network, in parallel shards; returns timings too.

    Parameters
    ----------
    network : Network
    settings : RunSettings
    kappa, mu : ndarray, shape (N,), optional
        Per-subsystem ``kappa_i``, ``mu_i`` (default: the config's scalars for all).
    log_fn : callable, optional
        Receives one line per Algorithm-1 round.
    """
    N = network.n_subsystems
    n, m, z = network.n_states, network.plant.n_inputs, network.dictionary.n_features
    kappa = np.full(N, settings.kappa) if kappa is None else np.asarray(kappa, float)
    mu = np.full(N, settings.mu) if mu is None else np.asarray(mu, float)
    for name, v in (("kappa", kappa), ("mu", mu)):
        if v.shape != (N,) or not np.all(v > 0):
            raise ValueError(f"{name} must be {N} positive numbers (design.{name} > 0)")
    plant_d = network.plant.to_dict()
    dict_d = network.dictionary.to_spec()
    lost: list[dict] = []

    def collect_and_design(idx: np.ndarray, rnd: int, T: int) -> DesignBlock:
        data_s = dataclasses.replace(settings.data, T=T)
        shards = plan_shards(idx, settings.parallel.n_jobs, settings.parallel.shard_size)
        tasks = []
        for sh in shards:
            D, Dn = network.coupling_for(sh)
            tasks.append(
                {
                    "plant": plant_d,
                    "dictionary": dict_d,
                    "index": sh,
                    "D": D,
                    "D_norm": Dn,
                    "kappa": kappa[sh],
                    "mu": mu[sh],
                    "seed": settings.seed,
                    "round": rnd,
                    "data": data_s,
                    "design": settings.design,
                }
            )
        results, failures = execute(
            design_shard_task, tasks, settings.parallel, desc=f"design round {rnd}"
        )
        blocks = []
        for k, res in enumerate(results):
            if res is None:
                b = DesignBlock.empty(shards[k], n, m, z)
                b.status[:] = int(Status.WORKER_LOST)
                fail = next(f for f in failures if f.shard == k)
                msg = f"shard {k} (subsystems {shards[k][0]}..{shards[k][-1]}) lost: {fail.error}"
                b.messages = [msg] * len(b)
                b.round[:] = rnd
                b.T[:] = T
                b.scalars["held_bytes"] = np.zeros(len(b))
                lost.append(
                    {
                        "round": rnd,
                        "shard": k,
                        "first": int(shards[k][0]),
                        "last": int(shards[k][-1]),
                        "error": fail.error,
                    }
                )
                blocks.append(b)
            else:
                blocks.append(res)
        return DesignBlock.concat(blocks)

    t_compose = [0.0]

    def compose(block: DesignBlock) -> NetworkCertificate:
        t0 = time.perf_counter()
        sc = block.scalars
        cert = check_small_gain(
            network.interconnection, sc["kappa"], sc["rho"], sc["alpha1"], sc["alpha2"], block.ok
        )
        t_compose[0] += time.perf_counter() - t0
        return cert

    block, cert, reports = run_algorithm1(
        N, collect_and_design, compose, settings.data.T, settings.design, log=log_fn
    )
    return block, cert, reports, {"compose_s": t_compose[0], "lost_shards": lost}


def tune_kappa(network: Network, settings: RunSettings, *, n_samples: int = 8):
    """Per-subsystem ``kappa_i`` maximising the small-gain margin (see ``design.tuning``).

    ``alpha1(kappa)`` is sampled from the SDPs of ``n_samples`` subsystems' data (collected
    with a separate seed stream, round -1), then every ``kappa_j`` is chosen from its inflow.
    """
    from ddism_lab.design.tuning import alpha1_curve, choose_kappa

    N = network.n_subsystems
    idx = np.unique(np.linspace(0, N - 1, min(n_samples, N)).astype(np.int64))
    D, Dn = network.coupling_for(idx)
    plant = Plant(network.plant)
    ds = collect_trajectories(plant, settings.data, idx, D, Dn, seed=settings.seed, round_=10**6)
    curve = alpha1_curve(ds, network.dictionary, settings.design.iss, mu=settings.mu)
    rho = network.D_norm() ** 2 / settings.mu
    inflow = network.interconnection.out_sum(rho)
    kappa = choose_kappa(curve, inflow, mu=1.0)
    return kappa, {
        "curve": curve.to_dict(),
        "kappa_min": float(kappa.min()),
        "kappa_max": float(kappa.max()),
    }


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to ``path`` via a temporary file and rename (never half-written)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, default=_json_default, allow_nan=True)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _fixed_list(a: np.ndarray):
    """(S, *shape) -> nested fixed-size list arrow column (arrays as lists, no Python loop)."""
    import pyarrow as pa

    a = np.ascontiguousarray(a, dtype=float)
    arr = pa.array(a.reshape(-1))
    for size in reversed(a.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, size)
    return arr


def design_table(block: DesignBlock, cert: NetworkCertificate):
    """Per-subsystem arrow table (one row per subsystem)."""
    import pyarrow as pa

    labels = np.array([s.label for s in Status])
    sc = block.scalars
    cols = {
        "i": pa.array(block.index),
        "status": pa.array(labels[block.status.astype(int)]),
        "verified": pa.array(block.verified),
        "alpha1": sc["alpha1"],
        "alpha2": sc["alpha2"],
        "rho": sc["rho"],
        "kappa_i": sc["kappa"],
        "mu_i": sc["mu"],
        "K": _fixed_list(block.K),
        "P": _fixed_list(block.P),
        "B_hat": _fixed_list(block.B_hat),
        "C": _fixed_list(block.C),
        "Theta": sc["Theta"],
        "Xi": cert.Xi,
        "round": block.round,
        "T": block.T,
        "message": pa.array(block.messages),
    }
    for k in ("theta_bound", "cond_delta", "cond_delta_bar", "res_data", "res_data_bar", *CHECKS):
        cols[k] = sc[k]
    for k, v in block.timings.items():
        cols[f"t_{k}_s"] = v
    return pa.table({k: (v if isinstance(v, pa.Array) else pa.array(v)) for k, v in cols.items()})


def _output_dir(cfg: Any) -> Path | None:
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except Exception:  # noqa: BLE001 - not running under Hydra
        return None


def run(cfg: Any, out_dir: str | Path | None = None, *, mark_complete: bool = True) -> RunResult:
    """Run one experiment: validate, design (Algorithm 1), compose, write artefacts.

    Parameters
    ----------
    cfg : DictConfig or dict
        The composed config (see ``conf/``).
    out_dir : path, optional
        Where artefacts go; defaults to Hydra's run directory, or no files when neither.
    mark_complete : bool
        Write ``COMPLETE`` at the end (the CLI passes False and writes it itself, last).

    Returns
    -------
    RunResult
    """
    plain = to_plain(cfg)
    out = Path(out_dir) if out_dir is not None else _output_dir(cfg)
    if plain.get("classes"):  # heterogeneous network (beyond the paper)
        from ddism_lab.mixed import run_mixed

        return run_mixed(plain, out)  # type: ignore[return-value]
    settings = validate_config(cfg)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _write_config(out / "config.yaml", plain)
        (out / "COMPLETE").unlink(missing_ok=True)
    network = build_network(settings.plant, settings.dictionary, settings.topology)
    N = network.n_subsystems
    lines: list[str] = []

    def log_fn(msg: str) -> None:
        lines.append(msg)
        log.info(msg)

    t0 = time.perf_counter()
    design_cfg = dict(plain.get("design") or {})
    with PeakRSS() as mem:
        kappa, tuning = None, None
        if design_cfg.get("tune_kappa", False):
            kappa, tuning = tune_kappa(
                network, settings, n_samples=int(design_cfg.get("tune_samples", 8))
            )
            log_fn(f"tuned kappa_i in [{kappa.min():.4g}, {kappa.max():.4g}]")
        block, cert, reports, extra = design_network(network, settings, kappa=kappa, log_fn=log_fn)
    wall = time.perf_counter() - t0
    stage = {k: float(v.sum()) for k, v in block.timings.items()}
    stage["compose"] = extra["compose_s"]
    rt = (sum(stage.values())) / N
    counts = np.bincount(block.status.astype(int), minlength=len(Status))
    failures = {Status(k).label: int(c) for k, c in enumerate(counts) if c and k != 0}
    metrics = {
        "experiment": settings.experiment,
        "version": __version__,
        "seed": settings.seed,
        "topology": network.interconnection.name,
        "N": N,
        "n_states": network.n_states,
        "n_inputs": network.plant.n_inputs,
        "dictionary": list(network.dictionary.feature_names),
        "z": network.dictionary.n_features,
        "T": settings.data.T,
        "tau": settings.data.tau,
        "formulation": settings.design.iss.formulation,
        "objective": settings.design.iss.objective,
        "kappa_i": settings.kappa,
        "mu_i": settings.mu,
        "certified": bool(cert.certified),
        "kappa": cert.kappa,
        "alpha1": cert.alpha1,
        "alpha2": cert.alpha2,
        "max_Xi": cert.to_dict()["max_Xi"],
        "binding": cert.to_dict()["binding"],
        "composition_message": cert.message,
        "n_certified": int(block.ok.sum()),
        "n_failed": int((~block.ok).sum()),
        "failures": failures,
        "rounds": [r.to_dict() for r in reports],
        "lost_shards": extra["lost_shards"],
        "rt_s_per_subsystem": rt,
        "mu_mbit_per_subsystem": to_mbit(mem.above_baseline) / N,
        "held_bytes_per_subsystem": float(np.mean(block.scalars["held_bytes"])),
        "peak_rss_mb": mem.peak / 2**20,
        "baseline_rss_mb": mem.baseline / 2**20,
        "design_wall_s": wall,
        "stage_s": stage,
        "parallel": {
            "backend": settings.parallel.backend,
            "n_jobs": settings.parallel.n_jobs,
            "shard_size": settings.parallel.shard_size,
        },
        "paper": settings.paper,
        "tuning": tuning,
        "sim": None,
    }
    table = design_table(block, cert)
    if out is not None:
        import pyarrow.parquet as pq

        pq.write_table(table, out / "design.parquet")  # kept even if the simulation fails
    metrics["sim"] = _simulate_and_record(
        network, block, cert, settings, table, out, plain, log_fn=log_fn
    )
    if out is not None:
        write_json_atomic(out / "metrics.json", metrics)
        if mark_complete:
            (out / "COMPLETE").write_text("ok\n")
    return RunResult(metrics, block, cert, network, NetworkCLF(block.P), out, reports)


def network_summary(network: Network, cert: NetworkCertificate, *, max_edges: int = 5000) -> dict:
    """What the recorders draw: the topology (all edges, or a sample) and the certificate."""
    net = network.interconnection
    recv, send, w = net.edges(max_edges=max_edges)
    return {
        "name": net.name,
        "n_subsystems": net.n_subsystems,
        "kind": net.kind,
        "n_edges": int(net.n_edges),
        "edges": (recv, send, w),
        "certified": bool(cert.certified),
        "kappa": float(cert.kappa),
        "alpha1": float(cert.alpha1),
        "alpha2": float(cert.alpha2),
    }


def _simulate_and_record(network, block, cert, settings, table, out, plain, *, log_fn):
    """Closed-loop scenarios (when ``sim.enabled``) streamed to the configured recorders.

    Recorders are always closed, also on error; with ``out_dir`` unset nothing is recorded.
    Returns the ``metrics["sim"]`` entry.
    """
    from ddism_lab.recorders import FanOut, make_recorder

    sim_on = bool(settings.sim.get("enabled", False))
    logger_kind = str(settings.logger.get("kind", "none"))
    if not sim_on and (out is None or logger_kind == "none"):
        return None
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
            return None
        if not cert.certified:
            log_fn("simulation skipped: the network is not certified")
            return {"skipped": "the network is not certified; nothing to simulate"}
        from ddism_lab.simulate import simulate_from_config

        t0 = time.perf_counter()
        result = simulate_from_config(
            network, block, cert, settings.sim, seed=settings.seed, out_dir=out, callbacks=[rec]
        )
        result["wall_s"] = time.perf_counter() - t0
        for name, sm in result.get("scenarios", {}).items():
            log_fn(
                f"sim {name}: final |x|_inf={sm.get('final_norm_inf', float('nan')):.3g} "
                f"max|sigma|={sm.get('max_abs_sigma', float('nan')):.3g} "
                f"clf_bound_ok={sm.get('clf_bound_ok')}"
            )
        return result


def _write_config(path: Path, plain: Any) -> None:
    from omegaconf import OmegaConf

    tmp = path.with_suffix(".tmp")
    tmp.write_text(OmegaConf.to_yaml(OmegaConf.create(plain)))
    os.replace(tmp, path)


def failure_reason(result: RunResult) -> str | None:
    """One-line reason a run did not certify its network, or None."""
    if result.certificate.certified:
        return None
    m = result.metrics
    if m["n_failed"] and "first_failure" in m:
        return f"{m['n_failed']}/{m['N']} subsystem(s) not certified {m['failures']}; first: {m['first_failure']}"
    if m["n_failed"]:
        first = next(
            (
                msg
                for msg, ok in zip(result.block.messages, result.block.ok, strict=True)
                if not ok and msg
            ),
            "",
        )
        return (
            f"{m['n_failed']}/{m['N']} subsystem(s) not certified {m['failures']}; first: {first}"
        )
    return result.certificate.message or HINTS[Status.SDP_INFEASIBLE]
