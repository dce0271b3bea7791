"""The design of a network: Algorithm 1 per class of subsystems, Theorem 3 over all ``N``.

Nothing in the method is specific to one class: Theorem 2 and Lemmas 1/3 are per subsystem,
and Theorem 3 (eq. ``comp con``) only needs ``kappa_i, rho_i, alpha1_i`` and the edges. So
every class runs Algorithm 1 (:func:`design_network`, in parallel shards, with the class's own
settings and seed stream), composing within the class over the class's own edges (a part of
every ``Xi_j`` sum, so a class that fails there fails the network too, and its binding
subsystems are collected again), and the network certificate is then composed once over all
``N`` subsystems and all edges (:func:`design_classes`). A homogeneous network is one class:
the two compositions coincide.

This module drives the plant-side work (data collection in worker processes); the designer
itself (:mod:`ddism_lab.design`) receives data, the dictionary, ``D_i`` and the bound only.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddism_lab.config import RunSettings
from ddism_lab.data import collect_trajectories
from ddism_lab.design.algorithm import (
    CollectionPlan,
    DesignBlock,
    collect_ahead,
    design_dataset,
    first_collection,
    run_algorithm1,
)
from ddism_lab.design.compose import NetworkCertificate, NetworkCLF, check_small_gain
from ddism_lab.design.status import Status
from ddism_lab.dictionary import Dictionary
from ddism_lab.metrics import auto_shard_size
from ddism_lab.network import Network
from ddism_lab.parallel import execute, plan_shards
from ddism_lab.plant import Plant, PlantSpec

__all__ = [
    "NetworkDesign",
    "design_classes",
    "design_network",
    "design_shard_task",
    "tune_kappa",
]


@dataclass
class NetworkDesign:
    """The designed network: one block per class (local indices) and the certificate.

    Attributes
    ----------
    network : Network
    blocks : list of DesignBlock
        ``blocks[k]`` holds class ``k``'s subsystems, ``index`` local to the class (the global
        index of row ``r`` is ``network.classes[k].members[blocks[k].index[r]]``).
    certificate : NetworkCertificate
        Theorem 3 over all ``N`` subsystems (global order).
    reports : list of list
        Algorithm 1's round reports, per class.
    lost_shards : list of dict
        Shards whose worker died (their subsystems carry ``worker_lost``).
    stage_s : dict of str -> float
        Seconds per stage summed over subsystems (and the compositions).
    wall_s : float
    tuning : dict or None
        The ``design.tune_kappa`` summary (one class only).
    """

    network: Network
    blocks: list[DesignBlock]
    certificate: NetworkCertificate
    reports: list[list]
    lost_shards: list[dict] = field(default_factory=list)
    stage_s: dict = field(default_factory=dict)
    wall_s: float = 0.0
    tuning: dict | None = None

    @property
    def block(self) -> DesignBlock:
        """The one block of a homogeneous network."""
        if len(self.blocks) != 1:
            raise AttributeError(
                f"design.block is defined for one class; this network has {len(self.blocks)}: "
                "use design.blocks[k]"
            )
        return self.blocks[0]

    def global_index(self, k: int) -> np.ndarray:
        """Global indices of the rows of ``blocks[k]``."""
        return self.network.classes[k].members[self.blocks[k].index]

    def global_scalar(self, key: str) -> np.ndarray:
        """A per-subsystem scalar (e.g. ``alpha1``) in global order, shape (N,)."""
        out = np.full(self.network.n_subsystems, np.nan)
        for k, b in enumerate(self.blocks):
            out[self.global_index(k)] = b.scalars[key]
        return out

    def ok(self) -> np.ndarray:
        """Certified and verified subsystems in global order, shape (N,)."""
        out = np.zeros(self.network.n_subsystems, bool)
        for k, b in enumerate(self.blocks):
            out[self.global_index(k)] = b.ok
        return out

    def clf(self) -> NetworkCLF:
        """The network CLF ``V = sum_i x_i' P_i x_i`` (one class)."""
        return NetworkCLF(self.block.P)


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
    if task["data"].source == "recorded":  # recorded data instead of collection
        from ddism_lab.recorded import design_recorded_shard

        return design_recorded_shard(task, plant, dictionary)
    t0 = time.perf_counter()
    record = {} if task["data"].export else None
    ds = collect_trajectories(
        plant,
        task["data"],
        task["index"],
        task["D"],
        task["D_norm"],
        seed=task["seed"],
        round_=task["round"],
        record=record,
    )
    if record is not None:  # data.export: this shard's records, in the recorded-data format
        from ddism_lab.recorded import export_shard

        export_shard(ds, record, task)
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
    del ds
    if task.get("ahead"):  # the next round of this shard's failed subsystems, at once

        def design_next(rows: np.ndarray, T: int, k: int, a: float) -> DesignBlock:
            sub = {key: task[key][rows] for key in ("index", "D", "D_norm", "kappa", "mu")}
            data_s = round_data(task["base_data"], T, k, a)
            return design_shard_task(
                {**task, **sub, "round": task["round"] + 1, "data": data_s, "k": k, "a": a}
            )

        collect_ahead(block, task["k"], task["a"], task["design"], design_next)
    return block


