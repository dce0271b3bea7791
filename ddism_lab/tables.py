"""Runs -> pandas -> CSV / Markdown / LaTeX: the paper's Table I (``ddism-table``).

A *run folder* is any folder holding ``metrics.json``, ``COMPLETE``, ``FAILED``,
``config.yaml`` or ``.hydra/`` (a single run under ``outputs/runs/...`` or one numbered job of a
multirun under ``outputs/multirun/...``). :func:`find_runs` accepts run folders, folders that
contain run folders (a multirun folder, ``outputs/``) and glob patterns, and
:func:`collect_table` turns them into one row each with the paper's columns (Network,
Available Z_i, Topology, N, T, RT (sec), MU (Mb)) followed by the network's ``kappa``, whether it
was certified, the paper's values where the run is a paper experiment (the ``paper`` block of
its config), the design inputs and the run's ``status``. ``T`` shows the data horizons the
subsystems' designs actually ended with and their shares (from ``design.parquet``; the counts
are in ``T counts``), ``RT SDP (sec)`` the paper's RT (SDP time per subsystem) beside our full
per-subsystem cost ``RT (sec)``, and ``held (Mb)`` the bytes kept per subsystem beside ``MU``
(see :data:`DEFINITIONS`, which the captions carry):

``complete``
    ``COMPLETE`` marker and a readable ``metrics.json`` (the design may still not certify:
    see ``certified`` and ``note``).
``failed``
    the job raised (``FAILED`` marker with the reason, written by ``ddism-lab``) or it has a
    ``COMPLETE`` marker but its ``metrics.json`` cannot be read.
``incomplete``
    neither marker: the job was killed or is still running (an empty or cut ``metrics.json``
    then is part of the unfinished run, noted).

Never raises on a bad run folder: what can be read is shown, the rest is left empty.

CSV keeps full precision (floats round-trip to the values in ``metrics.json``); Markdown and
LaTeX show 4 significant digits (see :mod:`ddism_lab.table_render`: Markdown free text in code
spans; LaTeX with booktabs rules, siunitx columns, ``Z_i`` as mathematics, every cell escaped,
no scaling, the paper's caption plus the definitions).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ddism_lab import table_render as _render
from ddism_lab.table_render import FLOAT_COLUMNS, INT_COLUMNS, latex_escape

__all__ = [
    "CAPTION",
    "COLUMNS",
    "PAPER_COLUMNS",
    "FORMATS",
    "find_runs",
    "load_run",
    "collect_table",
    "order_like_paper",
    "to_markdown",
    "to_latex",
    "write_tables",
    "latex_escape",
    "main",
]

#: The caption of the paper's Table I.
CAPTION = (
    "A broad overview of our data-driven results across five distinct topologies of "
    "interconnected networks together with two computational cost indices RT and MU, where RT "
    "denotes the running time (seconds), and MU indicates the memory usage (Mbit), required for "
    "each subsystem."
)
LABEL = "table: info"
#: What the computed columns mean (appended to the caption of the LaTeX table, in the README).
DEFINITIONS = (
    "T: the data horizons the subsystems' designs ended with, with their share of the "
    "subsystems (Algorithm 1 re-collects longer data for a subsystem it cannot certify; the "
    "counts are in the CSV). RT: the design's wall time per subsystem, i.e. data collection, "
    "SDP, ISM gains and verification summed over every round, plus the network composition, "
    "divided by N. RT_SDP: the SDP solve time alone per subsystem (the paper's RT). MU: the "
    "peak resident memory of the design process above its baseline, divided by N (Mbit). "
    "held: the data and design results kept per subsystem (Mbit), which does not grow with N."
)

#: Columns of the table, in order (the paper's seven first).
COLUMNS: tuple[str, ...] = (
    "Network",
    "Available Z_i",
    "Topology",
    "N",
    "T",
    "RT (sec)",
    "RT SDP (sec)",
    "MU (Mb)",
    "held (Mb)",
    "kappa",
    "certified",
    "paper N",
    "paper kappa",
    "paper RT (sec)",
    "paper MU (Mb)",
    "kappa_i",
    "mu_i",
    "seed",
    "design wall (s)",
    "T counts",
    "status",
    "note",
    "overrides",
    "run",
)
#: The compact view (``--columns paper``): the paper's columns, kappa, the paper's values, status.
PAPER_COLUMNS: tuple[str, ...] = (
    "Network",
    "Available Z_i",
    "Topology",
    "N",
    "T",
    "T counts",
    "RT (sec)",
    "RT SDP (sec)",
    "MU (Mb)",
    "held (Mb)",
    "kappa",
    "certified",
    "paper kappa",
    "paper RT (sec)",
    "paper MU (Mb)",
    "status",
)
_INT_COLUMNS = INT_COLUMNS
#: Text columns of the frame (``T`` is text: the horizons used with their shares).
_TEXT_COLUMNS = ("T", "T counts")
_FLOAT_COLUMNS = FLOAT_COLUMNS
#: Output formats of :func:`write_tables` and their file suffixes.
FORMATS = {"csv": ".csv", "md": ".md", "tex": ".tex"}
#: The paper's row order (Table I).
PAPER_ORDER = ("fully_connected", "ring", "binary_tree", "star", "line")
_MARKERS = ("metrics.json", "COMPLETE", "FAILED", "config.yaml")


# ---------------------------------------------------------------------------------- discovery
def _natural_key(path: str | Path) -> list[Any]:
    """Sort key putting ``2`` before ``10`` (multirun job folders)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def _is_run_dir(path: Path) -> bool:
    return any((path / m).is_file() for m in _MARKERS) or (path / ".hydra").is_dir()


