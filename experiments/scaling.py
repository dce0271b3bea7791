"""Scaling study: the paper's ring network for N from 1000 to 100000 subsystems.

For each N one ``ddism-lab experiment=paper_ring topology.n_subsystems=N`` process runs into
``<outputs>/scaling/N<N>/`` (a fresh process per N, so MU is not shared between sizes). The
study records, per N: the process wall time (imports and start-up included), the design wall
time, RT (s per subsystem), MU (Mbit per subsystem, peak RSS above the post-import baseline / N),
the bytes of data and results held per subsystem (the part that must not grow with N) and whether
the network was certified; it writes ``scaling.csv`` and ``scaling.md`` (and ``scaling.png``
when matplotlib is available).

Usage::

    python experiments/scaling.py                              # N = 1e3, 3e3, 1e4, 3e4, 1e5
    python experiments/scaling.py --sizes 1000 2000 --resume -- parallel.n_jobs=4

The simulator is off (the study is about the design). Arguments after ``--`` are passed to every
job as Hydra overrides.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
from _common import ddism_lab, output_root, split_overrides

SIZES = (1000, 3000, 10000, 30000, 100000)


def study(out: Path, sizes: tuple[int, ...], *, resume: bool, overrides: list[str]) -> pd.DataFrame:
    """Run the ring at every size and gather one row per size."""
    rows = []
    for N in sizes:
        run = out / f"N{N}"
        job = ddism_lab(
            "experiment=paper_ring",
            f"topology.n_subsystems={N}",
            f"hydra.run.dir={run}",
            f"resume={str(resume).lower()}",
            "sim.enabled=false",
            *overrides,
        )
        print(f"[{job.wall_s:7.1f} s] N={N}: {job.last_line}", flush=True)
        row: dict = {"N": N, "process wall (s)": job.wall_s, "returncode": job.returncode}
        try:
            m = json.loads((run / "metrics.json").read_text())
        except (OSError, ValueError):
            m = {}
        row.update(
            {
                "design wall (s)": m.get("design_wall_s"),
                "RT (s/subsystem)": m.get("rt_s_per_subsystem"),
                "MU (Mbit/subsystem)": m.get("mu_mbit_per_subsystem"),
                "held (bytes/subsystem)": m.get("held_bytes_per_subsystem"),
                "peak RSS (MB)": m.get("peak_rss_mb"),
                "certified": m.get("certified"),
                "kappa": m.get("kappa"),
            }
        )
        rows.append(row)
    return pd.DataFrame(rows)


def _plot(df: pd.DataFrame, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    df = df.dropna(subset=["design wall (s)", "RT (s/subsystem)", "MU (Mbit/subsystem)"])
    if df.empty:
        return False
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5), constrained_layout=True)
    for ax, col in zip(
        axes, ("design wall (s)", "RT (s/subsystem)", "MU (Mbit/subsystem)"), strict=True
    ):
        ax.plot(df["N"], df[col], "o-")
        ax.set_xscale("log")
        ax.set_xlabel("N (ring)")
        ax.set_title(col)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_yscale("log")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> int:
    """Command line of the recipe (see the module docstring)."""
    argv, overrides = split_overrides(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="+", type=int, default=SIZES)
    p.add_argument("--out", type=Path, default=None, help="default: <outputs>/scaling")
    p.add_argument("--resume", action="store_true", help="skip sizes already complete")
    args = p.parse_args(argv)
    out = (args.out or output_root() / "scaling").resolve()
    out.mkdir(parents=True, exist_ok=True)
    df = study(out, tuple(args.sizes), resume=args.resume, overrides=overrides)
    df.to_csv(out / "scaling.csv", index=False)
    (out / "scaling.md").write_text(df.to_markdown(index=False, floatfmt=".4g") + "\n")
    print()
    print(df.to_markdown(index=False, floatfmt=".4g"))
    plotted = _plot(df, out / "scaling.png")
    print(f"written: {out / 'scaling.csv'}, scaling.md" + (", scaling.png" if plotted else ""))
    return 0 if (df["returncode"] == 0).all() else 1


if __name__ == "__main__":
    raise SystemExit(main())