def round_data(base, T: int, k: int = 1, a: float = 1.0):
    """The data settings of an Algorithm-1 collection: ``T`` samples, plan ``(k, a)``."""
    data_s = dataclasses.replace(base, T=int(T))
    if not (k == 1 and a == 1.0):  # Algorithm 1's re-collection plan (experiments, excitation)
        data_s = CollectionPlan(int(k), float(a)).apply(data_s)
    return data_s


# ---------------------------------------------------------------- driver side
def design_network(
    network: Network,
    settings: RunSettings,
    *,
    kappa: np.ndarray | None = None,
    mu: np.ndarray | None = None,
    log_fn: Callable[[str], None] | None = None,
) -> tuple[DesignBlock, NetworkCertificate, list, dict]:
    """Algorithm 1 over a one-class network (or a class view), in parallel shards.

    Parameters
    ----------
    network : Network
        One class (:meth:`Network.class_view` of a network of several).
    settings : RunSettings
        The class's settings (data, design, parallel, seed).
    kappa, mu : ndarray, shape (S,), optional
        Per-subsystem ``kappa_i``, ``mu_i`` (default: the config's scalars for all).
    log_fn : callable, optional
        Receives one line per Algorithm-1 round.

    Returns
    -------
    block, certificate, reports, extra
        ``extra`` holds ``compose_s`` and ``lost_shards``.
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

    ahead = settings.parallel.collect_ahead and settings.data.source != "recorded"

    def collect_and_design(idx: np.ndarray, rnd: int, T: int, plan=None) -> DesignBlock:
        k, a = (1, 1.0) if plan is None else (plan.experiments, plan.excitation_scale)
        data_s = round_data(settings.data, T, k, a)
        # heavy subsystems (large dictionaries) get smaller shards, so that every worker has some
        jobs = settings.parallel.n_jobs
        size = settings.parallel.shard_size or auto_shard_size(idx.size, jobs, z)
        shards = plan_shards(idx, jobs, size)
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
                    "ahead": ahead,
                    "base_data": settings.data,
                    "k": k,
                    "a": a,
                }
            )
        results, failures = execute(
            design_shard_task, tasks, settings.parallel, desc=f"design round {rnd}"
        )
        blocks = []
        for k, res in enumerate(results):
            if res is not None:
                blocks.append(res)
                continue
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


def design_classes(
    network: Network,
    settings: RunSettings,
    *,
    tune_samples: int | None = None,
    log_fn: Callable[[str], None] | None = None,
) -> NetworkDesign:
    """Algorithm 1 per class (:func:`design_network`), then Theorem 3 over all ``N``.

    Parameters
    ----------
    network : Network
    settings : RunSettings
        The run's settings; a class with its own ``settings`` uses those.
    tune_samples : int, optional
        ``design.tune_kappa``: choose every ``kappa_i`` from ``tune_samples`` subsystems'
        ``alpha1(kappa)`` curve first (:func:`tune_kappa`; one class only).
    log_fn : callable, optional
        Receives one line per class and per Algorithm-1 round.

    Notes
    -----
    The work done in this process (the probe, the kappa search, ``parallel=sequential``
    shards) runs with one BLAS thread: its matrices are small stacks, and OpenBLAS's threads
    on shared cores made the batched SVDs of a 10-state shard 2.4x to 100x slower (measured
    under different loads); the worker processes have one thread each already.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _design_classes(network, settings, tune_samples=tune_samples, log_fn=log_fn)


