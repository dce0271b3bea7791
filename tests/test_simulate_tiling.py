"""The time-tiled Euler kernel: the same numbers as one step at a time, on every topology.

The kernel advances several steps over a block of rows (with ghost copies of the rows the block
reads) before the next block; the states, the streamed records and the metrics must be bitwise
those of stepping every subsystem one step at a time. Small blocks (one chunk) make the plans
cross many block boundaries at these sizes.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import ddism_lab.simulate.tiling as tiling
from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.dictionary import Dictionary
from ddism_lab.network import Network
from ddism_lab.plant import PlantSpec
from ddism_lab.simulate import simulate
from ddism_lab.simulate.tiling import plan_tiling
from ddism_lab.topology import binary_tree, fully_connected, grid, line, ring, star

N = 1100  # five chunks of 256 rows, the last one partial


def _paper_like(topology) -> tuple[Network, DesignBlock]:
    """The paper's plant and dictionary with a synthetic stabilising controller."""
    N = topology.n_subsystems
    spec = PlantSpec(
        f=("x1 + x2", "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2)"),
        B=((0.0,), (1.0,)),
        gamma=("20*sin(100*t)",),
        gamma_bound=20.0,
        name="paper_like",
    )
    terms = ["x1**2", "x1*x2", "x2**2", "sin(x1*x2)", "cos(x1*x2)", "log(1 + x1**2)",
             "log(1 + x2**2)"]  # fmt: skip
    d = Dictionary(2, terms)
    z = d.n_features
    rng = np.random.default_rng(3)
    block = DesignBlock.empty(np.arange(N), 2, 1, z)
    K = np.zeros(z)
    K[:2] = [-12.0, -6.0]
    K[2 + np.array([0, 1, 4, 6])] = -1.0
    block.K[:] = K + 0.01 * rng.standard_normal((N, 1, z))
    A = np.zeros((2, z))
    A[0, :2] = 1.0
    block.F[:] = A + np.array([[0.0], [1.0]]) @ block.K[:, :, :].reshape(N, 1, z)
    block.C[:] = [[1.0, 1.0]]
    block.B_hat[:] = [[0.0], [1.0]]
    block.P[:] = np.eye(2)
    block.scalars["Theta"][:] = 20.5
    return Network(spec, d, topology, np.array([[0.0, 1.0], [1.0, 0.0]])), block


def _run(net, block, **kw) -> tuple[dict, dict]:
    chunks = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = simulate(net, block, threads=1, callbacks=[chunks.append], **kw)
    skip = ("wall_s", "compile_s", "subsystem_steps_per_s")
    metrics = {k: v for k, v in r.metrics.items() if k not in skip}
    arrays = {"x_final": r.x_final, "zeta_final": r.zeta_final}
    for key in ("step", "x", "sigma", "u"):
        arrays[key] = np.concatenate([getattr(c, key) for c in chunks])
    for key in chunks[0].aggregates:
        arrays[key] = np.concatenate([c.aggregates[key] for c in chunks])
    return metrics, arrays


def _same(a: tuple[dict, dict], b: tuple[dict, dict]) -> None:
    assert a[0].keys() == b[0].keys()
    for k in a[0]:
        va, vb = a[0][k], b[0][k]
        if isinstance(va, float) and np.isnan(va):
            assert isinstance(vb, float) and np.isnan(vb), k
        else:
            assert va == vb, k
    for k in a[1]:
        assert np.array_equal(a[1][k], b[1][k], equal_nan=True), k


# strong coupling and a coarse step, so that a wrong ghost value reaches the own rows within
# a tile above the rounding (a weak coupling damps it by w dt per edge)
W = 200.0
TOPOLOGIES = {
    "ring": lambda: ring(N, W),
    "line": lambda: line(N, W),
    "binary_tree": lambda: binary_tree(N, W),
    "grid": lambda: grid(25, 44, W, periodic=True),
    "star": lambda: star(N, W / 10),
}

CASES = {
    # a wide boundary layer: u moves with every bit of sigma (zeta), not only with its sign
    "smooth_ism": {"boundary_layer": 5.0},
    "ism": {},
    "held_input": {"control_period": 3e-4, "decimate": 7, "block_steps": 33},
    "random": {"perturbation": {"kind": "random", "hold": 5e-4}, "block_steps": 77},
    "sine_iss": {"perturbation": {"kind": "sine"}, "controller": "iss_only", "scenario": "s"},
    "boundary_layer": {"boundary_layer": 1e-3, "representatives": [0, 1, N - 1, 600]},
}


