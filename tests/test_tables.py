"""Table I from run folders: discovery, statuses, formats; synthetic runs (no design needed)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from ddism_lab.tables import (
    CAPTION,
    COLUMNS,
    PAPER_COLUMNS,
    collect_table,
    find_runs,
    latex_escape,
    load_run,
    main,
    order_like_paper,
    to_latex,
    to_markdown,
)

TERMS = [
    "x1",
    "x2",
    "x1**2",
    "x1*x2",
    "x2**2",
    "sin(x1*x2)",
    "cos(x1*x2)",
    "log(1 + x1**2)",
    "log(1 + x2**2)",
]
PAPER_RING = {
    "topology": "ring",
    "N": 2000,
    "T": 10,
    "kappa": 0.9994,
    "RT_s": 0.2,
    "MU_mbit": 32.45,
}


def _metrics(**kw) -> dict:
    m = {
        "experiment": "paper_ring",
        "topology": "ring",
        "N": 2000,
        "T": 10,
        "dictionary": TERMS,
        "rt_s_per_subsystem": 0.0123456789,
        "mu_mbit_per_subsystem": 0.03456789,
        "kappa": 0.99962928,
        "certified": True,
        "kappa_i": 1.0,
        "mu_i": 1.0,
        "seed": 0,
        "design_wall_s": 4.5,
        "composition_message": "",
        "failures": {},
        "paper": PAPER_RING,
    }
    m.update(kw)
    return m


def make_run(path: Path, state: str = "complete", **metrics) -> Path:
    """A run folder as ddism-lab leaves it: complete, incomplete, failed or corrupt."""
    path.mkdir(parents=True)
    (path / ".hydra").mkdir()
    (path / ".hydra" / "overrides.yaml").write_text("- experiment=paper_ring\n")
    (path / "config.yaml").write_text(
        "experiment_name: paper_ring\nseed: 0\ntopology: {name: ring, n_subsystems: 2000}\n"
        "data: {T: 10}\ndesign: {kappa: 1.0, mu: 1.0}\ndictionary: {kind: paper_extended}\n"
        "paper: {N: 2000, kappa: 0.9994, RT_s: 0.2, MU_mbit: 32.45}\n"
    )
    if state in ("complete", "uncertified"):
        (path / "metrics.json").write_text(json.dumps(_metrics(**metrics)))
        (path / "COMPLETE").write_text("ok\n")
    elif state == "failed":
        (path / "FAILED").write_text("RuntimeError: solver crashed\n\ntraceback...\n")
    elif state == "corrupt":
        (path / "metrics.json").write_text('{"N": 20')
        (path / "COMPLETE").write_text("ok\n")
    return path


def test_statuses_are_flagged_never_raised(tmp_path):
    make_run(tmp_path / "a", "complete")
    make_run(tmp_path / "b", "incomplete")
    make_run(tmp_path / "c", "failed")
    make_run(tmp_path / "d", "corrupt")
    make_run(
        tmp_path / "e",
        "uncertified",
        certified=False,
        composition_message="small-gain condition fails",
    )
    df = collect_table([tmp_path])
    assert list(df.columns) == list(COLUMNS)
    assert list(df["status"]) == ["complete", "incomplete", "failed", "failed", "complete"]
    assert df.loc[2, "note"] == "RuntimeError: solver crashed"
    assert "metrics.json unreadable" in df.loc[3, "note"]
    assert "not certified: small-gain condition fails" in df.loc[4, "note"]
    assert df.loc[4, "certified"] is False or not df.loc[4, "certified"]
    # what the config says is still shown for the incomplete run, numbers left empty
    inc = df.loc[1]
    assert inc["Network"] == "paper_ring" and inc["N"] == 2000 and inc["paper kappa"] == 0.9994
    assert pd.isna(inc["RT (sec)"]) and pd.isna(inc["certified"])
    # every format renders the flagged rows
    assert to_markdown(df).count("| failed") == 2
    assert "incomplete" in to_latex(df)


def test_paper_columns_and_values(tmp_path):
    row = load_run(make_run(tmp_path / "r"))
    assert row["Network"] == "paper_ring" and row["Topology"] == "Ring"
    assert row["Available Z_i"] == "[" + "; ".join(TERMS) + "]"
    assert (row["N"], row["T"]) == (2000, 10)
    assert row["RT (sec)"] == 0.0123456789 and row["MU (Mb)"] == 0.03456789
    assert row["paper kappa"] == 0.9994 and row["paper MU (Mb)"] == 32.45
    assert row["overrides"] == "experiment=paper_ring"
    md = to_markdown(collect_table([tmp_path]))
    assert md.startswith(f"**Table I.** {CAPTION}")
    assert "| 0.01235 " in md and "< 0.2" in md and "32.45" in md


def test_non_paper_runs_have_no_paper_values(tmp_path):
    make_run(tmp_path / "s", experiment="smoke", paper={})
    (tmp_path / "s" / "config.yaml").write_text("experiment_name: smoke\npaper: {}\n")
    df = collect_table([tmp_path / "s"])
    assert df.loc[0, "Network"] == "smoke"
    assert df[["paper N", "paper kappa", "paper RT (sec)", "paper MU (Mb)"]].isna().all(axis=None)


def test_discovery_of_multirun_folders_and_globs(tmp_path):
    sweep = tmp_path / "multirun" / "2026-01-01_00-00-00"
    sweep.mkdir(parents=True)
    (sweep / "multirun.yaml").write_text("{}\n")
    for k in (0, 1, 2, 10, 11):
        make_run(sweep / str(k))
    runs = find_runs([sweep])
    assert [p.name for p in runs] == ["0", "1", "2", "10", "11"]  # numeric order, not text
    assert find_runs([str(tmp_path / "multirun" / "*" / "1*")]) == [
        sweep / "1",
        sweep / "10",
        sweep / "11",
    ]
    # a file inside a run, the same run twice, a parent folder: each run once
    assert find_runs([sweep / "2" / "metrics.json", sweep / "2", tmp_path]) == [
        sweep / "2",
        sweep / "0",
        sweep / "1",
        sweep / "10",
        sweep / "11",
    ]
    warnings: list[str] = []
    assert find_runs([tmp_path / "nowhere"], warnings) == [] and "no run folders" in warnings[0]


def test_latex_is_booktabs_escaped_with_caption(tmp_path):
    make_run(tmp_path / "run_with_under_score%")
    tex = to_latex(collect_table([tmp_path]))
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert f"\\caption{{{CAPTION}}}" in tex and "\\label{table: info}" in tex
    assert "run\\_with\\_under\\_score\\%" in tex
    assert "paper\\_ring" in tex and "$\\mathcal{T}$" in tex and "\\textsf{MU} (Mb)" in tex
    assert latex_escape("a&b#c$d~e^f\\g") == (
        "a\\&b\\#c\\$d\\textasciitilde{}e\\textasciicircum{}f\\textbackslash{}g"
    )


def test_csv_round_trips_the_metrics(tmp_path):
    make_run(tmp_path / "r", rt_s_per_subsystem=0.1 + 0.2, kappa=1 / 3)
    out = tmp_path / "out"
    assert main([str(tmp_path / "r"), "--out", str(out), "--format", "csv", "-q"]) == 0
    df = pd.read_csv(out / "table1.csv")
    assert df.loc[0, "RT (sec)"] == 0.1 + 0.2 and df.loc[0, "kappa"] == 1 / 3
    assert not (out / "table1.md").exists()


def test_main_options(tmp_path, capsys):
    make_run(tmp_path / "runs" / "a")
    make_run(tmp_path / "runs" / "b", "incomplete")
    out = tmp_path / "out"
    assert (
        main([str(tmp_path / "runs"), "--out", str(out), "--columns", "paper", "--name", "t"]) == 0
    )
    assert list(pd.read_csv(out / "t.csv").columns) == list(PAPER_COLUMNS)
    assert {p.name for p in out.iterdir()} == {"t.csv", "t.md", "t.tex"}
    assert "1 complete, 1 incomplete" in capsys.readouterr().err
    assert main([str(tmp_path / "runs"), "--out", str(out), "--strict", "-q"]) == 1
    assert main([str(tmp_path / "empty"), "--out", str(out)]) == 1
    with pytest.raises(SystemExit):
        main([str(tmp_path / "runs"), "--format", "xlsx"])


def test_order_like_paper(tmp_path):
    for name, topo in (("a", "line"), ("b", "ring"), ("c", "grid"), ("d", "fully_connected")):
        make_run(tmp_path / name, topology=topo)
    df = order_like_paper(collect_table([tmp_path]))
    assert list(df["Topology"]) == ["Fully connected", "Ring", "Line", "Grid"]