def _design_classes(
    network: Network,
    settings: RunSettings,
    *,
    tune_samples: int | None = None,
    log_fn: Callable[[str], None] | None = None,
) -> NetworkDesign:
    if tune_samples is not None and network.n_classes > 1:
        raise ValueError("design.tune_kappa is not supported with classes (tune per class)")
    t0 = time.perf_counter()
    predicted, probe = None, None
    if _fallback_enabled(network, settings, tune_samples):
        probe, predicted = _predicted_fallback(network, settings, log_fn)
        if predicted is not None and predicted.certificate.certified:
            return predicted
    blocks, reports, lost = [], [], []
    stage: dict[str, float] = {}
    compose_s = 0.0
    tuning = None
    for k, c in enumerate(network.classes):
        view = network.class_view(k)
        s = c.settings or settings
        if network.n_classes > 1 and log_fn:
            log_fn(f"class {c.name}: {c.n_subsystems} subsystem(s), n={c.n_states}, m={c.n_inputs}")
        kappa = None
        if tune_samples is not None:
            kappa, tuning = tune_kappa(view, s, n_samples=tune_samples)
            if log_fn:
                log_fn(f"tuned kappa_i in [{kappa.min():.4g}, {kappa.max():.4g}]")
        block, _, rep, extra = design_network(view, s, kappa=kappa, log_fn=log_fn)
        blocks.append(block)
        reports.append(rep)
        lost += [{"class": c.name, **x} for x in extra["lost_shards"]]
        compose_s += extra["compose_s"]
        for key, v in block.timings.items():
            stage[key] = stage.get(key, 0.0) + float(v.sum())
    design = NetworkDesign(network, blocks, None, reports, lost, stage, 0.0, tuning)  # type: ignore[arg-type]
    t1 = time.perf_counter()
    g = design.global_scalar
    design.certificate = check_small_gain(
        network.interconnection, g("kappa"), g("rho"), g("alpha1"), g("alpha2"), design.ok()
    )
    stage["compose"] = compose_s + time.perf_counter() - t1
    design.wall_s = time.perf_counter() - t0
    if probe is not None and predicted is None:
        stage["kappa_probe"] = probe.wall_s
    if predicted is not None:  # the tuned kappa_i were tried first and did not certify
        design.tuning = predicted.tuning
        for key, v in predicted.stage_s.items():
            design.stage_s[key] = design.stage_s.get(key, 0.0) + v
    elif probe is not None and probe.untunable:  # predicted, and no kappa composes: said once
        design.tuning = {
            "fallback": {
                "kappa": float(settings.kappa),
                "reason": probe.message,
                "predicted": True,
                "certified": False,
                "untunable": probe.untunable,
            }
        }
    elif _kappa_fallback_applies(design, settings, tune_samples):
        design = _redesign_with_tuned_kappa(design, settings, probe, log_fn)
    return design


