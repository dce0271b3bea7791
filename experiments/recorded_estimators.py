"""Which derivative estimator for recorded data: a sweep over excitation, noise and estimator.

For each excitation (``uniform``: a new input level every sample, as a digital controller's
zero-order hold of white noise; ``prbs20``: a level held 20 samples) and each noise level, the
paper's ring (N = 50, T = 40, tau = 10 ms and 2 ms, x(0) in [-1, 1], |u| <= 100) is collected by the
plant simulator with measured (noisy) derivatives, exported (``data.export=true``) and designed
again from the file with ``data.source=recorded`` and each estimator: ``exact`` (the measured
``dx`` columns) and ``forward`` / ``central`` / ``savgol`` / ``tv`` (from the noisy states only;
``tv`` with the known noise level, ``data.tv_noise``), plain
and robust (``design.robust=true ism.b_estimator=joint``). Tolerances are relaxed to what the
estimators can meet (``design.residual_tol=0.1 design.eq_tol=1e-2 design.b_tol=1``), one
Algorithm-1 round (recorded data cannot be collected again).

Columns: verified fraction, network certified, median data-equation residual ``res_data`` (what
the designer sees) and -- simulator-side, which the designer cannot compute -- the median of
the largest cancellation error ``|K2_i - K2_true|`` (true K2 = [-1,-1,0,0,-1,0,-1]).

Usage::

    python experiments/recorded_estimators.py     # writes outputs/recorded_estimators.{csv,md}
"""

from __future__ import annotations

import itertools
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TRUE_K2 = np.array([-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0])
BASE = [
    "experiment=paper_ring",
    "topology.n_subsystems=50",
    "data.T=40",
    "data.x0_amplitude=1",
    "design.max_rounds=1",
    "ism.region=0",
    "sim.enabled=false",
    "parallel.n_jobs=1",
    "parallel.progress=false",
    "seed=16",
]
EXCITATIONS = {
    "uniform": ["data.excitation=uniform"],
    "prbs20": ["data.excitation=prbs", "data.prbs_hold=20"],
}
TOLS = ["design.residual_tol=0.1", "design.eq_tol=1e-2", "design.b_tol=1"]


def main() -> int:
    import pandas as pd

    from ddism_lab.config import compose
    from ddism_lab.pipeline import run

    logging.disable(logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for tau, exc, noise in itertools.product((0.01, 0.002), EXCITATIONS, (0.0, 1e-4, 1e-2)):
            out = Path(tmp) / f"{exc}_{noise}_{tau}"
            gen = [*BASE, *EXCITATIONS[exc], f"data.noise_std={noise}", "data.export=true"]
            gen.append(f"data.tau={tau}")
            gen += ["design.residual_tol=1", "design.eq_tol=1", "design.b_tol=1"]
            run(compose(gen), out_dir=out)
            for est, var in itertools.product(
                ("exact", "forward", "central", "savgol", "tv"), ("plain", "robust")
            ):
                extra = ["design.robust=true", "ism.b_estimator=joint"] if var == "robust" else []
                if est == "tv":  # the discrepancy principle with the known noise level
                    extra.append(f"data.tv_noise={noise}")
                t0 = time.perf_counter()
                r = run(
                    compose(
                        [
                            *BASE,
                            "data.source=recorded",
                            f"data.path={out / 'data.parquet'}",
                            f"data.derivative={est}",
                            f"data.tau={tau}",
                            f"data.x0_tol={max(1e-6, 10 * noise)}",
                            *TOLS,
                            *extra,
                        ]
                    )
                )
                b = r.block
                ok = b.ok
                err = np.abs(b.K[ok][:, 0, 2:] - TRUE_K2).max(axis=1) if ok.any() else [np.nan]
                rows.append(
                    {
                        "tau": tau,
                        "excitation": exc,
                        "noise_std": noise,
                        "derivative": est,
                        "variant": var,
                        "verified": float(ok.mean()),
                        "certified": bool(r.metrics["certified"]),
                        "res_data_median": float(np.nanmedian(b.scalars["res_data"])),
                        "K2_error_median": float(np.median(err)),
                        "wall_s": time.perf_counter() - t0,
                    }
                )
                print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    target = REPO / "outputs"
    target.mkdir(exist_ok=True)
    df.to_csv(target / "recorded_estimators.csv", index=False)
    (target / "recorded_estimators.md").write_text(df.to_markdown(index=False, floatfmt=".3g"))
    print(df.to_markdown(index=False, floatfmt=".3g"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
