"""Benchmark of the closed-loop simulator (``ddism_lab.simulate``) beside a numpy baseline.

Designs the paper's ring (N=2000), fully connected (N=1000) and binary tree (N=4095) networks,
then times 5 s of simulation at dt=1e-4 with the fused numba kernel (1 and 2 threads), the
plain per-step numpy engine on a shorter horizon (its rate is per subsystem-step, so it
extrapolates), a plant/dictionary given only as config strings, and a ring of N=100,000
subsystems for 1 s (the ring's designed controllers tiled over the larger ring) with its
peak memory, and a heterogeneous ring of N=2000 (``experiment=mixed_ring``: half the paper's
2-state subsystem, half a 3-state 2-input class, designed per class) beside the homogeneous
paper ring, both in the same fused kernel and the same run. Run from the repository root::

    python experiments/bench_simulate.py            # full (a few minutes)
    python experiments/bench_simulate.py --quick    # 1 s horizons, N=20,000 large ring
    python experiments/bench_simulate.py --hetero   # only heterogeneous vs homogeneous (~1 min)
    python experiments/bench_simulate.py --limit    # only the kernel vs a plain fused loop
    python experiments/bench_simulate.py --limit --limit-size 100000   # the same at N=10^5
"""

from __future__ import annotations

import argparse
import resource
import time
import warnings
from pathlib import Path

import numpy as np

from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.dictionary import Dictionary
from ddism_lab.network import Network
from ddism_lab.plant import PlantSpec
from ddism_lab.simulate import simulate
from ddism_lab.topology import ring

CONF = "conf"


def design(experiment: str):
    """Design a paper network through the pipeline (sim disabled)."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from ddism_lab.pipeline import run

    with initialize_config_dir(config_dir=str(Path(CONF).resolve()), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[f"experiment={experiment}", "parallel.progress=false", "sim=none"],
        )
    t0 = time.perf_counter()
    res = run(cfg)
    print(
        f"designed {experiment}: N={res.network.n_subsystems} in {time.perf_counter() - t0:.1f} s"
    )
    return res


def tiled(res, N: int) -> tuple[Network, DesignBlock]:
    """A ring of N subsystems carrying the designed controllers of ``res`` (tiled)."""
    net0, b0 = res.network, res.block
    net = Network(net0.plant, net0.dictionary, ring(N, 0.01), net0.pattern)
    reps = -(-N // len(b0))
    n, m, z = net.n_states, net.plant.n_inputs, net.dictionary.n_features
    block = DesignBlock.empty(np.arange(N), n, m, z)
    for name in ("K", "F", "C", "P", "B_hat"):
        getattr(block, name)[:] = np.tile(getattr(b0, name), (reps, 1, 1))[:N]
    block.scalars["Theta"][:] = np.tile(b0.scalars["Theta"], reps)[:N]
    return net, block


def custom_network(N: int) -> tuple[Network, DesignBlock]:
    """A plant and dictionary given only as strings (n=2, m=1), with a synthetic controller
    cancelling the nonlinear terms (so the run stays bounded)."""
    spec = PlantSpec(
        f=("x2", "-2*x1 + x1**3 - sin(x2) + 0.5*exp(-x1**2) + tanh(x1*x2)"),
        B=((0.0,), (1.0,)),
        gamma=("5*sin(60*t) + 2*cos(37*t)",),
        gamma_bound=7.0,
        name="custom",
    )
    terms = ["x1**2", "x1**3", "x1*x2", "sin(x2)", "exp(-x1**2)", "tanh(x1*x2)", "x2**3"]
    d = Dictionary(2, terms)
    A = np.zeros((2, d.n_features))
    A[0, 1] = 1.0
    A[1, 0] = -2.0
    A[1, [d.index("x1**3"), d.index("sin(x2)"), d.index("exp(-x1**2)")]] = [1.0, -1.0, 0.5]
    A[1, d.index("tanh(x1*x2)")] = 1.0
    K = -A[1].copy()
    K[:2] += [-20.0, -8.0]
    block = DesignBlock.empty(np.arange(N), 2, 1, d.n_features)
    block.K[:] = K
    block.F[:] = A + np.array([[0.0], [1.0]]) @ K[None]
    block.C[:] = [[1.0, 1.0]]
    block.B_hat[:] = [[0.0], [1.0]]
    block.P[:] = np.eye(2)
    block.scalars["Theta"][:] = 7.05
    return Network(spec, d, ring(N, 0.01), np.array([[0.0, 1.0], [1.0, 0.0]])), block


def design_mixed_ring(N: int):
    """The heterogeneous ring of ``conf/experiment/mixed_ring.yaml`` with N subsystems."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from ddism_lab.network_config import network_from_config, root_settings
    from ddism_lab.network_design import design_classes
    from ddism_lab.util import to_plain

    with initialize_config_dir(config_dir=str(Path(CONF).resolve()), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=["experiment=mixed_ring", f"topology.n_subsystems={N}",
                       "parallel.progress=false"],
        )  # fmt: skip
    t0 = time.perf_counter()
    plain = to_plain(cfg)
    settings = root_settings(plain)
    network = network_from_config(plain, settings)
    d = design_classes(network, settings)
    assert d.certificate.certified, d.certificate.message
    print(f"designed mixed_ring: N={N} in {time.perf_counter() - t0:.1f} s")
    return network, d.blocks