def _predicted_fallback(
    network: Network, settings: RunSettings, log_fn: Callable[[str], None] | None
) -> tuple[SmallGainProbe, NetworkDesign | None]:
    """``design.kappa_fallback`` before the design: :func:`probe_small_gain` predicts Theorem 3
    at the configured ``kappa``; where it fails, the network is designed with tuned ``kappa_i``
    at once (None where the prediction holds, or the tuning is impossible)."""
    s = network.classes[0].settings or settings
    probe = probe_small_gain(network.class_view(0), s, int(s.tune_samples))
    if not probe.fails:
        return probe, None
    if log_fn:
        log_fn(
            f"Theorem 3 at kappa={s.kappa:g}: {probe.message}; designing with kappa_i tuned "
            "from alpha1(kappa) (design.kappa_fallback=false keeps the configured kappa)"
        )
    design = _design_tuned(network, s, probe, log_fn)
    if design is None:
        return probe, None
    info = {
        "kappa": float(s.kappa),
        "reason": probe.message,
        "predicted": True,
        "certified": bool(design.certificate.certified),
    }
    design.tuning = {**(design.tuning or {}), "fallback": info}
    if not design.certificate.certified and log_fn:
        log_fn(
            f"tuned kappa_i do not certify the network ({design.certificate.message}); "
            f"designing with kappa={s.kappa:g}"
        )
    return probe, design


def _kappa_fallback_applies(
    design: NetworkDesign, settings: RunSettings, tune_samples: int | None
) -> bool:
    """``design.kappa_fallback``: every subsystem certified, Theorem 3 not (one class)."""
    return (
        _fallback_enabled(design.network, settings, tune_samples)
        and not design.certificate.certified
        and bool(design.ok().all())
    )


def _fallback_enabled(network: Network, settings: RunSettings, tune_samples: int | None) -> bool:
    return (
        settings.kappa_fallback
        and tune_samples is None
        and network.n_classes == 1
        and settings.data.source != "recorded"
    )


@dataclass
class SmallGainProbe:
    """Theorem 3 at the configured ``kappa``, predicted from a few subsystems before the design.

    Attributes
    ----------
    index : ndarray
        The sampled subsystems (the tuner's samples and the one with the largest inflow).
    alpha1 : ndarray
        Their Theorem-2 ``alpha1`` at the configured ``kappa`` (NaN where infeasible).
    Xi : ndarray
        Their eq. ``comp con`` terms ``-kappa + inflow_j / alpha1_j``.
    fails : bool
        Every sample is feasible and some ``Xi_j >= 0``: the network's composition would fail.
    message : str
        Why it fails (empty when it does not).
    inflow : ndarray, shape (N,)
        ``sum_{i receives x_j} rho_i`` of every subsystem (eq. ``comp con``).
    sampler : callable
        ``alpha1(kappa, rows)`` on those data (:func:`ddism_lab.design.tuning.alpha1_sampler`).
    wall_s : float
        Seconds the probe took.
    untunable : str
        Why no tuned ``kappa_i`` can compose the network (set by the search).
    """

    index: np.ndarray
    alpha1: np.ndarray
    Xi: np.ndarray
    fails: bool
    message: str
    inflow: np.ndarray
    sampler: Any = None
    wall_s: float = 0.0
    untunable: str = ""


