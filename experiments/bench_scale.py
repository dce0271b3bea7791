"""Benchmark: the framework's sharded design vs the naive per-subsystem cvxpy baseline.

Runs, side by side in one invocation:

(a) the naive baseline a user would write from the paper: for each subsystem of a sample,
    collect its data, build a *fresh* cvxpy Problem with the literal Theorem-2 formulation
    (equalities inside the solver), solve with Clarabel, form K_i, B_i and Theta_i, serially;
(b) the framework (``pipeline.run``) on the whole network, each case in a fresh process with a
    warm-up run first (so worker start-up and compilation are reported separately: "cold").

Cases: binary tree N=4095 and rings N = 2000, 20000, 100000. Prints RT and MU per subsystem
(Table I's columns, see ddism_lab/metrics.py), wall time, peak RSS, and the ratios to the
baseline and to the paper's 0.2 s per subsystem: ``x base`` is the baseline's per-subsystem
time over RT (CPU seconds per subsystem, summed over the workers), ``x wall`` over the
design's wall time per subsystem (``design_wall_s / N`` on the configured workers, issue 13's
metric).

Usage::

    python experiments/bench_scale.py                 # all cases
    python experiments/bench_scale.py --quick         # tree 4095 + ring 2000 only
    python experiments/bench_scale.py --quick ism.region=0   # without the 5e5 precision screen
    python experiments/bench_scale.py --tree          # tree 4095 only (issue 13's case)
    python experiments/bench_scale.py --tree --repeat 3 --against ../main   # medians, vs main
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CONF = os.environ.get("BENCH_SCALE_CONF", str(REPO / "conf"))  # --against: the other's conf
PAPER_RT = 0.2


def _compose(overrides):
    from ddism_lab.config import compose

    return compose(overrides, CONF)


def naive_baseline(n_sample: int = 40) -> dict:
    """Fresh cvxpy Problem per subsystem, literal formulation, serial."""
    import cvxpy as cp

    from ddism_lab.data import CollectionSettings, collect_trajectories
    from ddism_lab.dictionary import Dictionary
    from ddism_lab.plant import Plant, paper_plant_spec

    plant = Plant(paper_plant_spec())
    dic = Dictionary.paper_extended()
    pattern = np.array([[0.0, 1.0], [1.0, 0.0]])
    n, z, T = 2, dic.n_features, 10
    times, ok = [], 0
    for i in range(n_sample):
        t0 = time.perf_counter()
        ds = collect_trajectories(
            plant,
            CollectionSettings(T=T),
            np.array([i]),
            (0.01 * pattern)[None],
            np.array([0.01]),
            seed=0,
        )
        X, U = ds.X[0], ds.U[0]
        Delta = dic.transform(X.T).T
        E = ds.Xdot[0] - ds.DW()[0]
        Deltab = dic.transform(ds.Xbar[0].T).T
        Eb = ds.Xdotbar[0] - ds.DWbar()[0]
        G2 = cp.Variable((T, z - n))
        Y = cp.Variable((T, n))
        Phi = cp.Variable((n, n), symmetric=True)
        J = np.vstack([np.zeros((n, z - n)), np.eye(z - n)])
        kappa, mu = 1.0, 1.0
        cons = [
            E @ G2 == 0,
            Delta @ G2 == J,
            Delta @ Y == cp.vstack([Phi, np.zeros((z - n, n))]),
            E @ Y + (E @ Y).T + mu * np.eye(n) + kappa * Phi << -1e-6 * np.eye(n),
            Phi >> 1e-6 * np.eye(n),
        ]
        prob = cp.Problem(cp.Minimize(0), cons)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            times.append(time.perf_counter() - t0)
            continue
        if prob.status == cp.OPTIMAL:
            P = np.linalg.inv(Phi.value)
            _K = U @ np.hstack([Y.value @ P, G2.value])
            Q = np.linalg.lstsq(Deltab, Delta, rcond=None)[0]
            B = (E - Eb @ Q) @ np.linalg.pinv(U)
            _theta = 1.005 * 20.0 * abs(float((np.array([[1.0, 1.0]]) @ B)[0, 0]))
            ok += 1
        times.append(time.perf_counter() - t0)
    return {"n_sample": n_sample, "rt_s_per_subsystem": float(np.mean(times)), "n_ok": ok}


def _cpu_s() -> float:
    """CPU seconds of this process and its live children (the warm workers)."""
    import psutil

    me = psutil.Process()
    total = sum(me.cpu_times()[:2])
    for ch in me.children(recursive=True):
        try:
            total += sum(ch.cpu_times()[:2])
        except psutil.Error:
            pass
    return total


def one_case(topology: str, N: int, extra: list[str] | None = None) -> dict:
    """Run in a fresh process: warm-up, then the measured run."""
    from ddism_lab.pipeline import run

    common = ["parallel.n_jobs=2", "parallel.progress=false", "sim.enabled=false", "logger=none"]
    common += list(extra or [])
    exp = "paper_binary_tree" if topology == "binary_tree" else "paper_ring"
    t0 = time.perf_counter()
    # warm-up on enough subsystems to start and warm every worker (>= 2 shards of 256)
    run(_compose([f"experiment={exp}", "topology.n_subsystems=1024", *common]))
    warm = time.perf_counter() - t0
    cpu0 = _cpu_s()
    t0 = time.perf_counter()
    res = run(_compose([f"experiment={exp}", f"topology.n_subsystems={N}", *common]))
    wall = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    m = res.metrics
    return {
        "topology": topology,
        "N": N,
        "certified": m["certified"],
        "kappa": m["kappa"],
        "n_certified": m["n_certified"],
        "design_wall_s": m["design_wall_s"],
        "run_wall_s": wall,
        "run_cpu_s": cpu,
        "warmup_s": warm,
        "rt_s_per_subsystem": m["rt_s_per_subsystem"],
        "mu_mbit_per_subsystem": m["mu_mbit_per_subsystem"],
        "held_bytes_per_subsystem": m["held_bytes_per_subsystem"],
        "peak_rss_mb": m["peak_rss_mb"],
        "baseline_rss_mb": m["baseline_rss_mb"],
        "rounds": [r["n_attempted"] for r in m["rounds"]],
    }


def _run_one(script: Path, topo: str, N: int, overrides: list[str], env: dict | None) -> dict:
    out = subprocess.run(
        [sys.executable, str(script), "--one", topo, str(N), *overrides],
        capture_output=True,
        text=True,
        cwd=(env or {}).get("PYTHONPATH", REPO),
        env=env,
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--tree", action="store_true", help="the binary tree N=4095 only")
    ap.add_argument("--sample", type=int, default=40)
    ap.add_argument("--one", nargs=2, metavar=("TOPOLOGY", "N"))
    ap.add_argument(
        "--repeat", type=int, default=1, help="runs of each case (and of the baseline); medians"
    )
    ap.add_argument(
        "--against",
        metavar="CHECKOUT",
        help="also run every case with another checkout (e.g. the main branch), interleaved",
    )
    ap.add_argument(
        "overrides", nargs="*", help="Hydra overrides for every case, e.g. ism.region=0"
    )
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(one_case(a.one[0], int(a.one[1]), a.overrides)))
        return 0
    cases = [("binary_tree", 4095)] if a.tree else [("binary_tree", 4095), ("ring", 2000)]
    if not (a.quick or a.tree):
        cases += [("ring", 20000), ("ring", 100000)]
    variants = [("this", Path(__file__).resolve(), None)]
    if a.against:
        other = Path(a.against).resolve()
        env = {**os.environ, "PYTHONPATH": str(other), "BENCH_SCALE_CONF": str(other / "conf")}
        variants.append((other.name, Path(__file__).resolve(), env))  # its code, this harness
    print(f"load average at start: {os.getloadavg()}")
    print(f"naive baseline (fresh cvxpy Problem per subsystem, literal, serial), sample {a.sample}")
    bases, runs = [], {}
    for _ in range(max(1, a.repeat)):  # baseline and cases interleaved, repetition by repetition
        bases.append(naive_baseline(a.sample))
        for topo, N in cases:
            for label, script, env in variants:
                try:
                    r = _run_one(script, topo, N, a.overrides, env)
                except RuntimeError as exc:
                    print(exc)
                    return 1
                runs.setdefault((label, topo, N), []).append(r)
    base_rt = float(np.median([b["rt_s_per_subsystem"] for b in bases]))
    base = {
        **bases[0],
        "rt_s_per_subsystem": base_rt,
        "all_rt_s": [b["rt_s_per_subsystem"] for b in bases],
    }
    print(
        f"  RT = {base_rt * 1e3:.2f} ms/subsystem (median of {len(bases)}; "
        f"{bases[0]['n_ok']} certified)"
    )
    hdr = (
        f"{'case':>18} {'code':>6} {'cert':>5} {'wall s':>7} {'RT ms':>7} {'x base':>7} {'x wall':>7}"
        f" {'x paper':>8} {'CPU s':>6} {'MU Mbit':>8} {'held B':>7} {'peakRSS MB':>10} {'rounds'}"
    )
    print(hdr)
    rows = []
    for (label, topo, N), rs in runs.items():
        walls = [r["design_wall_s"] for r in rs]
        r = rs[int(np.argsort(walls)[len(walls) // 2])]  # the median run (by wall)
        rt = float(np.median([x["rt_s_per_subsystem"] for x in rs]))
        r = {
            **r,
            "code": label,
            "median_wall_s": float(np.median(walls)),
            "walls_s": walls,
            "median_rt_s": rt,
            # issue 13's metric: the naive per-subsystem time over the design's wall time per
            # subsystem (design_wall_s / N, on the configured workers), same invocation
            "x_wall": base_rt / (float(np.median(walls)) / N),
        }
        rows.append(r)
        print(
            f"{topo + ' ' + str(N):>18} {label:>6} {str(r['certified']):>5} "
            f"{r['median_wall_s']:7.2f} {rt * 1e3:7.3f} {base_rt / rt:7.1f} {r['x_wall']:7.1f} "
            f"{PAPER_RT / rt:8.0f} {np.median([x.get('run_cpu_s', np.nan) for x in rs]):6.2f} "
            f"{r['mu_mbit_per_subsystem']:8.4f} "
            f"{r['held_bytes_per_subsystem']:7.0f} {r['peak_rss_mb']:10.0f} {r['rounds']}"
            + (f"  walls {[round(w, 2) for w in walls]}" if len(walls) > 1 else "")
        )
    ring = [r for r in rows if r["topology"] == "ring" and r["code"] == "this"]
    if len(ring) > 1:
        mus = [r["mu_mbit_per_subsystem"] for r in ring]
        print(
            f"MU spread over rings N={[r['N'] for r in ring]}: max/min = {max(mus) / min(mus):.2f}"
        )
    print(f"load average at end: {os.getloadavg()}")
    print(json.dumps({"baseline": base, "cases": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
