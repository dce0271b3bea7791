"""Cost of recorded data beside collection, measured in the same process.

For the paper's ring (N subsystems, the paper experiment's settings, one shard per call as a
worker sees it): the plant simulator's ``collect_trajectories`` (the baseline: what a run does
without recorded data), the same with the export's record (``record=``) plus
``export_shard``, and the recorded path's ``load_shard`` on the exported file (read + checks +
Dataset). Best of ``--repeat`` runs, per subsystem.

Usage::

    python experiments/bench_recorded.py [--n 2000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    import dataclasses

    from ddism_lab.config import compose, validate_config
    from ddism_lab.data import collect_trajectories
    from ddism_lab.network import build_network
    from ddism_lab.plant import Plant
    from ddism_lab.recorded.export import export_shard, merge_export
    from ddism_lab.recorded.shard import load_shard

    s = validate_config(compose(["experiment=paper_ring", f"topology.n_subsystems={args.n}"]))
    net = build_network(s.plant, s.dictionary, s.topology)
    plant = Plant(net.plant)
    idx = np.arange(args.n)
    D, Dn = net.coupling_for(idx)
    z = net.dictionary.n_features
    best = {"collect": np.inf, "collect+export": np.inf, "load": np.inf, "merge": np.inf}
    with tempfile.TemporaryDirectory() as tmp:
        parts = Path(tmp) / "parts"
        data = dataclasses.replace(s.data, export=str(parts))
        task = {"data": data, "D": D, "round": 0}
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            collect_trajectories(plant, s.data, idx, D, Dn, seed=s.seed)
            best["collect"] = min(best["collect"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            rec: dict = {}
            ds = collect_trajectories(plant, data, idx, D, Dn, seed=s.seed, record=rec)
            export_shard(ds, rec, task)
            best["collect+export"] = min(best["collect+export"], time.perf_counter() - t0)

            class _Block:  # the final rounds merge_export needs
                index = idx
                round = np.zeros(args.n, np.int64)

            t0 = time.perf_counter()
            out = merge_export(parts, _Block, Path(tmp) / "data.parquet", {})
            best["merge"] = min(best["merge"], time.perf_counter() - t0)
            t0 = time.perf_counter()
            sd = load_shard(str(out), idx, D, Dn, 20.0, s.data, 2, 1, z)
            best["load"] = min(best["load"], time.perf_counter() - t0)
            assert not sd.bad and np.array_equal(sd.groups[0][2].Xdot, ds.Xdot)
        size = out.stat().st_size
    print(f"ring N={args.n}, T={s.data.T}, best of {args.repeat}:")
    for k, v in best.items():
        print(f"  {k:15s} {v:7.3f} s  {1e6 * v / args.n:8.1f} us/subsystem")
    print(f"  file {size / 1e6:.2f} MB ({size / args.n:.0f} B/subsystem)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