def probe_small_gain(network: Network, settings: RunSettings, n_samples: int) -> SmallGainProbe:
    """Solve Theorem 2 for ``n_samples`` subsystems (plus the largest inflow) at ``kappa``.

    With exact data the SDP's optimum does not depend on the data, so the samples' ``Xi_j``
    are the design's: where one is ``>= 0`` the full design at this ``kappa`` would certify
    every subsystem and still fail Theorem 3, and ``design.kappa_fallback`` tunes ``kappa_i``
    first instead of after a wasted design. The data come from the tuner's own seed stream
    (round 10**6) and are reused by its search.
    """
    from ddism_lab.design.tuning import alpha1_sampler

    t0 = time.perf_counter()
    N = network.n_subsystems
    rho = network.D_norm() ** 2 / settings.mu
    inflow = network.interconnection.out_sum(rho)
    idx = np.linspace(0, N - 1, min(n_samples, N)).astype(np.int64)
    idx = np.unique(np.append(idx, int(np.argmax(inflow))))
    ds = _tuning_dataset(network, settings, idx)
    sampler = alpha1_sampler(ds, network.dictionary, settings.design.iss, mu=settings.mu)
    a1 = sampler(settings.kappa, np.arange(idx.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        Xi = -settings.kappa + inflow[idx] / a1
    fails = bool(np.isfinite(a1).all() and (a1 > 0).all() and (Xi >= 0).any())
    msg = ""
    if fails:
        j = int(np.argmax(Xi))
        msg = (
            f"predicted from {idx.size} subsystems' data: Xi_{int(idx[j])} = {Xi[j]:.4g} >= 0 "
            f"(alpha1 = {a1[j]:.4g}, inflow = {inflow[idx[j]]:.4g}); the small-gain condition "
            "would fail"
        )
    return SmallGainProbe(idx, a1, Xi, fails, msg, inflow, sampler, time.perf_counter() - t0)


def _redesign_with_tuned_kappa(
    first: NetworkDesign,
    settings: RunSettings,
    probe: SmallGainProbe | None,
    log_fn: Callable[[str], None] | None,
) -> NetworkDesign:
    """Design again with every ``kappa_i`` chosen from the ``alpha1(kappa)`` curve.

    Every subsystem holds its own certificate (Theorem 2) but the small-gain condition of
    Theorem 3 fails at the configured ``kappa``: collecting more data cannot change that when
    the data are exact (the SDP's optimum is data-independent), while a smaller decay rate
    ``kappa_i`` buys a larger ``alpha1_i`` (eq. thm3). This is ``design.tune_kappa`` (with the
    curve searched, :func:`ddism_lab.design.tuning.alpha1_search`), taken only when needed; the
    first attempt stays in ``tuning["fallback"]``. The result is kept only when it certifies
    the network, else the first attempt is returned (its failure reported).
    """
    msg = first.certificate.message
    if log_fn:
        log_fn(
            f"every subsystem certified but Theorem 3 fails at kappa={settings.kappa:g} ({msg}); "
            "designing again with kappa_i tuned from alpha1(kappa) (design.kappa_fallback=false "
            "keeps the configured kappa)"
        )
    counted = probe is not None  # its time is in the first attempt's
    if probe is None:
        probe = probe_small_gain(first.network, settings, int(settings.tune_samples))
    second = _design_tuned(first.network, settings, probe, log_fn)
    if second is None:
        return first
    if counted:
        second.stage_s.pop("kappa_probe", None)
        second.wall_s -= probe.wall_s
    info = {
        "kappa": float(settings.kappa),
        "reason": msg,
        "predicted": False,
        "certified": bool(second.certificate.certified),
        "first_wall_s": float(first.wall_s),
    }
    for key, v in first.stage_s.items():  # the time of both attempts counts
        second.stage_s[key] = second.stage_s.get(key, 0.0) + v
    second.wall_s += first.wall_s
    if not second.certificate.certified:
        if log_fn:
            log_fn(
                f"tuned kappa_i do not certify the network either ({second.certificate.message})"
            )
        first.tuning = {**(second.tuning or {}), "fallback": info}
        first.stage_s, first.wall_s = second.stage_s, second.wall_s
        return first
    second.tuning = {**(second.tuning or {}), "fallback": info}
    return second


def _design_tuned(
    network: Network,
    settings: RunSettings,
    probe: SmallGainProbe,
    log_fn: Callable[[str], None] | None,
) -> NetworkDesign | None:
    """The network designed with ``kappa_i`` searched on the probe's samples (None: no kappa
    on the grid is feasible for them or composes them; ``probe.untunable`` says which)."""
    view = network.class_view(0)
    try:
        kappa, tuning = _searched_kappa(probe)
    except ValueError as exc:
        probe.untunable = str(exc)
        if log_fn:
            log_fn(f"kappa_i cannot be tuned ({exc}); keeping kappa={settings.kappa:g}")
        return None
    if log_fn:
        log_fn(f"tuned kappa_i in [{kappa.min():.4g}, {kappa.max():.4g}]")
    t0 = time.perf_counter()
    block, _, rep, extra = design_network(view, settings, kappa=kappa, log_fn=log_fn)
    lost = [{"class": network.classes[0].name, **x} for x in extra["lost_shards"]]
    stage = {k: float(v.sum()) for k, v in block.timings.items()}
    design = NetworkDesign(network, [block], None, [rep], lost, stage, 0.0, tuning)  # type: ignore[arg-type]
    t1 = time.perf_counter()
    g = design.global_scalar
    design.certificate = check_small_gain(
        network.interconnection, g("kappa"), g("rho"), g("alpha1"), g("alpha2"), design.ok()
    )
    design.stage_s["compose"] = extra["compose_s"] + time.perf_counter() - t1
    design.stage_s["kappa_probe"] = probe.wall_s
    design.stage_s["kappa_search"] = tuning["search_s"]
    design.wall_s = time.perf_counter() - t0 + probe.wall_s + tuning["search_s"]
    return design


def _searched_kappa(probe: SmallGainProbe):
    """``kappa_i`` from :func:`ddism_lab.design.tuning.alpha1_search` on the probe's data."""
    from ddism_lab.design.tuning import alpha1_search, choose_kappa

    t0 = time.perf_counter()
    inflow = probe.inflow
    a1 = np.where(np.isfinite(probe.alpha1), probe.alpha1, np.inf)
    # the samples agree to 4 digits at the configured kappa (exact data: the SDP's optimum does
    # not depend on the data, they differ by the solver's tolerance): one curve, the lead's
    same = bool(np.isfinite(a1).all() and np.ptp(a1) <= 1e-4 * np.max(np.abs(a1)))
    curve = alpha1_search(
        probe.sampler, probe.index.size, inflow, lead=int(np.argmin(a1)), confirm=not same
    )
    kappa = choose_kappa(curve, inflow, mu=1.0)
    solved = np.isfinite(curve.alpha1)
    a1k = np.interp(kappa, curve.kappa[solved], curve.alpha1[solved])  # kappa on the grid
    margin = float(np.min(kappa - inflow / a1k))
    if margin <= 0:  # eq. comp con fails at every kappa the samples allow: tuning cannot help
        raise ValueError(
            f"no kappa on the grid composes the samples: the best small-gain margin is "
            f"{margin:.3g} < 0 (weaker coupling, i.e. smaller rho_i = ||D_i||^2 / mu_i, is needed)"
        )
    return kappa, {
        "curve": {"kappa": curve.kappa[solved].tolist(), "alpha1": curve.alpha1[solved].tolist()},
        "kappa_min": float(kappa.min()),
        "kappa_max": float(kappa.max()),
        "search_s": time.perf_counter() - t0,
        "samples_agree": same,
    }


def _tuning_dataset(network: Network, settings: RunSettings, idx: np.ndarray):
    """The tuner's data for subsystems ``idx`` (its own seed stream, round 10**6)."""
    if settings.data.source == "recorded":
        from ddism_lab.recorded import recorded_dataset

        return recorded_dataset(settings, network, idx)
    D, Dn = network.coupling_for(idx)
    data_s = round_data(settings.data, *first_collection(settings.data.T, settings.design))
    plant = Plant(network.plant)
    return collect_trajectories(plant, data_s, idx, D, Dn, seed=settings.seed, round_=10**6)


def tune_kappa(network: Network, settings: RunSettings, *, n_samples: int = 8):
    """Per-subsystem ``kappa_i`` maximising the small-gain margin (see ``design.tuning``).

    ``alpha1(kappa)`` is sampled from the SDPs of ``n_samples`` subsystems' data (collected
    with a separate seed stream, round 10**6) on the whole grid, then every ``kappa_j`` is
    chosen from its inflow.
    """
    from ddism_lab.design.tuning import alpha1_curve, choose_kappa

    N = network.n_subsystems
    idx = np.unique(np.linspace(0, N - 1, min(n_samples, N)).astype(np.int64))
    ds = _tuning_dataset(network, settings, idx)
    curve = alpha1_curve(ds, network.dictionary, settings.design.iss, mu=settings.mu)
    rho = network.D_norm() ** 2 / settings.mu
    inflow = network.interconnection.out_sum(rho)
    kappa = choose_kappa(curve, inflow, mu=1.0)
    return kappa, {
        "curve": curve.to_dict(),
        "kappa_min": float(kappa.min()),
        "kappa_max": float(kappa.max()),
    }