def hetero_vs_homogeneous(ring_res, rows: list, horizon: float) -> None:
    """Rates per subsystem-step of the heterogeneous ring and the paper ring, same run."""
    mixed, blocks = design_mixed_ring(ring_res.network.n_subsystems)
    print(f"\nheterogeneous vs homogeneous ring (N=2000, ISM, {horizon} s, Euler, 1 thread):")
    rates = {}
    for _ in range(2):  # alternate, so both see the same machine load
        a = run_case("paper ring (1 class)", ring_res.network, ring_res.block,
                     horizon=horizon, rows=rows)  # fmt: skip
        b = run_case("mixed ring (2 classes: n=2/m=1, n=3/m=2)", mixed, blocks,
                     horizon=horizon, rows=rows)  # fmt: skip
        rates.setdefault("homogeneous", []).append(a.metrics["subsystem_steps_per_s"])
        rates.setdefault("heterogeneous", []).append(b.metrics["subsystem_steps_per_s"])
    hom, het = max(rates["homogeneous"]), max(rates["heterogeneous"])
    print(f"  best of 2: homogeneous {hom:.3g}, heterogeneous {het:.3g} subsystem-steps/s: "
          f"the heterogeneous ring runs at {het / hom:.2f} of the homogeneous rate "
          f"(goal >= 0.5)")  # fmt: skip


def plain_loop_source(net) -> str:
    """A plain fused numba loop over the same closed loop (ISM, Euler, h = dt, the plant's
    x-free perturbation, CSR coupling; the kernel's inline sin, cos and log): no recording,
    reductions, branches or checks, one step at a time. What one core can do with these
    dynamics step by step, the limit the kernel is measured against."""
    from ddism_lab.simulate.codegen import _ClassSpec
    from ddism_lab.simulate.fastlog import fast_log_calls
    from ddism_lab.simulate.straightline import _FAST_TRIG_SOURCE, _cse, _lin

    sp = _ClassSpec.build(net.plant, net.dictionary, net.pattern)
    n, m, z = sp.n, sp.m, sp.z
    L = ["import math", "import numpy as np", "from numba import njit", _FAST_TRIG_SOURCE,
         "from ddism_lab.simulate.fastlog_llvm import _fast_log"]  # fmt: skip
    L += ["@njit(error_model='numpy')",
          "def plain(X, Xn, Zeta, K, CF, C, Theta, indptr, indices, weights, n_steps, dt):",
          "    N = X.shape[0]",
          "    for k in range(n_steps):",
          "        t = k * dt"]  # fmt: skip
    L += ["        " + ln for ln in _cse([(f"g{c}", g) for c, g in enumerate(sp.gamma_src)], "_g")]
    L += ["        for i in range(N):"]
    body = [f"y{a} = 0.0" for a in range(n)]
    body += [
        "for e in range(indptr[i], indptr[i + 1]):",
        "    j = indices[e]",
        "    w = weights[e]",
    ]
    body += [f"    y{a} += w * X[j, {a}]" for a in range(n)]
    ys = [f"y{b}" for b in range(n)]
    body += [f"dw{a} = {_lin(sp.pattern[a], ys)}" for a in range(n)]
    body += [f"x{a + 1} = X[i, {a}]" for a in range(n)]
    targets = [(f"f{a}", f) for a, f in enumerate(sp.f_src)]
    targets += [(f"z{n + k}", d) for k, d in enumerate(sp.dict_src)]
    body += fast_log_calls(_cse(targets, "_t", fast_trig=True))  # the kernel's inline log
    body += [f"z{a} = x{a + 1}" for a in range(n)]
    for c in range(m):
        body.append(f"u{c} = " + " + ".join(f"K[i, {c}, {k}] * z{k}" for k in range(z)))
        cx = " + ".join(f"C[i, {c}, {a}] * x{a + 1}" for a in range(n))
        body.append(f"s{c} = {cx} + Zeta[i, {c}]")
    assert m == 1, "the plain loop is written for the paper's single-input subsystem"
    body.append("u0 = u0 - Theta[i] * ((s0 > 0.0) - (s0 < 0.0))")
    for c in range(m):
        cf = " + ".join(f"CF[i, {c}, {k}] * z{k}" for k in range(z))
        cd = " + ".join(f"C[i, {c}, {a}] * dw{a}" for a in range(n))
        body.append(f"Zeta[i, {c}] = Zeta[i, {c}] - dt * (({cf}) + ({cd}))")
    ug = [f"(u{c} + g{c})" for c in range(m)]
    for a in range(n):
        body.append(f"Xn[i, {a}] = x{a + 1} + dt * (f{a} + {_lin(sp.B[a], ug)} + dw{a})")
    L += ["            " + ln for ln in body]
    L += ["        X, Xn = Xn, X", "    return X"]
    return "\n".join(L) + "\n"


