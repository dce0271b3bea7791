"""Size benchmark (issue 19): design time and certified fraction for n = 2 .. 10 states.

Three plant families with the full degree-2 polynomial dictionary (z = n + n(n+1)/2, up to 65
at n = 10), each run through ``compose`` + ``pipeline.run`` with the defaults on a small ring
(design only; on 2 worker processes started beforehand, ``--jobs 1`` in-process on one core):

``chain``
    a chain of integrators ``x_k' = x_{k+1}`` whose two last (actuated, m = 2) rows carry
    quadratic terms;
``oscillators``
    n/2 coupled oscillators ``q_k'' = -q_k + q_k p_k + 0.5 q_{k+1}``, each actuated (m = n/2),
    the dictionary extended by ``sin(q_k)`` (extraneous);
``random``
    :func:`ddism_lab.generator.random_plant` with ``n`` fixed (m random in 1..n), its own
    dictionary plus the degree-2 polynomial terms.

Beside them, the naive baseline a user would write from the paper (a fresh cvxpy Problem per
subsystem, literal formulation, Clarabel) on the chain's data at the same sizes.

Usage::

    OPENBLAS_NUM_THREADS=1 python experiments/bench_size.py            # n = 2, 4, 6, 8, 10
    OPENBLAS_NUM_THREADS=1 python experiments/bench_size.py --sizes 2 6 --N 20
    OPENBLAS_NUM_THREADS=1 python experiments/bench_size.py --sizes 10 --families chain --inputs

Columns: ``cert`` the fraction of subsystems certified and verified at the end, ``first`` in
round 0, ``net`` whether Theorem 3's small-gain composition holds for the network, ``RT ms``
the design time per subsystem (data, SDP, ISM, verification) over all rounds, ``SDP ms`` its
Theorem-2 part, ``R0 ms`` round 0's wall time per subsystem (collection and design), ``wall
ms`` the whole design's wall time per subsystem (with ``design.kappa_fallback``'s probe, and
its kappa search where Theorem 3 would fail at the configured kappa: ``fallback`` yes).
``--N`` defaults to 100 so the per-shard costs of data collection are shared as in a real run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: no BLAS thread contention

import argparse  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from ddism_lab.config import compose  # noqa: E402
from ddism_lab.pipeline import run  # noqa: E402


def _mat(rows) -> str:
    return "[" + ",".join("[" + ",".join(repr(float(v)) for v in r) + "]" for r in rows) + "]"


def _list(items) -> str:
    return "[" + ",".join("'" + s + "'" for s in items) + "]"


def family(name: str, n: int, seed: int = 0, m: int | None = None) -> list[str]:
    """Hydra overrides of a plant family at size ``n`` (``m``: the chain's inputs, default 2)."""
    poly = ["dictionary=polynomial", "dictionary.degree=2"]
    if name == "chain":
        m = min(2, n) if m is None else m
        # unactuated rows x_k' = x_{k+1}; actuated rows carry the quadratic terms (matched)
        f = [f"x{k + 2}" for k in range(n - m)]
        f += [f"x{j + 1} + x1*x2" for j in range(n - m + 1, n)]
        f += [f"-x{max(n - 1, 1)} + x1**2 + x{n}**2"]
        B = [[0.0] * m for _ in range(n - m)] + np.eye(m).tolist()
        gamma = ["0.5*sin(10*t)"] + ["0"] * (m - 1)
        return [
            f"plant.f={_list(f)}",
            f"plant.B={_mat(B)}",
            f"plant.gamma={_list(gamma)}",
            "plant.gamma_bound=0.5",
            *poly,
        ]
    if name == "oscillators":
        k = n // 2
        f = []
        for j in range(k):
            q, p = f"x{2 * j + 1}", f"x{2 * j + 2}"
            nxt = f" + 0.5*x{2 * j + 3}" if j + 1 < k else ""
            f += [p, f"-{q} + {q}*{p}{nxt}"]
        B = np.zeros((n, k))
        for j in range(k):
            B[2 * j + 1, j] = 1.0
        extra = [f"sin(x{2 * j + 1})" for j in range(k)]
        return [
            f"plant.f={_list(f)}",
            f"plant.B={_mat(B)}",
            f"plant.gamma={_list(['0.5*sin(10*t)'] + ['0'] * (k - 1))}",
            "plant.gamma_bound=0.5",
            *poly,
            f"+dictionary.extra_terms={_list(extra)}",
        ]
    from ddism_lab.generator import random_plant

    g = random_plant(seed, n_range=(n, n))
    ov = [o for o in g.overrides() if not o.startswith("dictionary")]
    extra = [t for t in g.dictionary["terms"]]
    return [*ov, *poly, f"+dictionary.extra_terms={_list(extra)}"]


def _parallel(jobs: int) -> list[str]:
    return ["parallel=sequential"] if jobs <= 1 else [f"parallel.n_jobs={jobs}", "parallel.progress=false"]


def warm_workers(jobs: int) -> None:
    """Start (and warm) the design's worker processes, as a run that has already begun has."""
    if jobs > 1:
        run(compose(["experiment=smoke", f"topology.n_subsystems={4 * jobs}", "parallel.shard_size=2",
                     *_parallel(jobs), "logger=none", "sim.enabled=false"]))  # fmt: skip


def one(name: str, n: int, N: int, jobs: int = 2, m: int | None = None) -> dict:
    ov = [
        "experiment=smoke",
        f"topology.n_subsystems={N}",
        "topology.pattern=null",
        *_parallel(jobs),
        "logger=none",
        "sim.enabled=false",
        *family(name, n, seed=100 + n, m=m),
    ]
    cfg = compose(ov)
    t0 = time.perf_counter()
    res = run(cfg)
    wall = time.perf_counter() - t0
    m = res.metrics
    sdp = res.block.timings["sdp"]
    return {
        "family": name,
        "n": n,
        "m": m["n_inputs"],
        "z": m["z"],
        "T": m["rounds"][0]["T"],
        "N": N,
        "certified": m["certified"],
        "frac": m["n_certified"] / N,
        "first": m["rounds"][0]["n_ok"] / N,
        "rounds": len(m["rounds"]),
        "rt_ms": 1e3 * m["rt_s_per_subsystem"],
        "sdp_ms": 1e3 * float(np.mean(sdp)),
        "r0_ms": 1e3 * m["rounds"][0]["wall_s"] / N,
        "wall_s": wall,
        "wall_ms": 1e3 * m["design_wall_s"] / N,
        "fallback": "fallback" in (m.get("tuning") or {}),
        "failures": [r["failures"] for r in m["rounds"] if r["failures"]],
    }


def naive(n: int, n_sample: int) -> dict:
    """Fresh cvxpy Problem per subsystem (literal Theorem 2), on the chain family's data."""
    import cvxpy as cp

    from ddism_lab.config import validate_config
    from ddism_lab.data import collect_trajectories
    from ddism_lab.network import build_network
    from ddism_lab.plant import Plant

    s = validate_config(
        compose(["experiment=smoke", "topology.pattern=null", "sim.enabled=false", *family("chain", n)])
    )
    net = build_network(s.plant, s.dictionary, s.topology)
    z = net.dictionary.n_features
    m = net.plant.n_inputs
    T = z + m
    import dataclasses

    data = dataclasses.replace(s.data, T=T, experiments=-(-T // s.data.T))
    times, ok = [], 0
    for i in range(n_sample):
        t0 = time.perf_counter()
        D, Dn = net.coupling_for(np.array([i]))
        ds = collect_trajectories(Plant(net.plant), data, np.array([i]), D, Dn, seed=0)
        X = ds.X[0]
        Delta = net.dictionary.transform(X.T).T
        E = ds.Xdot[0] - ds.DW()[0]
        G2 = cp.Variable((T, z - n))
        Y = cp.Variable((T, n))
        Phi = cp.Variable((n, n), symmetric=True)
        J = np.vstack([np.zeros((n, z - n)), np.eye(z - n)])
        cons = [
            E @ G2 == 0,
            Delta @ G2 == J,
            Delta @ Y == cp.vstack([Phi, np.zeros((z - n, n))]),
            E @ Y + (E @ Y).T + np.eye(n) + Phi << -1e-6 * np.eye(n),
            Phi >> 1e-6 * np.eye(n),
        ]
        prob = cp.Problem(cp.Minimize(0), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
            ok += prob.status == cp.OPTIMAL
        except cp.error.SolverError:
            pass
        times.append(time.perf_counter() - t0)
    return {"n": n, "z": z, "naive_ms": 1e3 * float(np.mean(times)), "naive_ok": ok / n_sample}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[2, 4, 6, 8, 10])
    ap.add_argument(
        "--N", type=int, default=100, help="subsystems per case (shares the fixed costs)"
    )
    ap.add_argument("--families", nargs="+", default=["chain", "oscillators", "random"])
    ap.add_argument("--naive", type=int, default=3, help="subsystems of the naive baseline")
    ap.add_argument(
        "--jobs", type=int, default=2, help="design workers (1: in-process, one core)"
    )
    ap.add_argument(
        "--inputs", action="store_true", help="the chain with every m = 1..n inputs at each n"
    )
    ap.add_argument("--sim", action="store_true", help="only the simulation kernel's compile/rate")
    args = ap.parse_args()
    if args.sim:
        return sim_sizes(args.sizes, args.families)
    logging.getLogger("ddism_lab").setLevel(logging.ERROR)
    warm_workers(args.jobs)
    print(
        f"{'family':12s} {'n':>3s} {'m':>3s} {'z':>3s} {'T':>4s} {'cert':>5s} {'first':>6s} "
        f"{'net':>4s} {'rounds':>6s} {'RT ms':>8s} {'SDP ms':>8s} {'R0 ms':>8s} {'wall ms':>8s} {'fallback':>8s}  failures"
    )
    for n in args.sizes:
        for fam in args.families:
            if fam == "oscillators" and n % 2:
                continue
            for m in range(1, n + 1) if (args.inputs and fam == "chain") else [None]:
                row(one(fam, n, args.N, args.jobs, m))
        if args.naive:
            b = naive(n, args.naive)
            print(
                f"{'naive cvxpy':12s} {n:3d} {'':3s} {b['z']:3d} {'':4s} {b['naive_ok']:5.0%} "
                f"{'':6s} {'':4s} {'':6s} {b['naive_ms']:8.2f}",
                flush=True,
            )


def row(r: dict) -> None:
    """One line of the table."""
    print(
        f"{r['family']:12s} {r['n']:3d} {r['m']:3d} {r['z']:3d} {r['T']:4d} "
        f"{r['frac']:5.0%} {r['first']:6.0%} {'yes' if r['certified'] else 'no':>4s} "
        f"{r['rounds']:6d} {r['rt_ms']:8.2f} "
        f"{r['sdp_ms']:8.2f} {r['r0_ms']:8.2f} {r['wall_ms']:8.2f} "
        f"{'yes' if r['fallback'] else '':>8s}  {r['failures']}",
        flush=True,
    )


def sim_sizes(sizes, families, *, n_design: int = 4, N: int = 200, horizon: float = 0.2) -> None:
    """The simulation kernel at the design sizes (issue 19 item 4): per family and n, design a
    ring of ``n_design``, tile its controllers over a ring of ``N``, compile the fused kernel on
    an empty cache (its own temporary numba and kernel cache directories) and simulate the ISM
    scenario from [-1, 1] for ``horizon`` s; prints the compile seconds (wall and CPU: on a
    shared machine the CPU seconds are the steadier figure) and the rate of a second run."""
    import tempfile
    import warnings
    from pathlib import Path

    import numba

    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.network import Network
    from ddism_lab.simulate import simulate
    from ddism_lab.topology import ring

    fresh = tempfile.mkdtemp(prefix="ddism_bench_size_sim_")
    numba.config.CACHE_DIR = os.path.join(fresh, "numba")  # read when a kernel module loads
    os.environ["DDISM_LAB_KERNEL_CACHE"] = os.path.join(fresh, "kernels")
    print(
        f"\nsimulation kernel (ring of {n_design} designed, tiled to N={N}; ISM from [-1, 1], "
        f"{horizon} s at dt=1e-4, Euler, 1 thread; cold compile on an empty cache):"
    )
    print(
        f"{'family':12s} {'n':>3s} {'m':>3s} {'z':>3s} {'lines':>6s} {'compile s':>9s} "
        f"{'CPU s':>6s} {'steps/s':>9s} {'ns/step':>8s}  status"
    )
    for n in sizes:
        for fam in families:
            if fam == "oscillators" and n % 2:
                continue
            cfg = compose([
                "experiment=smoke", f"topology.n_subsystems={n_design}", "topology.pattern=null",
                "parallel=sequential", "logger=none", "sim.enabled=false",
                *family(fam, n, seed=100 + n),
            ])  # fmt: skip
            res = run(cfg)
            net0, b0 = res.network, res.block
            net = Network(net0.plant, net0.dictionary, ring(N, 0.01), net0.pattern)
            reps = -(-N // len(b0))
            m, z = net.plant.n_inputs, net.dictionary.n_features
            block = DesignBlock.empty(np.arange(N), n, m, z)
            for name in ("K", "F", "C", "P", "B_hat"):
                getattr(block, name)[:] = np.tile(getattr(b0, name), (reps, 1, 1))[:N]
            block.scalars["Theta"][:] = np.tile(b0.scalars["Theta"], reps)[:N]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cpu = time.process_time()  # the compile: a run of one step
                first = simulate(net, block, scenario="ism", x0=1.0, horizon=1e-4)
                cpu = time.process_time() - cpu
                r = simulate(net, block, scenario="ism", x0=1.0, horizon=horizon)
            mt = r.metrics
            kernels = Path(os.environ["DDISM_LAB_KERNEL_CACHE"]).glob("ddism_kernel_*.py")
            lines = len(max(kernels, key=os.path.getmtime).read_text().splitlines())
            rate = mt["subsystem_steps_per_s"]
            print(
                f"{fam:12s} {n:3d} {m:3d} {z:3d} {lines:6d} {first.metrics['compile_s']:9.2f} "
                f"{cpu:6.2f} {rate:9.3g} {1e9 / rate:8.0f}  {r.status}",
                flush=True,
            )


if __name__ == "__main__":
    main()
