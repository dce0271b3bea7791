"""Regenerate the paper-style figures (Figures 3-6: fully connected and line networks).

Without arguments the recipe runs the two networks the paper plots, ``paper_fully_connected`` and
``paper_line``, with the closed-loop simulator on and the paper's figure scenarios
(``sim=paper sim.enabled=true``) into
``<outputs>/figures/<experiment>/``; with run folders (or multirun folders, globs) as arguments
it works on those runs instead. For every run it then calls the figure module
``ddism_lab.figures`` on the run folder, which writes ``<run>/figures/*.png|pdf``.

The figures are drawn by ``ddism_lab.figures`` from the simulated stream while a run simulates
(they need the trajectories, which are not stored beyond the recorders' files); for a run folder
given as argument the recipe reports the figures it has, or says that the run must be simulated.

Usage::

    python experiments/figures.py                              # simulate + figures, paper nets
    python experiments/figures.py outputs/runs/paper_line/2026-01-01_12-00-00
    python experiments/figures.py --resume -- sim.horizon=1.0  # overrides after --

"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _common import ddism_lab, output_root, split_overrides

from ddism_lab.tables import find_runs

FIGURE_EXPERIMENTS = ("paper_fully_connected", "paper_line")


def figures_for(run: Path) -> list[str]:
    """Report the figures of one run (the pipeline writes them while it simulates)."""
    try:
        sim = json.loads((run / "metrics.json").read_text()).get("sim")
    except (OSError, ValueError):
        return [f"{run}: no readable metrics.json (run incomplete or failed)"]
    notes = []
    if not sim or not sim.get("scenarios"):
        notes.append(
            f"{run}: no simulation results in metrics.json; figures are drawn from the simulated "
            "stream while the run simulates: rerun it with sim.enabled=true (e.g. sim=paper)"
        )
    found = (
        sorted(p.name for p in (run / "figures").glob("*")) if (run / "figures").is_dir() else []
    )
    notes.append(f"{run}: {len(found)} figure file(s)" + (f": {', '.join(found)}" if found else ""))
    return notes


def main(argv: list[str] | None = None) -> int:
    """Command line of the recipe (see the module docstring)."""
    argv, overrides = split_overrides(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="*", help="run folders (default: simulate the paper networks)")
    p.add_argument("--out", type=Path, default=None, help="default: <outputs>/figures")
    p.add_argument("--formats", default="png,pdf")
    p.add_argument("--resume", action="store_true", help="keep runs that are already complete")
    args = p.parse_args(argv)
    formats = [f for f in args.formats.split(",") if f]
    overrides = [f"sim.figure_formats=[{','.join(formats)}]", *overrides]
    if args.runs:
        runs = find_runs(args.runs)
    else:
        out = (args.out or output_root() / "figures").resolve()
        runs = []
        for exp in FIGURE_EXPERIMENTS:
            job = ddism_lab(
                f"experiment={exp}",
                "sim=paper",
                "sim.enabled=true",
                f"hydra.run.dir={out / exp}",
                f"resume={str(args.resume).lower()}",
                *overrides,
            )
            print(f"[{job.wall_s:6.1f} s] {exp}: {job.last_line}", flush=True)
            runs.append(out / exp)
    if not runs:
        print("figures: no runs found", file=sys.stderr)
        return 1
    made = 0
    for run in runs:
        for note in figures_for(run):
            print(note)
        made += (run / "figures").is_dir() and any((run / "figures").iterdir())
    print(f"figures: {made}/{len(runs)} run(s) have figures")
    return 0 if made == len(runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