def plain_loop_rate(net, block, *, horizon: float, dt: float = 1e-4) -> float:
    """Subsystem-steps per second of :func:`plain_loop_source` (compiled first)."""
    import importlib.util
    import tempfile

    from ddism_lab.simulate import draw_initial_states

    src = plain_loop_source(net)
    path = Path(tempfile.mkdtemp()) / "plain_loop.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("plain_loop", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    N = net.n_subsystems
    o = np.argsort(block.index)
    K, F, C = block.K[o], block.F[o], block.C[o]
    CF = np.einsum("imn,inz->imz", C, F)
    Theta = np.ascontiguousarray(block.scalars["Theta"][o])
    ic = net.interconnection
    args = (np.array(ic.indptr, np.int64), np.array(ic.indices, np.int64),
            np.array(ic.weights, np.float64))  # fmt: skip
    X = draw_initial_states(N, net.n_states, 1.0, seed=0)
    Zeta = -np.einsum("imn,in->im", C, X)
    mod.plain(X.copy(), X.copy(), Zeta.copy(), K, CF, C, Theta, *args, 1, dt)  # compile
    steps = max(1, round(horizon / dt))
    t0 = time.perf_counter()
    mod.plain(X.copy(), np.empty_like(X), Zeta, K, CF, C, Theta, *args, steps, dt)
    return N * steps / (time.perf_counter() - t0)


def kernel_vs_limit(ring_res, rows: list, horizon: float, size: int | None = None) -> None:
    """The fused kernel (recording at the default decimation) beside the plain-loop limit
    and the numpy step, the paper ring, one core, same run. ``size``: the ring's controllers
    tiled over a ring of that many subsystems (:func:`tiled`) instead of the N=2000 ring."""
    net, block = (ring_res.network, ring_res.block) if size is None else tiled(ring_res, size)
    N = net.n_subsystems
    print(f"\nkernel vs the plain fused-loop limit (paper ring N={N}, ISM, {horizon} s, 1 core):")
    lim, ker = [], []
    for _ in range(3):  # alternate, so both see the same machine load
        lim.append(plain_loop_rate(net, block, horizon=horizon))
        ker.append(run_case("paper ring, fused kernel", net, block, horizon=horizon,
                            rows=rows).metrics["subsystem_steps_per_s"])  # fmt: skip
        print(f"  plain fused loop (no recording)    {lim[-1]:.3g} subsystem-steps/s")
    npy = run_case("paper ring, numpy step", net, block, horizon=0.02 * 2000 / N, engine="numpy",
                   rows=rows)  # fmt: skip
    k, p = max(ker), max(lim)
    print(
        f"  best of 3: kernel {k:.3g}, plain loop {p:.3g} ({k / p:.2f} of the limit; goal "
        f">= 0.75 and >= 3e7 per core), numpy {npy.metrics['subsystem_steps_per_s']:.3g}"
    )
    print(f"  1 s of this ring at these rates: kernel {N * 1e4 / k:.1f} s, plain loop "
          f"{N * 1e4 / p:.1f} s")  # fmt: skip


