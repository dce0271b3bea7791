"""Reproduce the paper's Table I: the five paper networks, side by side with the paper's numbers.

Each experiment (``conf/experiment/paper_*.yaml``) runs as its own ``ddism-lab`` process (so the
memory index MU of one network is not inflated or hidden by another) into
``<outputs>/table1/<experiment>/``; then ``ddism_lab.tables`` gathers the five folders in the
paper's row order and writes ``table1.csv``, ``table1.md`` and ``table1.tex`` (the paper's
columns, our kappa beside the paper's, the paper's RT and MU, each run's status) plus
``table1_full.csv`` with every column.

Usage::

    python experiments/reproduce_table1.py                 # all five, ~1 min on 2 cores
    python experiments/reproduce_table1.py --resume        # keep finished runs, redo the rest
    python experiments/reproduce_table1.py --only paper_ring paper_star -- parallel.n_jobs=4

Table I is about the design, so the simulator is off unless ``--simulate`` is given (RT and MU
measure the design only either way). Arguments after ``--`` are passed to every ``ddism-lab`` job as Hydra overrides. ``DDISM_ROOT``
moves the outputs as for ``ddism-lab``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _common import ddism_lab, output_root, split_overrides

from ddism_lab.tables import (
    PAPER_COLUMNS,
    collect_table,
    order_like_paper,
    to_markdown,
    write_tables,
)

PAPER_EXPERIMENTS = (
    "paper_fully_connected",
    "paper_ring",
    "paper_binary_tree",
    "paper_star",
    "paper_line",
)


def reproduce(
    out: Path,
    experiments: tuple[str, ...],
    *,
    resume: bool,
    overrides: list[str],
    simulate: bool = False,
) -> tuple[int, dict[str, float]]:
    """Run the experiments and write Table I into ``out``; return (#failed jobs, wall times)."""
    failed = 0
    walls: dict[str, float] = {}
    for exp in experiments:
        job = ddism_lab(
            f"experiment={exp}",
            f"hydra.run.dir={out / exp}",
            f"resume={str(resume).lower()}",
            f"sim.enabled={str(simulate).lower()}",
            *overrides,
        )
        walls[exp] = job.wall_s
        print(f"[{job.wall_s:6.1f} s] {exp}: {job.last_line}", flush=True)
        failed += job.returncode != 0
    df = order_like_paper(collect_table([out / e for e in experiments]))
    write_tables(df[list(PAPER_COLUMNS)], out, stem="table1")
    write_tables(df, out, formats=("csv",), stem="table1_full")
    print()
    print(to_markdown(df[list(PAPER_COLUMNS)]))
    print(f"tables: {out / 'table1.csv'}, .md, .tex (all columns: {out / 'table1_full.csv'})")
    return failed, walls


def main(argv: list[str] | None = None) -> int:
    """Command line of the recipe (see the module docstring)."""
    argv, overrides = split_overrides(argv)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None, help="default: <outputs>/table1")
    p.add_argument("--only", nargs="+", choices=PAPER_EXPERIMENTS, default=PAPER_EXPERIMENTS)
    p.add_argument("--resume", action="store_true", help="skip experiments already complete")
    p.add_argument(
        "--simulate", action="store_true", help="also run the closed-loop simulation (slower)"
    )
    args = p.parse_args(argv)
    out = (args.out or output_root() / "table1").resolve()
    failed, walls = reproduce(
        out, tuple(args.only), resume=args.resume, overrides=overrides, simulate=args.simulate
    )
    print(f"total wall time {sum(walls.values()):.1f} s; {failed} job(s) failed")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
