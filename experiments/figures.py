"""Regenerate the paper-style figures (Figures 3-6: fully connected and line networks).

Without arguments the recipe runs the two networks the paper plots, ``paper_fully_connected`` and
``paper_line``, with the closed-loop simulator on and the paper's figure scenarios
(``sim=paper sim.enabled=true``) into
``<outputs>/figures/<experiment>/``; with run folders (or multirun folders, globs) as arguments
it works on those runs instead. For every run it then calls the figure module
``ddism_lab.figures`` on the run folder, which writes ``<run>/figures/*.png|pdf``.

The simulator (``ddism_lab.simulate``) and the figure module are written separately from this
recipe. When ``ddism_lab.figures`` cannot be imported, or a run has no simulation results
(``metrics.json`` has ``"sim": null`` because the simulator was off or not wired into the
pipeline), the recipe says so and lists what it found instead of failing obscurely.

Usage::

    python experiments/figures.py                              # simulate + figures, paper nets
    python experiments/figures.py outputs/runs/paper_line/2026-01-01_12-00-00
    python experiments/figures.py --resume -- sim.horizon=1.0  # overrides after --

Expected entry point (first found is used): ``ddism_lab.figures.figures_from_run(run_dir,
out_dir=None, formats=...) -> list[Path]``; ``make_figures`` and ``plot_run`` with the same
arguments are accepted too.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from collections.abc import Callable
from pathlib import Path

from _common import ddism_lab, output_root

from ddism_lab.tables import find_runs

FIGURE_EXPERIMENTS = ("paper_fully_connected", "paper_line")
ENTRY_POINTS = ("figures_from_run", "make_figures", "plot_run")


def figure_api() -> tuple[Callable | None, str]:
    """The figure entry point of ``ddism_lab.figures`` and a note on what was found."""
    try:
        import ddism_lab.figures as module
    except ImportError as exc:
        return None, f"ddism_lab.figures is not importable ({exc})"
    for name in ENTRY_POINTS:
        fn = getattr(module, name, None)
        if callable(fn):
            return fn, f"ddism_lab.figures.{name}"
    return None, f"ddism_lab.figures has none of {', '.join(ENTRY_POINTS)}"


def _call(fn: Callable, run: Path, formats: list[str]) -> object:
    params = inspect.signature(fn).parameters
    kwargs: dict = {}
    if "formats" in params:
        kwargs["formats"] = tuple(formats)
    if "out_dir" in params:
        kwargs["out_dir"] = run / "figures"
    return fn(run, **kwargs)


def figures_for(run: Path, formats: list[str]) -> list[str]:
    """Make the figures of one run; returns messages for the report."""
    notes = []
    try:
        sim = json.loads((run / "metrics.json").read_text()).get("sim")
    except (OSError, ValueError):
        return [f"{run}: no readable metrics.json (run incomplete or failed)"]
    if sim is None:
        notes.append(
            f"{run}: metrics.json has no simulation results (sim: null); run with "
            "sim.enabled=true, and the pipeline must call ddism_lab.simulate"
        )
    fn, what = figure_api()
    if fn is None:
        notes.append(f"{run}: {what}; no figures made")
    elif sim is not None:
        try:
            _call(fn, run, formats)
        except Exception as exc:  # noqa: BLE001 - report per run, go on with the others
            notes.append(f"{run}: {what} failed: {type(exc).__name__}: {exc}")
    found = (
        sorted(p.name for p in (run / "figures").glob("*")) if (run / "figures").is_dir() else []
    )
    notes.append(f"{run}: {len(found)} figure file(s)" + (f": {', '.join(found)}" if found else ""))
    return notes


def main(argv: list[str] | None = None) -> int:
    """Command line of the recipe (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides: list[str] = []
    if "--" in argv:
        k = argv.index("--")
        argv, overrides = argv[:k], argv[k + 1 :]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="*", help="run folders (default: simulate the paper networks)")
    p.add_argument("--out", type=Path, default=None, help="default: <outputs>/figures")
    p.add_argument("--formats", default="png,pdf")
    p.add_argument("--resume", action="store_true", help="keep runs that are already complete")
    args = p.parse_args(argv)
    formats = [f for f in args.formats.split(",") if f]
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
        for note in figures_for(run, formats):
            print(note)
        made += (run / "figures").is_dir() and any((run / "figures").iterdir())
    print(f"figures: {made}/{len(runs)} run(s) have figures")
    return 0 if made == len(runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