def _walk_runs(path: Path) -> Iterator[Path]:
    if _is_run_dir(path):
        yield path
        return
    try:
        children = [c for c in path.iterdir() if c.is_dir() and not c.name.startswith(".")]
    except OSError:
        return
    for child in sorted(children, key=_natural_key):
        yield from _walk_runs(child)


def find_runs(paths: Iterable[str | os.PathLike], warnings: list[str] | None = None) -> list[Path]:
    """Expand run folders, folders of runs and glob patterns into run folders.

    Parameters
    ----------
    paths : iterable of path-like
        Run folders, multirun folders (or any folder containing runs), glob patterns
        (``outputs/multirun/*``, ``outputs/**/paper_*``) or files inside a run folder.
    warnings : list of str, optional
        Receives one message per path that matched nothing.

    Returns
    -------
    list of pathlib.Path
        Each run folder once, in argument order, numbered jobs in numeric order.
    """
    found: list[Path] = []
    seen: set[Path] = set()
    for raw in paths:
        text = os.fspath(raw)
        if glob.has_magic(text):
            matches = [Path(m) for m in sorted(glob.glob(text, recursive=True), key=_natural_key)]
        else:
            matches = [Path(text)]
        hits = 0
        for match in matches:
            if match.is_file():
                match = match.parent
            if not match.is_dir():
                continue
            for run in _walk_runs(match):
                key = run.resolve()
                hits += 1
                if key not in seen:
                    seen.add(key)
                    found.append(run)
        if not hits and warnings is not None:
            warnings.append(f"{text}: no run folders found")
    return found


# ---------------------------------------------------------------------------------- one run
def _read_json(path: Path) -> tuple[dict | None, str | None]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError) as exc:
        return None, f"{path.name} unreadable: {exc}"
    if not isinstance(data, dict):
        return None, f"{path.name} is not a JSON object"
    return data, None


def _read_config(run: Path) -> dict:
    """The run's composed config (``config.yaml`` from the pipeline, else Hydra's copy)."""
    from omegaconf import OmegaConf

    for candidate in (run / "config.yaml", run / ".hydra" / "config.yaml"):
        if not candidate.is_file():
            continue
        try:
            node = OmegaConf.load(candidate)
            try:
                data = OmegaConf.to_container(node, resolve=True)
            except Exception:  # noqa: BLE001 - unresolvable interpolation: keep raw values
                data = OmegaConf.to_container(node, resolve=False)
        except Exception:  # noqa: BLE001 - a broken file must not stop the table
            continue
        if isinstance(data, dict):
            return data
    return {}


def _read_overrides(run: Path) -> str:
    path = run / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return ""
    try:
        from omegaconf import OmegaConf

        items = OmegaConf.to_container(OmegaConf.load(path))
    except Exception:  # noqa: BLE001
        return ""
    return " ".join(str(o) for o in items) if isinstance(items, list) else ""


