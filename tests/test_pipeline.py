"""The pipeline's stages on disk: a run killed (SIGKILL) at any point keeps what finished stages wrote.

Order of the artefacts: ``config.yaml`` (start), ``design.parquet`` and ``metrics.json`` with
``sim`` pending (design done), ``metrics.json`` with the scenarios (simulation done),
``figures/``, ``metrics.json`` with the figures and ``COMPLETE`` (run done).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml


def _command() -> list[str]:
    exe = shutil.which("ddism-lab")
    return [exe] if exe else [sys.executable, "-m", "ddism_lab"]


def _kill_when(tmp: Path, args: list[str], ready: Callable[[Path], bool], delay: float) -> Path:
    """Start a run, wait until ``ready(run_dir)``, wait ``delay`` s, SIGKILL its process group."""
    run = tmp / "run"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["DDISM_ROOT"] = str(tmp)
    proc = subprocess.Popen(
        [*_command(), *args, "logger=none", "parallel.progress=false", f"hydra.run.dir={run}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not ready(run):
            if proc.poll() is not None:
                raise AssertionError(f"the run ended first: {proc.stderr.read().decode()[-2000:]}")
            assert time.monotonic() < deadline, "the kill point was never reached"
            time.sleep(0.005)
        time.sleep(delay)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    return run


def _metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())  # parseable: written atomically


def _pending(run: Path) -> bool:
    try:
        return (run / "metrics.json").exists() and _metrics(run)["sim"]["status"] == "pending"
    except (ValueError, KeyError, TypeError):
        return False


def test_kill_during_the_design_keeps_the_config(tmp_path):
    run = _kill_when(
        tmp_path,
        ["experiment=paper_ring", "parallel=sequential", "sim.enabled=false"],
        lambda r: (r / "config.yaml").exists(),
        0.3,
    )
    assert yaml.safe_load((run / "config.yaml").read_text())["experiment_name"] == "paper_ring"
    assert not (run / "design.parquet").exists() and not (run / "metrics.json").exists()
    assert not (run / "COMPLETE").exists()


def test_kill_in_a_scenario_keeps_the_design_and_its_summary(tmp_path):
    run = _kill_when(
        tmp_path,
        [
            "experiment=smoke",
            "topology.n_subsystems=300",
            "sim.n_jobs=1",
            "sim.scenarios=[{name: ism, controller: ism, x0_box: 1.0, horizon: 600.0}]",
        ],
        _pending,
        0.5,
    )
    m = _metrics(run)
    assert m["sim"]["status"] == "pending" and m["certified"] and m["N"] == 300
    assert m["n_certified"] == 300 and m["classes"][0]["n_subsystems"] == 300
    table = pq.read_table(run / "design.parquet")
    assert table.num_rows == 300 and sorted(table.column("i").to_pylist()) == list(range(300))
    assert not (run / "COMPLETE").exists()


def test_kill_during_the_figures_keeps_the_scenarios(tmp_path):
    for _attempt in range(3):  # the figures take ~1 s; the kill lands inside them nearly always
        run = _kill_when(
            tmp_path / f"a{_attempt}",
            ["experiment=smoke", "sim.n_jobs=1"],
            lambda r: (r / "figures").exists(),
            0.0,
        )
        if not (run / "COMPLETE").exists():
            break
    else:
        pytest.fail("the run finished before the kill three times")
    m = _metrics(run)
    assert set(m["sim"]["scenarios"]) == {"iss_only", "ism"}
    assert all(sc["final_norm_inf"] >= 0 for sc in m["sim"]["scenarios"].values())
    assert m["sim"]["figures"] == []  # the figure stage had not finished
    assert pq.read_table(run / "design.parquet").num_rows == 8


def test_complete_run_lists_its_figures(tmp_path):
    from ddism_lab.pipeline import run as run_pipeline
    from ddism_lab.util import to_plain

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import compose

    cfg = to_plain(compose(["experiment=smoke", "sim.n_jobs=1", "logger=none",
                            "sim.figure_formats=[png]"]))  # fmt: skip
    res = run_pipeline(cfg, out_dir=tmp_path)
    m = _metrics(tmp_path)
    assert (tmp_path / "COMPLETE").exists() and m == json.loads(json.dumps(m))
    assert m["sim"]["figures"] and all(Path(p).exists() for p in m["sim"]["figures"])
    assert res.metrics["sim"]["figures"] == m["sim"]["figures"]


def test_scenario_workers_give_the_numbers_and_figures_of_one_process(tmp_path):
    """sim.n_jobs=2 (workers started before the design, figures and the equivalent check in
    them as each scenario ends) writes what sim.n_jobs=1 writes, in the same order."""
    from ddism_lab.pipeline import run as run_pipeline
    from ddism_lab.util import to_plain

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import compose

    timing = {"wall_s", "compile_s", "subsystem_steps_per_s", "loop_s", "n_jobs"}

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in timing}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x.replace(str(out), "<run>") if isinstance(x, str) else x

    got = {}
    for n_jobs in (1, 2):
        out = tmp_path / f"j{n_jobs}"
        cfg = to_plain(compose(["experiment=smoke", f"sim.n_jobs={n_jobs}", "logger=none",
                                "checks.equivalent=true", "checks.equivalent_horizon=0.2",
                                "sim.representatives=2"]))  # fmt: skip
        run_pipeline(cfg, out_dir=out)
        m = _metrics(out)
        assert m["sim"]["figures"] and all(Path(p).is_file() for p in m["sim"]["figures"])
        assert all(Path(p).is_file() for p in m["guarantees"]["equivalent"]["figure"])
        got[n_jobs] = strip({k: m[k] for k in ("sim", "guarantees")})
    assert got[1] == got[2]
    names = [Path(p).name for p in json.loads((tmp_path / "j2" / "metrics.json").read_text())
             ["sim"]["figures"]]  # fmt: skip
    assert names == ["iss_only_states.png", "ism_states.png", "ism_sliding.png", "lyapunov.png"]


def test_every_per_subsystem_field_of_the_design_block_is_reported():
    """A field the designer adds (array or scalar) reaches design.parquet and the extremes."""
    import dataclasses

    import numpy as np

    from ddism_lab.artefacts import design_table, extremes
    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.pipeline import run as run_pipeline

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import compose

    res = run_pipeline(compose(["experiment=smoke", "sim.enabled=false", "logger=none"]))
    b = res.block

    @dataclasses.dataclass
    class Wider(DesignBlock):
        fastest_mode: np.ndarray | None = None
        K_lin: np.ndarray | None = None

    w = Wider(**{f.name: getattr(b, f.name) for f in dataclasses.fields(b)})
    w.fastest_mode = -np.arange(1.0, len(b) + 1)
    w.K_lin = b.K[:, :, :2]
    w.scalars = {**b.scalars, "max_abs_K": np.abs(b.K).max(axis=(1, 2))}
    t = design_table(w, res.certificate).to_pydict()
    assert t["fastest_mode"] == w.fastest_mode.tolist()
    assert np.asarray(t["K_lin"]).shape == (8, 1, 2) and "F" in t and "ism_margin" in t
    ext = extremes([w])
    assert ext["fastest_mode"] == {"min": -8.0, "max": -1.0}
    assert ext["max_abs_K"]["max"] == float(np.abs(b.K).max())
    # and the run's own metrics carry the extremes per class and for the network
    assert res.metrics["extremes"]["Theta"] == res.metrics["classes"][0]["extremes"]["Theta"]
