"""Table I from run folders: discovery, statuses, formats; synthetic runs (no design needed)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from ddism_lab.tables import (
    CAPTION,
    COLUMNS,
    DEFINITIONS,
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
        "stage_s": {"data": 10.0, "sdp": 6.0, "ism": 1.0, "verify": 2.0, "compose": 0.5},
        "held_bytes_per_subsystem": 1500.0,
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


def test_empty_or_cut_files_without_marker_are_incomplete(tmp_path):
    for name, text in (("empty", ""), ("cut", '{"N": 20')):
        run = make_run(tmp_path / name, "incomplete")
        (run / "metrics.json").write_text(text)
        (run / "design.parquet").write_bytes(b"")
        row = load_run(run)
        assert row["status"] == "incomplete", row
        assert "metrics.json unreadable" in row["note"] and row["T"] == "10"


def test_paper_columns_and_values(tmp_path):
    row = load_run(make_run(tmp_path / "r"))
    assert row["Network"] == "paper_ring" and row["Topology"] == "Ring"
    assert row["Available Z_i"] == "[" + "; ".join(TERMS) + "]"
    assert (row["N"], row["T"]) == (2000, "10")  # no design.parquet: the configured horizon
    assert row["RT (sec)"] == 0.0123456789 and row["MU (Mb)"] == 0.03456789
    assert row["RT SDP (sec)"] == 6.0 / 2000 and row["held (Mb)"] == 1500 * 8 / 1e6
    assert row["paper kappa"] == 0.9994 and row["paper MU (Mb)"] == 32.45
    assert row["overrides"] == "experiment=paper_ring"
    md = to_markdown(collect_table([tmp_path]))
    assert md.startswith(f"**Table I.** {CAPTION} {DEFINITIONS}")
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
    df = collect_table([tmp_path])
    tex = to_latex(df, columns="all")
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert f"\\caption{{{latex_escape(CAPTION + ' ' + DEFINITIONS)}" in tex
    assert "\\label{table: info}" in tex
    assert "run\\_with\\_under\\_score\\%" in tex
    assert "paper\\_ring" in tex and "$\\mathcal{T}$" in tex and "\\textsf{MU}" in tex
    assert latex_escape("a&b#c$d~e^f\\g") == (
        "a\\&b\\#c\\$d\\textasciitilde{}e\\textasciicircum{}f\\textbackslash{}g"
    )
    assert latex_escape("<0.2 > |x|") == "\\textless{}0.2 \\textgreater{} \\textbar{}x\\textbar{}"


def _body(tex: str) -> str:
    return tex.split("\\midrule", 1)[1].split("\\bottomrule", 1)[0]


def test_latex_reads_well(tmp_path):
    """siunitx columns, Z_i as mathematics, no scaling, no bare < or > (pdflatex's OT1 font
    prints them as inverted exclamation/question marks)."""
    make_run(tmp_path / "a")
    make_run(tmp_path / "b", topology="line", dictionary=TERMS[:3])
    tex = to_latex(collect_table([tmp_path]))
    assert "resizebox" not in tex and "\\begin{table*}" in tex
    assert "S[table-format=4.0]" in tex  # N
    assert "S[table-format=1.5]" in tex  # RT: 0.01235, 0.003
    body = _body(tex)
    assert "<" not in body.replace("${<}", "") and ">" not in body.replace("{@{}", "")
    assert "**" not in tex and "x1" not in body
    assert "$x_{1}^{2}$; $x_{1} x_{2}$" in body and "$\\sin\\left(x_{1} x_{2}\\right)$" in body
    assert "$\\ln\\left(1 + x_{1}^{2}\\right)$" in body
    # the default set drops the Network/run/override columns; "all" keeps them
    assert "paper\\_ring" not in tex and "paper\\_ring" in to_latex(
        collect_table([tmp_path]), columns="all"
    )
    # one dictionary for every row: stated once, in the caption
    make_run(tmp_path / "c" / "r")
    one = to_latex(collect_table([tmp_path / "a", tmp_path / "c"]))
    assert "For every network, $\\mathcal{Z}_i(x_i) = {}${[}$x_{1}$; $x_{2}$;" in one
    assert "p{3.3cm}" not in one


def _design_parquet(run: Path, counts: dict[int, int]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    T = [t for t, c in counts.items() for _ in range(c)]
    pq.write_table(pa.table({"i": range(len(T)), "T": T}), run / "design.parquet")


def test_T_shows_the_horizons_actually_used(tmp_path):
    run = make_run(tmp_path / "r", N=1000)
    _design_parquet(run, {20: 280, 10: 710, 40: 10})
    row = load_run(run)
    assert row["T"] == "10 (71 %) / 20 (28 %) / 40 (1 %)"
    assert row["T counts"] == "10: 710; 20: 280; 40: 10"
    out = tmp_path / "out"
    assert main([str(run), "--out", str(out), "-q"]) == 0
    csv = pd.read_csv(out / "table1.csv")
    assert csv.loc[0, "T counts"] == "10: 710; 20: 280; 40: 10"
    tex = (out / "table1.tex").read_text()
    assert "10 (71\\,\\%)\\\\ 20 (28\\,\\%)\\\\ 40 (1\\,\\%)" in tex
    md = (out / "table1.md").read_text()
    assert "10 (71 %) / 20 (28 %) / 40 (1 %)" in md and "`10: 710; 20: 280; 40: 10`" in md
    # a damaged design table falls back to metrics.json's configured T
    (run / "design.parquet").write_bytes(b"PAR1 broken")
    assert load_run(run)["T"] == "10" and load_run(run)["T counts"] is None


def test_markdown_free_text_in_code_spans(tmp_path):
    make_run(tmp_path / "r", composition_message="a | b * c", certified=False)
    md = to_markdown(collect_table([tmp_path]))
    assert "`[x1; x2; x1**2; x1*x2;" in md and "`paper_ring`" in md
    assert "a \\| b * c" in md  # the pipe cannot split the cell
    for line in md.splitlines()[2:]:
        if line.startswith("|"):
            assert line.count("|") - line.count("\\|") == len(COLUMNS) + 1


def test_latex_compiles_and_reads(tmp_path):
    """pdflatex compiles the table on an IEEE-width page without overfull boxes; the PDF's
    text has the numbers, the math and the comparator."""
    import shutil
    import subprocess

    if not (shutil.which("pdflatex") and shutil.which("pdftotext")):
        pytest.skip("pdflatex/pdftotext not installed")
    check = subprocess.run(
        ["kpsewhich", "siunitx.sty", "booktabs.sty"], capture_output=True, text=True
    )
    if check.stdout.count(".sty") < 2:
        pytest.skip("siunitx/booktabs not installed (texlive-science, texlive-latex-extra)")
    from ddism_lab.table_render import latex_document

    for topo, n in (("fully_connected", 1000), ("ring", 2000), ("binary_tree", 4095)):
        run = make_run(tmp_path / "runs" / topo, topology=topo, N=n)
        _design_parquet(run, {10: 700, 20: 290, 40: 10})
    make_run(tmp_path / "runs" / "zz", "failed")
    # one dictionary (stated in the caption), then a second one (the Z_i column is shown)
    other = make_run(tmp_path / "other", topology="star", dictionary=[*TERMS[:5], "exp(-x1**2)"])
    _design_parquet(other, {10: 2000})
    for name, paths in (("one", [tmp_path / "runs"]), ("two", [tmp_path / "runs", other])):
        df = order_like_paper(collect_table(paths))
        doc = tmp_path / f"{name}.tex"
        doc.write_text(latex_document(to_latex(df)))
        res = subprocess.run(
            ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        log = (tmp_path / f"{name}.log").read_text(errors="replace")
        assert res.returncode == 0, log[-3000:]
        assert "Overfull \\hbox" not in log, log[log.index("Overfull") :][:500]
        text = subprocess.run(
            ["pdftotext", "-layout", f"{name}.pdf", "-"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        ).stdout
        assert "¡" not in text and "¿" not in text and "**" not in text
        assert "< 0.2" in text or "<0.2" in text
        for s in ("Fully connected", "Binary tree", "4095", "0.01235", "32.45", "failed"):
            assert s in text, (s, text)
        assert "10 (70 %)" in text and "40 (1 %)" in text and "RT: the design" in text
        assert "sin" in text and "ln" in text
        assert ("Star" in text and "exp" in text) == (name == "two")
        assert ("For every network" in text) == (name == "one")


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
