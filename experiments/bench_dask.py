"""Benchmark: ``parallel=dask`` (one distributed.Client per run) beside ``parallel=loky``.

Designs the ring network (Algorithm 1, no simulation) at each size with both backends, in one
fresh process per case (so neither backend inherits the other's workers), each with the same
number of worker processes (the machine's cores), and prints the design wall time, the job
wall time (imports, the LocalCluster's start and its workers' imports, which ddism-lab does when
the job starts, before the design), the ratios dask / loky (goal: within 1.5x) and
checks that both designs are identical (same certificate, same kappa, same per-subsystem
alpha1).

Usage::

    python experiments/bench_dask.py                  # N = 2000 and 20000
    python experiments/bench_dask.py --sizes 2000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from ddism_lab.config import compose
from ddism_lab.parallel import available_cpus, shutdown_workers
from ddism_lab.pipeline import run
N, backend = int(sys.argv[1]), sys.argv[2]
cfg = compose(["experiment=paper_ring", f"topology.n_subsystems={N}", "sim=none",
               "logger=none", f"parallel={backend}", f"parallel.n_jobs={available_cpus()}",
               "parallel.progress=false"])
if backend == "dask":  # as ddism-lab does: the run's Client starts with the job
    from ddism_lab.parallel import dask_client
    with dask_client(None, n_workers=available_cpus(), warm=("ddism_lab.network_design",)):
        pass
r = run(cfg)
t_job = time.perf_counter() - t0
shutdown_workers()
a = r.block.scalars["alpha1"]
print(json.dumps({"design_wall_s": r.metrics["design_wall_s"], "job_wall_s": t_job,
                  "certified": r.metrics["certified"], "kappa": r.metrics["kappa"],
                  "alpha1_sum": float(a.sum()), "n_jobs": available_cpus()}))
"""


def case(N: int, backend: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(N), backend],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=900,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{backend} N={N} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", default="2000,20000", help="comma-separated N (default 2000,20000)")
    args = p.parse_args(argv)
    print(f"{'N':>7} {'backend':>8} {'design s':>9} {'job s':>7} {'ratio design':>12} "
          f"{'ratio job':>9}  same design")
    for N in (int(s) for s in args.sizes.split(",")):
        t0 = time.perf_counter()
        loky = case(N, "loky")
        dask = case(N, "dask")
        same = (
            loky["certified"] == dask["certified"]
            and loky["kappa"] == dask["kappa"]
            and loky["alpha1_sum"] == dask["alpha1_sum"]
        )
        ratio = dask["design_wall_s"] / loky["design_wall_s"]
        ratio_job = dask["job_wall_s"] / loky["job_wall_s"]
        for name, r in (("loky", loky), ("dask", dask)):
            shown = f"{ratio:12.2f} {ratio_job:9.2f}" if name == "dask" else " " * 22
            print(
                f"{N:>7} {name:>8} {r['design_wall_s']:9.2f} {r['job_wall_s']:7.2f} {shown}  "
                f"{same if name == 'dask' else ''}"
            )
        print(f"        ({loky['n_jobs']} workers each; case pair {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