@pytest.mark.parametrize("steps", [2, 8])
@pytest.mark.parametrize("topo", list(TOPOLOGIES))
@pytest.mark.parametrize("case", list(CASES))
def test_tiled_kernel_gives_the_one_step_numbers(monkeypatch, topo, case, steps):
    if topo != "ring" and case not in ("smooth_ism", "random"):
        pytest.skip("the settings paths are topology-independent")
    net, block = _paper_like(TOPOLOGIES[topo]())
    kw = {"scenario": "ism", "x0": 1.0, "horizon": 0.05, "dt": 1e-3, **CASES[case]}
    if "control_period" in kw:
        kw["control_period"] = 3e-3
    if "perturbation" in kw and "hold" in kw["perturbation"]:
        kw["perturbation"] = {**kw["perturbation"], "hold": 5e-3}
    monkeypatch.setattr(tiling, "CACHE_BYTES", 1)  # one chunk per block
    monkeypatch.setattr(tiling, "STEPS", steps)
    tiled = _run(net, block, **kw)
    monkeypatch.setattr(tiling, "STEPS", 1)
    _same(tiled, _run(net, block, **kw))


def _plan(topology, steps: int = 8):
    ic = topology
    return plan_tiling(
        np.asarray(ic.indptr), np.asarray(ic.indices), np.asarray(ic.weights, float),
        ic.n_subsystems, chunk=256, row_bytes=4096, steps=steps,
    )  # fmt: skip


def test_plans_tile_sparse_graphs_and_fall_back_for_hubs():
    plan = _plan(ring(4096, 0.01))
    assert plan.steps == 8 and len(plan.bseg) - 1 == 16
    # every ghost row copies a row outside its block, within 8 in-edges of it
    assert 0 < plan.ghost.size <= 16 * 16
    # the real rows keep their in-degree and their senders' order (only the copies differ)
    ptr = np.asarray(ring(4096, 0.01).indptr)
    assert np.array_equal(plan.indptr[: ptr.size], ptr)
    # a hub that reads every row and is read by every row: all rows within two in-edges
    n = 4096
    indices = np.concatenate([np.arange(1, n), np.zeros(n - 1, np.int64)])
    indptr = np.concatenate([[0], np.arange(n - 1, 2 * n - 1)])
    hub = plan_tiling(indptr, indices, np.ones(indices.size), n, chunk=256, row_bytes=4096)
    assert hub.steps == 1 and hub.ghost.size == 0 and len(hub.bseg) == 2
    assert np.array_equal(hub.seg[:, 2], np.arange(16))  # the chunks in order, one block


def test_all_to_all_and_small_networks_run_one_step_at_a_time(monkeypatch):
    calls = []
    real = tiling.plan_tiling
    monkeypatch.setattr(
        "ddism_lab.simulate.loop.plan_tiling", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    for topo in (fully_connected(N, 0.001), ring(200, 0.01)):
        _run(*_paper_like(topo), scenario="ism", x0=1.0, horizon=0.002)
    assert not calls
    _run(*_paper_like(ring(N, 0.01)), scenario="ism", x0=1.0, horizon=0.002)
    assert calls


def test_inline_log_of_the_kernel_is_libms_log_bit_for_bit():
    """The generated kernel's ``_fast_log`` (glibc's algorithm, operation for operation) against
    ``math.log`` over the ranges the dictionaries reach (``1 + x^2`` from ``x`` near 0 to
    ``5e5``), random positive bit patterns and the special values."""
    import math

    from numba import njit

    from ddism_lab.simulate import _load_kernel_module

    net, _ = _paper_like(ring(8, 0.01))
    from ddism_lab.simulate.codegen import _KernelSpec

    mod = _load_kernel_module(_KernelSpec.build(net.plant, net.dictionary, net.pattern))
    fast = mod._fast_log

    @njit
    def both(xs, a, b):
        for i in range(xs.size):
            a[i] = fast(xs[i])
            b[i] = math.log(xs[i])

    rng = np.random.default_rng(5)
    M = 400_000
    xs = np.concatenate([
        1.0 + rng.uniform(0.0, 0.07, M),  # the polynomial near 1
        1.0 + rng.uniform(-1.0, 1.0, M) ** 2,
        1.0 + (5e5 * rng.uniform(-1.0, 1.0, M)) ** 2,
        np.exp(rng.uniform(-700.0, 700.0, M)),
        rng.integers(0, 2**63 - 1, M, dtype=np.int64).view(np.float64),  # any sign-free bits
        [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, 2.2250738585072014e-308,
         1.7976931348623157e308, 0.9375, 1.064453125, np.nextafter(1.064453125, 0.0)],
    ])  # fmt: skip
    a, b = np.empty_like(xs), np.empty_like(xs)
    both(xs, a, b)
    same = (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))
    assert same.all(), xs[~same][:5]
