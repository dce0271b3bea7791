"""``ddism-lab`` and ``ddism-table`` end to end, in subprocesses, under a temporary DDISM_ROOT."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from ddism_lab.cli import check_group_overrides, job_is_complete

SWEEP = ["experiment=smoke", "design.kappa=0.5,1", "seed=0,1", "sim.enabled=false"]
METRIC_COLUMNS = {
    "N": "N",
    "RT (sec)": "rt_s_per_subsystem",
    "MU (Mb)": "mu_mbit_per_subsystem",
    "kappa": "kappa",
    "kappa_i": "kappa_i",
    "seed": "seed",
}


def _env(root: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["DDISM_ROOT"] = str(root)
    return env


def _command(script: str, module: list[str]) -> list[str]:
    exe = shutil.which(script)
    return [exe] if exe else [sys.executable, *module]


def ddism_lab(root: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``ddism-lab args...`` with outputs under ``root``."""
    cmd = _command("ddism-lab", ["-m", "ddism_lab"])
    return subprocess.run(
        [*cmd, *args], capture_output=True, text=True, env=_env(root), timeout=timeout
    )


def ddism_table(root: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = _command(
        "ddism-table",
        ["-c", "import sys; from ddism_lab.cli import table_main; sys.exit(table_main())"],
    )
    return subprocess.run([*cmd, *args], capture_output=True, text=True, env=_env(root))


# ------------------------------------------------------------------------------ single run
def test_smoke_run_writes_every_artefact(tmp_path):
    proc = ddism_lab(tmp_path, "experiment=smoke")
    assert proc.returncode == 0, proc.stderr
    runs = list((tmp_path / "outputs" / "runs" / "smoke").iterdir())
    assert len(runs) == 1
    run = runs[0]
    for name in (
        "config.yaml",
        "metrics.json",
        "design.parquet",
        "timings.json",
        "COMPLETE",
        "ddism_lab.log",
        ".hydra/config.yaml",
        ".hydra/overrides.yaml",
    ):
        assert (run / name).is_file(), name
    assert not (run / "FAILED").exists()
    m = json.loads((run / "metrics.json").read_text())
    assert m["experiment"] == "smoke" and m["N"] == 8 and m["certified"] is True
    assert {"rt_s_per_subsystem", "mu_mbit_per_subsystem", "design_wall_s", "kappa"} <= set(m)
    design = pd.read_parquet(run / "design.parquet")
    assert len(design) == 8 and design["verified"].all()
    timings = json.loads((run / "timings.json").read_text())
    assert timings["job_wall_s"] >= timings["design_wall_s"] > 0
    assert f"-> {run}" in proc.stdout
    if m.get("sim") is not None:  # the simulator is on: the run also has its figures
        assert list((run / "figures").glob("*.png"))


@pytest.mark.parametrize(
    "override, key",
    [
        ("design.kappa=abc", "design.kappa"),
        ("topology=unknown_topo", "topology=unknown_topo"),
        ("data.T=-1", "data.T"),
        ("experiment=missing_one", "experiment=missing_one"),
        ("topology.name=hypercube", "topology.name"),
    ],
)
def test_bad_override_fails_fast_naming_the_key(tmp_path, override, key):
    args = [override] if override.startswith("experiment=") else ["experiment=smoke", override]
    t0 = time.perf_counter()
    proc = ddism_lab(tmp_path, *args, timeout=60)
    elapsed = time.perf_counter() - t0
    assert proc.returncode != 0
    assert key in proc.stderr
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    assert len(proc.stderr.strip().splitlines()) <= 8
    # nothing was designed; the folder is marked
    assert not list(tmp_path.rglob("metrics.json")) and not list(tmp_path.rglob("design.parquet"))
    assert len(list(tmp_path.rglob("FAILED"))) == 1
    assert elapsed < 30


def test_group_option_precheck_lists_the_options():
    msg = check_group_overrides(["-m", "experiment=smoke,missing_one"])
    assert msg.startswith("experiment=missing_one: no such option") and "paper_ring" in msg
    assert check_group_overrides(["hydra/launcher=joblib", "+x=1", "design.kappa=0.5,1"]) is None


def test_killed_run_is_left_incomplete(tmp_path):
    """SIGKILL mid-design: no COMPLETE marker, no metrics.json; the table says incomplete."""
    from ddism_lab.tables import load_run

    run = tmp_path / "killed"
    cmd = _command("ddism-lab", ["-m", "ddism_lab"])
    proc = subprocess.Popen(
        [
            *cmd,
            "experiment=paper_binary_tree",
            "parallel=sequential",
            "sim.enabled=false",
            f"hydra.run.dir={run}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(tmp_path),
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not (run / "config.yaml").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert (run / "config.yaml").exists(), "the run never started"
        time.sleep(0.3)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert not (run / "COMPLETE").exists() and not (run / "metrics.json").exists()
    assert not job_is_complete(run)
    assert load_run(run)["status"] == "incomplete"


# ------------------------------------------------------------------------------ sweeps
@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A 2 x 2 multirun of smoke (design.kappa x seed) in its own sweep folder."""
    root = tmp_path_factory.mktemp("sweep_root")
    sweep_dir = root / "sweep"
    proc = ddism_lab(root, "-m", *SWEEP, f"hydra.sweep.dir={sweep_dir}")
    assert proc.returncode == 0, proc.stderr
    return root, sweep_dir


def test_multirun_writes_numbered_jobs(sweep):
    _, sweep_dir = sweep
    jobs = sorted(p.name for p in sweep_dir.iterdir() if p.is_dir())
    assert jobs == ["0", "1", "2", "3"]
    assert (sweep_dir / "multirun.yaml").is_file()
    combos = set()
    for job in jobs:
        assert job_is_complete(sweep_dir / job)
        m = json.loads((sweep_dir / job / "metrics.json").read_text())
        combos.add((m["kappa_i"], m["seed"]))
    assert combos == {(0.5, 0), (0.5, 1), (1.0, 0), (1.0, 1)}


def test_table_of_the_sweep_matches_metrics(sweep, tmp_path):
    root, sweep_dir = sweep
    out = tmp_path / "tables"
    proc = ddism_table(root, str(sweep_dir), "--out", str(out), "--format", "csv,md,tex")
    assert proc.returncode == 0, proc.stderr
    assert "4 run(s): 4 complete" in proc.stderr
    df = pd.read_csv(out / "table1.csv")
    assert len(df) == 4
    md = (out / "table1.md").read_text()
    tex = (out / "table1.tex").read_text()
    md_rows = [line for line in md.splitlines() if line.startswith("|")][2:]
    assert len(md_rows) == 4
    for k, row in df.iterrows():
        job = sweep_dir / str(k)
        assert Path(row["run"]).resolve() == job.resolve()
        m = json.loads((job / "metrics.json").read_text())
        for col, key in METRIC_COLUMNS.items():
            if col == "T":  # the horizons used, with their shares: "10 (100 %)"
                assert str(row[col]).startswith(f"{m[key]} ("), (col, row[col], m[key])
                continue
            assert row[col] == m[key], (col, row[col], m[key])
        assert bool(row["certified"]) is m["certified"] and row["status"] == "complete"
        assert row["T"].startswith(f"{m['T']} (")  # the horizons used, from design.parquet
        for key in ("rt_s_per_subsystem", "mu_mbit_per_subsystem", "kappa"):
            shown = f"{m[key]:.4g}"
            assert shown in md_rows[k] and shown in tex
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert "A broad overview of our data-driven results across five distinct topologies" in tex
    assert "required for each subsystem." in tex and "\\textsf{RT}" in tex
    assert "$\\mathcal{Z}_i(x_i)" in tex


def test_resumed_sweep_runs_only_the_missing_jobs(sweep, tmp_path):
    root, original = sweep
    sweep_dir = tmp_path / "sweep"
    shutil.copytree(original, sweep_dir)
    (sweep_dir / "2" / "COMPLETE").unlink()  # as if job 2 had been killed
    shutil.rmtree(sweep_dir / "3")  # job 3 never started
    before = {j: (sweep_dir / j / "metrics.json").stat().st_mtime_ns for j in ("0", "1", "2")}
    proc = ddism_lab(root, "-m", *SWEEP, f"hydra.sweep.dir={sweep_dir}", "resume=true")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("skipped (complete)") == 2
    assert f"skipped (complete): {sweep_dir / '0'}" in proc.stdout
    assert f"skipped (complete): {sweep_dir / '1'}" in proc.stdout
    for j in ("0", "1"):
        assert (sweep_dir / j / "metrics.json").stat().st_mtime_ns == before[j]
    assert (sweep_dir / "2" / "metrics.json").stat().st_mtime_ns > before["2"]
    for j in ("2", "3"):
        assert job_is_complete(sweep_dir / j)


# ------------------------------------------------------------------------------ help, user trees
def test_help_says_what_the_tool_does(capsys):
    from ddism_lab.cli import main

    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for text in ("Theorem 2", "== Config groups", "experiment: ", "paper_ring", "== Exit codes",
                 "130 interrupted", "== Where outputs go", "ddism-table", "COMPLETE"):
        assert text in out, text


def test_table_help_lists_examples_and_exit_codes(capsys):
    from ddism_lab.cli import table_main

    with pytest.raises(SystemExit) as info:
        table_main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "exit codes:" in out


MINE = """# @package _global_
defaults:
  - override /topology: line
experiment_name: mine
topology:
  n_subsystems: 6
  weight: 0.01
parallel:
  n_jobs: 1
  progress: false
"""


@pytest.mark.parametrize("how", ["config-dir", "searchpath"])
def test_experiment_from_a_user_tree_runs_unquoted(tmp_path, monkeypatch, capsys, how):
    """``ddism-lab --config-dir DIR experiment=mine`` (and hydra.searchpath=[file://DIR])."""
    from ddism_lab.cli import main

    tree = tmp_path / "mine"
    (tree / "experiment").mkdir(parents=True)
    (tree / "experiment" / "mine.yaml").write_text(MINE)
    monkeypatch.setenv("DDISM_ROOT", str(tmp_path))
    where = (["--config-dir", str(tree)] if how == "config-dir"
             else [f"hydra.searchpath=[file://{tree}]"])
    main([*where, "experiment=mine", "sim.enabled=false"])
    (run,) = (tmp_path / "outputs" / "runs" / "mine").iterdir()
    assert job_is_complete(run)
    assert json.loads((run / "metrics.json").read_text())["N"] == 6
    with pytest.raises(SystemExit) as info:  # a typo still gets the one-line list
        main([*where, "experiment=mien"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "experiment=mien: no such option" in err and "mine" in err and str(tree) in err


def test_readme_test_command_runs_the_doctests():
    import tomllib

    opts = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    pytest_opts = opts["tool"]["pytest"]["ini_options"]
    assert "ddism_lab" in pytest_opts["testpaths"]
    assert "--doctest-modules" in pytest_opts["addopts"]


def test_progress_prints_plain_lines_when_not_a_terminal(monkeypatch):
    import io

    from ddism_lab.progress import LineProgress, progress

    monkeypatch.delenv("DDISM_PROGRESS", raising=False)
    out = io.StringIO()
    with progress(total=8.0, desc="simulate ism", unit="s", file=out, min_interval=0) as bar:
        assert isinstance(bar, LineProgress)
        for _ in range(4):
            bar.update(2.0)
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue() and len(lines) == 5  # the start and one per update
    assert lines[-1].startswith("simulate ism: 8/8 s (100%)")
    monkeypatch.setenv("DDISM_PROGRESS", "bar")
    bar = progress(total=1, desc="x", file=io.StringIO())
    assert type(bar).__name__ == "tqdm" or "tqdm" in type(bar).__module__
    bar.close()


def test_a_run_with_design_workers_ends_without_resource_warnings(tmp_path):
    """The console script ends with ``os._exit``: the loky workers and joblib's memmapping
    folder are cleaned up before it, so loky's resource tracker has nothing to warn about."""
    proc = ddism_lab(
        tmp_path, "experiment=smoke", "parallel.n_jobs=2", "parallel.shard_size=4", "sim=none"
    )
    assert proc.returncode == 0, proc.stderr
    assert "leaked" not in proc.stderr and "UserWarning" not in proc.stderr, proc.stderr
