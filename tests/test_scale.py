"""Sharded execution: reproducibility across n_jobs / shard sizes / backends, failures, memory."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from conftest import compose

from ddism_lab.config import validate_config
from ddism_lab.design.status import Status
from ddism_lab.network import build_network
from ddism_lab.parallel import ShardFailure, execute, plan_shards
from ddism_lab.pipeline import design_network


def _settings(*overrides):
    return validate_config(
        compose(["experiment=paper_ring", "parallel.progress=false", *overrides])
    )


def _design(N=300, topology="ring", **par):
    s = _settings(f"topology={topology}", f"topology.n_subsystems={N}")
    s = dataclasses.replace(s, parallel=dataclasses.replace(s.parallel, **par))
    net = build_network(s.plant, s.dictionary, s.topology)
    block, cert, reports, extra = design_network(net, s)
    return block, cert


FIELDS = ("status", "verified", "P", "K", "F", "B_hat", "C", "round", "T")


def _same(a, b):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    for k in ("alpha1", "alpha2", "rho", "Theta", "lmi_max_eig", "res_thm1"):
        np.testing.assert_array_equal(a.scalars[k], b.scalars[k], err_msg=k)


def test_identical_whatever_n_jobs_shard_size_backend():
    ref, cert = _design(backend="sequential", n_jobs=1, shard_size=None)
    assert ref.ok.all() and cert.certified
    for par in (
        {"backend": "loky", "n_jobs": 2, "shard_size": None},
        {"backend": "loky", "n_jobs": 2, "shard_size": 37},
        {"backend": "loky", "n_jobs": 1, "shard_size": 128},
        {"backend": "threading", "n_jobs": 2, "shard_size": 64},
    ):
        blk, c = _design(**par)
        _same(ref, blk)
        assert c.kappa == cert.kappa


def test_identical_whatever_shard_size_with_uneven_degrees():
    """Subsystems of different in-degree share a shard (D_i zero-padded to the widest)."""
    ref, _ = _design(N=150, topology="erdos_renyi", backend="sequential", n_jobs=1)
    blk, _ = _design(N=150, topology="erdos_renyi", backend="sequential", shard_size=37)
    _same(ref, blk)
    np.testing.assert_array_equal(ref.B_hat, blk.B_hat)


def test_collect_ahead_gives_the_rounds_and_numbers_of_the_driver(monkeypatch):
    """Workers that design the next round of their precision-limited subsystems at once."""
    import ddism_lab.network_design as nd

    sent: list[int] = []
    real = nd.execute

    def counting(func, tasks, settings, desc=""):
        sent.append(sum(len(t["index"]) for t in tasks))
        return real(func, tasks, settings, desc=desc)

    monkeypatch.setattr(nd, "execute", counting)

    def run(ahead, **par):
        s = _settings("topology.n_subsystems=300", f"parallel.collect_ahead={ahead}")
        s = dataclasses.replace(s, parallel=dataclasses.replace(s.parallel, **par))
        net = build_network(s.plant, s.dictionary, s.topology)
        return design_network(net, s)

    ref, cert, reports, _ = run("false", backend="sequential", n_jobs=1)
    assert len(reports) >= 2 and reports[0].failures.get("precision_limited", 0) > 0
    assert sum(sent) == sum(r.n_attempted for r in reports)  # the driver sent every round
    for par in ({"backend": "sequential", "n_jobs": 1}, {"backend": "loky", "shard_size": 64}):
        sent.clear()
        blk, c, rep, _ = run("true", **par)
        assert sent == [300]  # every later round was designed ahead by the workers
        _same(ref, blk)
        assert c.certified == cert.certified and c.kappa == cert.kappa
        assert [r.n_attempted for r in rep] == [r.n_attempted for r in reports]
        assert [r.failures for r in rep] == [r.failures for r in reports]
        assert [r.plan for r in rep] == [r.plan for r in reports]
        np.testing.assert_array_equal(blk.scalars["mismatch_pred"], ref.scalars["mismatch_pred"])


def test_identical_on_a_local_dask_cluster():
    pytest.importorskip("distributed")
    ref, _ = _design(N=120, backend="sequential", n_jobs=1)
    blk, _ = _design(N=120, backend="dask", n_jobs=-1, shard_size=40)
    _same(ref, blk)


def test_infeasible_subsystem_inside_a_large_network():
    # ism.region=0: no precision screen, so subsystem 1234 is the only one sent back
    s = _settings("topology.n_subsystems=3000", "design.max_rounds=3", "ism.region=0")
    net = build_network(s.plant, s.dictionary, s.topology)
    kappa = np.full(3000, s.kappa)
    kappa[1234] = 1e9  # cond(Phi) <= cond_cap cannot hold
    block, cert, reports, _ = design_network(net, s, kappa=kappa)
    bad = np.flatnonzero(~block.ok)
    assert bad.tolist() == [1234]
    assert block.status[1234] in (int(Status.SDP_INFEASIBLE), int(Status.SDP_FAILED))
    assert "kappa" in block.messages[1234] or "solver" in block.messages[1234]
    assert not cert.certified and "1 subsystem(s)" in cert.message
    # only the failed subsystems are collected again
    assert reports[0].n_attempted == 3000 and reports[-1].n_attempted < 300


def _die_on_shard_two(task):
    if task["k"] == 2:
        os._exit(3)  # simulate a worker killed mid-run
    return task["k"] * 10


def test_killed_worker_keeps_finished_shards():
    s = _settings()
    par = dataclasses.replace(s.parallel, n_jobs=2, backend="loky")
    tasks = [{"k": k, "index": np.arange(k * 10, k * 10 + 10)} for k in range(6)]
    results, failures = execute(_die_on_shard_two, tasks, par)
    lost = {f.shard for f in failures}
    assert 2 in lost
    assert all(results[k] == k * 10 for k in range(6) if k not in lost)
    assert all(results[k] is None for k in lost)
    f2 = next(f for f in failures if f.shard == 2)
    assert f2.indices.tolist() == list(range(20, 30)) and f2.error


def test_lost_shard_reported_per_subsystem(monkeypatch):
    """The pipeline turns a lost shard into a WORKER_LOST status naming the shard."""
    import ddism_lab.network_design as pl

    real = pl.execute

    def flaky(func, tasks, settings, desc=""):
        results, failures = real(func, tasks, settings, desc=desc)
        results[1] = None
        failures.append(ShardFailure(1, tasks[1]["index"], "TerminatedWorkerError()"))
        return results, failures

    monkeypatch.setattr(pl, "execute", flaky)
    s = _settings(
        "topology.n_subsystems=90",
        "parallel=sequential",
        "parallel.shard_size=30",
        "design.max_rounds=1",
        "ism.region=0",
    )
    net = build_network(s.plant, s.dictionary, s.topology)
    block, cert, _, extra = pl.design_network(net, s)
    lost = block.status == int(Status.WORKER_LOST)
    assert np.flatnonzero(lost).tolist() == list(range(30, 60))
    assert "shard 1 (subsystems 30..59) lost" in block.messages[30]
    assert block.ok[:30].all() and block.ok[60:].all()
    assert extra["lost_shards"][0]["first"] == 30


def test_memory_per_subsystem_does_not_grow_with_N():
    small, _ = _design(N=100, backend="sequential", n_jobs=1)
    large, _ = _design(N=1000, backend="sequential", n_jobs=1)
    assert small.nbytes() / 100 == pytest.approx(large.nbytes() / 1000, rel=0.01)
    # the all-to-all coupling is a structured operator: the designer gets one aggregated block
    s = _settings("topology=fully_connected", "topology.n_subsystems=5000", "topology.weight=5e-4")
    net = build_network(s.plant, s.dictionary, s.topology)
    D, Dn = net.coupling_for(np.arange(10))
    assert D.shape == (10, 2, 2)
    np.testing.assert_allclose(Dn, np.sqrt(4999) * 5e-4)
    assert net.interconnection.nbytes() < 1000


def test_shard_planning():
    sh = plan_shards(np.arange(1000), n_jobs=2, shard_size=None)
    assert np.concatenate(sh).tolist() == list(range(1000))
    assert len(sh) >= 2
    assert [len(x) for x in plan_shards(np.arange(10), 1, 4)] == [4, 4, 2]