def run_case(label, net, block, *, horizon, rows, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the mixed class's |gamma| beside the other's bound
        r = simulate(net, block, scenario="ism", x0=kw.pop("x0", 1.0), horizon=horizon, **kw)
    m = r.metrics
    rows.append(
        (
            label,
            net.n_subsystems,
            horizon,
            kw.get("engine", "numba"),
            kw.get("threads", 1),
            m["wall_s"] - m["compile_s"],
            m["compile_s"],
            m["subsystem_steps_per_s"],
            m["max_abs_sigma"],
        )
    )
    print(
        f"  {label:<34} N={net.n_subsystems:<7} T={horizon:<5} {kw.get('engine', 'numba'):<6}"
        f" threads={kw.get('threads', 1)}  wall={rows[-1][5]:7.2f} s (+{m['compile_s']:.2f} s"
        f" load/compile)  {m['subsystem_steps_per_s']:.3g} subsystem-steps/s"
    )
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 s horizons, N=20,000 large ring")
    ap.add_argument("--hetero", action="store_true", help="only heterogeneous vs homogeneous")
    ap.add_argument("--limit", action="store_true", help="only the kernel vs the plain loop")
    ap.add_argument(
        "--limit-size", type=int, default=None, metavar="N",
        help="with --limit: the ring's controllers tiled over N subsystems (0.2 s horizon)",
    )  # fmt: skip
    args = ap.parse_args()
    T = 1.0 if args.quick else 5.0
    big = 20_000 if args.quick else 100_000
    rows: list[tuple] = []
    ap_only = args.hetero or args.limit
    if ap_only:
        ring = design("paper_ring")
        if args.hetero:
            hetero_vs_homogeneous(ring, rows, horizon=1.0)
        if args.limit:
            h = 1.0 if args.limit_size is None else 0.2
            kernel_vs_limit(ring, rows, horizon=h, size=args.limit_size)
        return
    nets = {k: design(f"paper_{k}") for k in ("ring", "fully_connected", "binary_tree")}
    hetero_vs_homogeneous(nets["ring"], rows, horizon=T)
    kernel_vs_limit(nets["ring"], rows, horizon=T)
    print("\nfused numba kernel vs plain numpy (ISM, x(0) in [-1, 1], dt=1e-4, Euler):")
    for name, res in nets.items():
        for threads in (1, 2):
            run_case(name, res.network, res.block, horizon=T, threads=threads, rows=rows)
        run_case(name, res.network, res.block, horizon=0.1, engine="numpy", rows=rows)
    res = nets["ring"]
    run_case("ring, x(0) in [-5e5, 5e5]", res.network, res.block, horizon=T, x0=5e5, rows=rows)
    run_case("ring, RK4", res.network, res.block, horizon=T, integrator="rk4", rows=rows)
    net, block = custom_network(2000)
    print("config-string plant/dictionary (first call compiles its kernel):")
    for threads in (1, 2):
        run_case("custom plant + 9-term dictionary", net, block, horizon=T, threads=threads,
                 rows=rows)  # fmt: skip
    run_case("custom plant + 9-term dictionary", net, block, horizon=0.1, engine="numpy", rows=rows)
    print(f"large ring (the ring design tiled to N={big}), 1 s:")
    net, block = tiled(res, big)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for threads in (1, 2):
        run_case("ring", net, block, horizon=1.0, threads=threads, rows=rows)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    run_case("ring", net, block, horizon=0.01, engine="numpy", rows=rows)
    print(f"  peak RSS {rss1:.0f} MB (was {rss0:.0f} MB before the N={big} runs)")
    print("\nsummary (wall excludes the one-off kernel load/compile):")
    print(f"{'case':<34} {'N':>7} {'T':>5} {'engine':>6} {'thr':>3} {'wall s':>8} {'steps/s':>10}")
    for label, N, h, eng, thr, wall, _, rate, _ in rows:
        print(f"{label:<34} {N:>7} {h:>5} {eng:>6} {thr:>3} {wall:>8.2f} {rate:>10.3g}")


if __name__ == "__main__":
    main()