def _first_line(path: Path) -> str:
    try:
        text = path.read_text().strip()
    except OSError:
        return ""
    return text.splitlines()[0] if text else ""


def _get(mapping: Any, *keys: str) -> Any:
    for key in keys:
        if not isinstance(mapping, dict):
            return None
        mapping = mapping.get(key)
    return mapping


def _number(value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return value


def _pretty_topology(name: Any) -> Any:
    if not isinstance(name, str) or not name:
        return None
    text = name.replace("_", " ")
    return text[:1].upper() + text[1:]


def _horizons(path: Path) -> dict[int, int] | None:
    """``{T: number of subsystems}`` from the ``T`` column of ``design.parquet`` (each
    subsystem's final data horizon), or None if the file or column is missing/unreadable."""
    if not path.is_file():
        return None
    try:
        import pyarrow.parquet as pq

        col = pq.read_table(path, columns=["T"]).column("T").to_numpy(zero_copy_only=False)
    except Exception:  # noqa: BLE001 - a damaged or older table: fall back to metrics.json
        return None
    values, counts = np.unique(col[~pd.isna(col)].astype(np.int64), return_counts=True)
    return {int(v): int(c) for v, c in zip(values, counts, strict=True)} or None


def _horizon_text(counts: dict[int, int]) -> tuple[str, str]:
    """(``"10 (71 %) / 20 (28 %) / 40 (1 %)"``, ``"10: 710; 20: 280; 40: 10"``).

    Examples
    --------
    >>> _horizon_text({10: 710, 20: 285, 40: 5})
    ('10 (71 %) / 20 (28 %) / 40 (0.5 %)', '10: 710; 20: 285; 40: 5')
    >>> _horizon_text({10: 8})
    ('10 (100 %)', '10: 8')
    """
    total = sum(counts.values())
    parts = []
    for T, c in sorted(counts.items()):
        pct = 100.0 * c / total
        text = f"{pct:.0f}" if pct >= 1 else f"{pct:.1g}"  # never "0 %" for a used horizon
        parts.append(f"{T} ({text} %)")
    full = "; ".join(f"{T}: {c}" for T, c in sorted(counts.items()))
    return " / ".join(parts), full


def load_run(run: str | os.PathLike) -> dict[str, Any]:
    """One table row from a run folder; never raises.

    Parameters
    ----------
    run : path-like
        A run folder.

    Returns
    -------
    dict
        Keys :data:`COLUMNS`; values are ``None`` where the run does not say.
    """
    run = Path(run)
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row["run"] = str(run)
    cfg = _read_config(run)
    metrics, metrics_error = _read_json(run / "metrics.json")
    complete = (run / "COMPLETE").is_file()
    failed = (run / "FAILED").is_file()
    if failed and complete:  # the newer marker wins (a resumed job re-ran successfully)
        failed = (run / "FAILED").stat().st_mtime > (run / "COMPLETE").stat().st_mtime
    m = metrics or {}
    if failed:
        row["status"] = "failed"
        row["note"] = _first_line(run / "FAILED") or "FAILED marker"
    elif metrics_error and complete:
        row["status"] = "failed"
        row["note"] = metrics_error
    elif metrics_error:  # an empty or cut metrics.json and no marker: killed while writing
        row["status"] = "incomplete"
        row["note"] = f"no COMPLETE marker; {metrics_error}"
    elif complete and metrics is not None:
        row["status"] = "complete"
        if not m.get("certified", False):
            reason = m.get("composition_message") or ""
            fails = m.get("failures") or {}
            row["note"] = "not certified" + (f": {reason}" if reason else "")
            if fails:
                row["note"] += f" {fails}"
    else:
        row["status"] = "incomplete"
        row["note"] = "no COMPLETE marker (killed or still running)"

    paper = m.get("paper") if isinstance(m.get("paper"), dict) else cfg.get("paper")
    paper = paper if isinstance(paper, dict) else {}
    terms = m.get("dictionary")
    if isinstance(terms, list) and terms:
        row["Available Z_i"] = "[" + "; ".join(str(t) for t in terms) + "]"
    elif _get(cfg, "dictionary", "kind"):
        row["Available Z_i"] = str(_get(cfg, "dictionary", "kind"))
    row["Network"] = m.get("experiment") or cfg.get("experiment_name")
    row["Topology"] = _pretty_topology(m.get("topology") or _get(cfg, "topology", "name"))
    row["N"] = _number(m.get("N", _get(cfg, "topology", "n_subsystems")))
    horizons = _horizons(run / "design.parquet")
    if horizons:
        row["T"], row["T counts"] = _horizon_text(horizons)
    else:  # no design table: the configured horizon (round 0)
        t0 = _number(m.get("T", _get(cfg, "data", "T")))
        row["T"] = None if t0 is None else str(int(t0))
    n = _number(m.get("N"))
    row["RT (sec)"] = _number(m.get("rt_s_per_subsystem"))
    sdp = _number(_get(m, "stage_s", "sdp"))
    row["RT SDP (sec)"] = sdp / n if sdp is not None and n else None
    row["MU (Mb)"] = _number(m.get("mu_mbit_per_subsystem"))
    held = _number(m.get("held_bytes_per_subsystem"))
    row["held (Mb)"] = held * 8 / 1e6 if held is not None else None
    row["kappa"] = _number(m.get("kappa"))
    certified = m.get("certified")
    row["certified"] = certified if isinstance(certified, bool) else None
    row["paper N"] = _number(paper.get("N"))
    row["paper kappa"] = _number(paper.get("kappa"))
    row["paper RT (sec)"] = _number(paper.get("RT_s"))
    row["paper MU (Mb)"] = _number(paper.get("MU_mbit"))
    row["kappa_i"] = _number(m.get("kappa_i", _get(cfg, "design", "kappa")))
    row["mu_i"] = _number(m.get("mu_i", _get(cfg, "design", "mu")))
    row["seed"] = _number(m.get("seed", cfg.get("seed")))
    row["design wall (s)"] = _number(m.get("design_wall_s"))
    row["overrides"] = _read_overrides(run)
    return row


# ---------------------------------------------------------------------------------- the table
def collect_table(paths: Iterable[str | os.PathLike], warnings: list[str] | None = None):
    """Gather runs into a :class:`pandas.DataFrame` with :data:`COLUMNS` (one row per run).

    Parameters
    ----------
    paths : iterable of path-like
        As for :func:`find_runs`.
    warnings : list of str, optional
        Receives messages about paths that matched nothing.

    Returns
    -------
    pandas.DataFrame
        Raw values (``Int64`` integers, ``float64`` numbers, nullable ``boolean``).
    """
    rows = [load_run(r) for r in find_runs(paths, warnings)]
    return _frame(rows)


def _frame(rows: Sequence[dict[str, Any]]) -> pd.DataFrame:
    df = pd.DataFrame(list(rows), columns=list(COLUMNS))
    for col in _INT_COLUMNS:
        df[col] = pd.array([None if v is None else int(v) for v in df[col]], dtype="Int64")
    for col in _FLOAT_COLUMNS:
        df[col] = pd.to_numeric(df[col], errors="coerce").astype("float64")
    df["certified"] = pd.array(list(df["certified"]), dtype="boolean")
    return df


def order_like_paper(df: pd.DataFrame) -> pd.DataFrame:
    """Rows in the paper's order (fully connected, ring, binary tree, star, line), others last."""
    rank = {_pretty_topology(t): k for k, t in enumerate(PAPER_ORDER)}
    key = df["Topology"].map(lambda t: rank.get(t, len(rank)))
    return df.assign(_k=key).sort_values("_k", kind="stable").drop(columns="_k")


def to_markdown(df: pd.DataFrame, caption: str = CAPTION) -> str:
    """Markdown (GitHub pipe table): 4 significant digits, free text in code spans, caption
    (``caption`` followed by :data:`DEFINITIONS`)."""
    return _render.to_markdown(df, caption + " " + DEFINITIONS)


def to_latex(
    df: pd.DataFrame,
    caption: str = CAPTION,
    label: str = LABEL,
    *,
    columns: str | Sequence[str] = "paper",
) -> str:
    r"""LaTeX ``table*``: booktabs, siunitx ``S`` columns, math ``Z_i``, escaped text, no scaling.

    ``columns="paper"`` (default) is the paper-width set, ``"all"`` every column of ``df``. The
    caption is ``caption`` followed by :data:`DEFINITIONS`. Needs
    ``\usepackage{booktabs,siunitx,array}``; see :mod:`ddism_lab.table_render`.
    """
    return _render.to_latex(df, caption + " " + DEFINITIONS, label, columns=columns)


def write_tables(
    df: pd.DataFrame,
    out_dir: str | os.PathLike,
    formats: Iterable[str] = ("csv", "md", "tex"),
    stem: str = "table1",
    tex_columns: str | Sequence[str] = "paper",
) -> dict[str, Path]:
    """Write ``df`` as ``<stem>.csv`` / ``.md`` / ``.tex`` into ``out_dir``.

    CSV and Markdown hold ``df``'s columns; the LaTeX table the ``tex_columns`` set of them
    (``paper``: the paper-width default, ``all``: every column; see :func:`to_latex`).

    Returns
    -------
    dict
        Format -> path written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    for fmt in formats:
        if fmt not in FORMATS:
            raise ValueError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
        path = out / f"{stem}{FORMATS[fmt]}"
        if fmt == "csv":
            text = df.to_csv(index=False)
        elif fmt == "md":
            text = to_markdown(df)
        else:
            text = to_latex(df, columns=tex_columns)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        written[fmt] = path
    return written


# ---------------------------------------------------------------------------------- CLI
_EPILOG = """\
One row per run folder: its metrics.json beside the paper's Table I (N, T, RT, MU, kappa),
status complete, failed (FAILED marker, with the reason) or incomplete (killed or running).

examples:
  ddism-table outputs/multirun/*                  every job of every sweep, into ./table1.*
  ddism-table outputs/runs/*/* --out tables --format tex --columns paper --paper-order
  ddism-table outputs/multirun/SWEEP --strict     exit 1 unless every job is complete

exit codes: 0 tables written; 1 no run found (or, with --strict, a run not complete);
2 bad arguments.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ddism-table",
        description="Gather ddism-lab runs (run folders, multirun folders, globs) into Table I.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("paths", nargs="+", help="run folders, multirun folders or glob patterns")
    p.add_argument("--out", default=".", help="folder for the tables (default: .)")
    p.add_argument(
        "--format", default="csv,md,tex", help="comma-separated: csv, md, tex (default: all)"
    )
    p.add_argument("--name", default="table1", help="file stem (default: table1)")
    p.add_argument(
        "--columns",
        choices=("all", "paper"),
        default="all",
        help="all columns (default) or the compact paper view",
    )
    p.add_argument(
        "--tex-columns",
        choices=("paper", "all"),
        default="paper",
        help="columns of the LaTeX table: the paper-width set (default) or all",
    )
    p.add_argument("--paper-order", action="store_true", help="sort rows like the paper's Table I")
    p.add_argument(
        "--strict", action="store_true", help="exit 1 when a run is incomplete or failed"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="do not print the table")
    return p


def main(argv: list[str] | None = None) -> int:
    """``ddism-table PATH... [--out DIR] [--format csv,md,tex]``.

    Returns
    -------
    int
        0 on success; 1 when no run was found (or, with ``--strict``, when a run is not
        complete); 2 on bad arguments.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        parser.error(f"--format: unknown {', '.join(bad) or '(empty)'}; choose from csv, md, tex")
    warnings: list[str] = []
    df = collect_table(args.paths, warnings)
    for w in warnings:
        print(f"ddism-table: warning: {w}", file=sys.stderr)
    if df.empty:
        print("ddism-table: no runs found", file=sys.stderr)
        return 1
    if args.paper_order:
        df = order_like_paper(df)
    if args.columns == "paper":
        df = df[list(PAPER_COLUMNS)]
    written = write_tables(df, args.out, formats, args.name, tex_columns=args.tex_columns)
    if not args.quiet:
        print(to_markdown(df))
    counts = df["status"].value_counts().to_dict()
    summary = ", ".join(
        f"{counts[s]} {s}" for s in ("complete", "incomplete", "failed") if s in counts
    )
    print(f"ddism-table: {len(df)} run(s): {summary}", file=sys.stderr)
    for fmt, path in written.items():
        print(f"ddism-table: wrote {fmt}: {path}", file=sys.stderr)
    if args.strict and (df["status"] != "complete").any():
        return 1
    return 0
