"""Generate the example recorded data set ``examples/data/ring50_noisy.parquet``.

Honest provenance: the paper's plant (eq. ``ex1``) on a ring of N = 50 is collected by the
project's plant simulator (``ddism_lab.data.collect_trajectories``: RK4, zero-order-held inputs,
the two experiments from one initial state) with additive Gaussian measurement noise on the
sampled states, and exported with ``data.export=true`` -- the same writer any run uses. The file
holds states, inputs and internal inputs only (no derivative columns), as a lab recording would:
the designer has to estimate the derivatives (``data.derivative=forward|central|savgol``).

Settings (``SETTINGS`` below): x(0) in [-1, 1]^2, uniform input in [-100, 100] (the paper's),
internal inputs uniform in [-1, 1], tau = 10 ms, 46 samples per experiment (T = 40 plus the
Savitzky-Golay window's 3 + 3, so every estimator fits), noise std 1e-4 on every state sample,
one Algorithm-1 round, seed 16.

Usage::

    python experiments/make_recorded_example.py            # writes examples/data/ring50_noisy.parquet
    python experiments/make_recorded_example.py --out DIR  # elsewhere
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SETTINGS = [
    "experiment=paper_ring",
    "topology.n_subsystems=50",
    "data.T=40",
    "data.tau=0.01",
    "data.amplitude=100",
    "data.x0_amplitude=1",
    "data.noise_std=1e-4",
    "data.derivative=savgol",
    "design.max_rounds=1",
    "design.residual_tol=1",
    "design.eq_tol=1",
    "design.b_tol=1",
    "ism.region=0",
    "sim.enabled=false",
    "parallel.n_jobs=1",
    "parallel.progress=false",
    "seed=16",
    "data.export=true",
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "examples" / "data")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from ddism_lab.config import compose
    from ddism_lab.pipeline import run

    with tempfile.TemporaryDirectory() as tmp:
        res = run(compose(SETTINGS), out_dir=tmp)
        args.out.mkdir(parents=True, exist_ok=True)
        target = args.out / "ring50_noisy.parquet"
        shutil.copyfile(Path(tmp) / "data.parquet", target)
    print(
        f"wrote {target} ({target.stat().st_size / 1024:.0f} kB); the generating run: "
        f"{res.metrics['n_certified']}/{res.metrics['N']} verified"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
