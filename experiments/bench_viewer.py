"""Cost of what the viewer adds to a Rerun recording: the band, bound and ratio series.

Streams the same synthetic paper-like run (N = 2000 design rows, 10 representatives, n = 2,
m = 1, the simulator's aggregates plus ``sigma_band`` and ``clf_bound``) through the current
:class:`~ddism_lab.recorders.rerun_recorder.RerunRecorder` and, as the baseline in the same
process, through the recorder of another git revision (default ``acced43``, the recorder before
the band, bound and Design tab were added), and reports the wall
time and the file size of each (best of ``--repeat``).

    python experiments/bench_viewer.py [--seconds 5] [--decimate 1] [--baseline REV]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ddism_lab.recorders.base import SimChunk  # noqa: E402


def _stream(seconds: float, decimate: int, dt: float = 1e-4, block: int = 2000):
    rng = np.random.default_rng(0)
    index = np.round(np.linspace(0, 1999, 10)).astype(np.int64)
    n_steps = int(round(seconds / dt))
    for sc in ("iss_only", "ism"):
        for k0 in range(0, n_steps, block):
            step = np.arange(k0, min(n_steps, k0 + block), decimate, dtype=np.int64)
            K = len(step)
            t = step * dt
            V = 130.0 * np.exp(-t)
            aggs = {"V": V, "norm_x": np.sqrt(V), "max_abs_x": np.sqrt(V),
                    "max_abs_sigma": rng.random(K) * 4e-3, "u_rms": rng.random(K)}  # fmt: skip
            if sc == "ism":
                aggs["sigma_band"] = np.full(K, 4.01e-3)
            aggs["clf_bound"] = 130.6 * np.exp(-0.9996 * t) + 0.0377
            yield SimChunk(sc, t, step, index, rng.standard_normal((K, 10, 2)),
                           rng.standard_normal((K, 10, 1)) * 4e-3,
                           rng.standard_normal((K, 10, 1)), aggs)  # fmt: skip


def _design(N: int = 2000):
    import pyarrow as pa

    rng = np.random.default_rng(1)
    lst = pa.FixedSizeListArray.from_arrays
    return pa.table({
        "i": np.arange(N), "status": ["certified"] * N, "verified": [True] * N,
        "alpha1": np.full(N, 0.2697), "alpha2": np.full(N, 26.97), "rho": np.full(N, 1e-4),
        "kappa_i": np.ones(N), "mu_i": np.ones(N), "Theta": np.full(N, 20.1),
        "Xi": np.full(N, -0.9996),
        "K": lst(lst(pa.array(rng.random(N * 9)), 9), 1),
        "B_hat": lst(lst(pa.array(np.tile([0.0, 1.0], N)), 1), 2),
        "C": lst(lst(pa.array(np.tile([0.0, 1.0], N)), 2), 1),
    }), {
        "name": "ring", "n_subsystems": N, "kind": "sparse", "n_edges": N,
        "edges": ((np.arange(N) + 1) % N, np.arange(N), np.full(N, 0.01)),
        "certified": True, "kappa": 0.9996, "alpha1": 0.2697, "alpha2": 26.97,
    }  # fmt: skip


def _load(source: str, name: str):
    spec = importlib.util.spec_from_file_location(name, source)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.RerunRecorder


def _time(cls, chunks, table, summary, config, tmp: Path, tag: str, repeat: int):
    best, size = float("inf"), 0
    for r in range(repeat):
        path = tmp / f"{tag}{r}.rrd"
        t0 = time.perf_counter()
        rec = cls(run_id=tag, path=path, config=config)
        rec.log_design(table, summary)
        for c in chunks:
            rec.log_chunk(c)
        rec.close()
        best = min(best, time.perf_counter() - t0)
        size = path.stat().st_size
    return best, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--decimate", type=int, default=1)
    ap.add_argument(
        "--baseline",
        default="acced43",
        help="git revision of the baseline recorder (default: the one before the viewer work)",
    )
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    chunks = list(_stream(args.seconds, args.decimate))
    table, summary = _design()
    config = {"sim": {"dt": 1e-4, "scenarios": [{"name": "iss_only", "controller": "iss_only"},
              {"name": "ism", "controller": "ism"}]}, "plant": {"gamma_bound": 20.0}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        old_src = Path(tmp) / "baseline_rerun_recorder.py"
        old_src.write_text(subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{args.baseline}:ddism_lab/recorders/rerun_recorder.py"],
            check=True, capture_output=True, text=True).stdout)  # fmt: skip
        from ddism_lab.recorders.rerun_recorder import RerunRecorder

        rows = [
            (f"baseline ({args.baseline})", _load(str(old_src), "baseline_rr")),
            ("viewer (this tree)", RerunRecorder),
        ]
        samples = sum(len(c) for c in chunks)
        print(f"{samples} samples x 10 representatives, 2 scenarios, N = 2000 design rows")
        for tag, cls in rows:
            wall, size = _time(cls, chunks, table, summary, config, Path(tmp), tag[:4],
                               args.repeat)  # fmt: skip
            print(f"{tag:24s} {wall:7.3f} s  {size / 1e6:7.2f} MB")


if __name__ == "__main__":
    main()
