"""Fault injection: bad configs, signals at random points, concurrent runs and sweeps.

Every run folder must end COMPLETE, FAILED (with the reason), or incomplete with every file on
disk parseable; nothing a finished stage wrote is lost; nothing hangs; the exit code says which
kind of failure it was (:class:`ddism_lab.cli.Exit`).

The bad configs run in-process (``ddism_lab.cli.main(argv)``), so the default subset stays fast;
the signal tests at random points of the design, the simulation and the figures are
``@pytest.mark.slow`` except one SIGINT and one SIGKILL during the design.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddism_lab.cli import Exit, main

SMOKE = ["experiment=smoke", "sim.enabled=false"]

# (override(s), text the one-line message must contain, exit code, found by the job)
# True: Hydra composed the config and the job's validation refused it; False: refused while
# composing (unknown option, wrong type, null group, parse error), before Hydra runs. Either way
# the run's folder gets FAILED.
BAD: list[tuple[str, str, int, bool]] = [
    # composition: unknown options, null groups, wrong types, parse errors
    ("topology=hypercube", "topology=hypercube", Exit.CONFIG, False),
    ("experiment=missing_one", "experiment=missing_one", Exit.CONFIG, False),
    ("topology=null", "topology=null", Exit.CONFIG, False),
    ("experiment=null", "experiment=null", Exit.CONFIG, False),
    ("plant=null", "plant=null", Exit.CONFIG, False),
    ("dictionary=null", "dictionary=null", Exit.CONFIG, False),
    ("design=null", "design=null", Exit.CONFIG, False),
    ("parallel=mpi", "parallel=mpi", Exit.CONFIG, False),
    ("design.kappa=abc", "design.kappa", Exit.CONFIG, False),
    ("data.T=abc", "data.T", Exit.CONFIG, False),
    ("data.T=10.5", "data.T", Exit.CONFIG, False),
    ("data.T=null", "data.T", Exit.CONFIG, False),
    ("seed=x", "seed", Exit.CONFIG, False),
    ("parallel.n_jobs=two", "parallel.n_jobs", Exit.CONFIG, False),
    ("resume=maybe", "resume", Exit.CONFIG, False),
    ("design.kapa=1", "kapa", Exit.CONFIG, False),
    ("ism.c_rul=fixed", "c_rul", Exit.CONFIG, False),
    ("design.max_rounds=[1]", "design.max_rounds", Exit.CONFIG, False),
    ("data.T=[", "data.T=[", Exit.CONFIG, False),
    # validation: closed schemas (also against +), with a did-you-mean hint
    ("+design.kapa=1", "design.kapa", Exit.CONFIG, True),
    ("+data.tua=0.1", "data.tua", Exit.CONFIG, True),
    ("+ism.foo=1", "ism.foo", Exit.CONFIG, True),
    ("+parallel.njobs=2", "parallel.njobs", Exit.CONFIG, True),
    ("+paths.out=x", "paths.out", Exit.CONFIG, True),
    ("+topology.size=3", "topology.size", Exit.CONFIG, True),
    ("+plant.g=[0]", "plant.g", Exit.CONFIG, True),
    ("+sed=1", "sed", Exit.CONFIG, True),
    ("+logger.foo=1", "logger", Exit.CONFIG, True),
    ("+dictionary.foo=1", "dictionary.foo", Exit.CONFIG, True),
    # validation: shapes, types, NaN/inf in every matrix
    ("plant.B=5", "plant.B", Exit.CONFIG, True),
    ("plant.B=[[0],[nan]]", "plant.B", Exit.CONFIG, True),
    ("plant.B=[[0],[inf]]", "plant.B", Exit.CONFIG, True),
    ("plant.B=[[0,1,2]]", "plant.B", Exit.CONFIG, True),
    ("plant.f=5", "plant.f", Exit.CONFIG, True),
    ("plant.f=[x1+,x2]", "plant.f", Exit.CONFIG, True),
    ("plant.f=[y1,x2]", "plant.f", Exit.CONFIG, True),
    ("plant.gamma_bound=-1", "plant.gamma_bound", Exit.CONFIG, True),
    ("plant.gamma_bound=nan", "plant.gamma_bound", Exit.CONFIG, True),
    ("ism.C=[1,1]", "ism.C", Exit.CONFIG, True),
    ("ism.C=[[nan,1]]", "ism.C", Exit.CONFIG, True),
    ("ism.C=[[1,inf]]", "ism.C", Exit.CONFIG, True),
    ("ism.C=[[1,1,1]]", "ism.c_rule", Exit.CONFIG, True),
    ("ism.c_rule=foo", "ism.c_rule", Exit.CONFIG, True),
    ("topology.pattern=[[0,nan],[1,0]]", "topology.pattern", Exit.CONFIG, True),
    ("topology.pattern=[[1,0,0]]", "topology.pattern", Exit.CONFIG, True),
    ("topology.weight=nan", "topology.weight", Exit.CONFIG, True),
    ("topology.name=hypercube", "topology.name", Exit.CONFIG, True),
    ("topology.n_subsystems=0", "topology.n_subsystems", Exit.CONFIG, True),
    ("design.kappa=0", "design.kappa", Exit.CONFIG, True),
    ("design.kappa=inf", "design.kappa", Exit.CONFIG, True),
    ("design.mu=-1", "design.mu", Exit.CONFIG, True),
    ("design.formulation=dual", "design.formulation", Exit.CONFIG, True),
    ("design.objective=min_time", "design.objective", Exit.CONFIG, True),
    ("data.T=-1", "data.T", Exit.CONFIG, True),
    ("data.tau=0", "data.tau", Exit.CONFIG, True),
    ("data.tau=nan", "data.tau", Exit.CONFIG, True),
    ("data.excitation=chirp", "data.excitation", Exit.CONFIG, True),
    ("dictionary.kind=poly", "dictionary.kind", Exit.CONFIG, True),
    ("parallel.n_jobs=0", "parallel.n_jobs", Exit.CONFIG, True),
    ("parallel.n_jobs=-100", "parallel.n_jobs", Exit.CONFIG, True),
    ("parallel.backend=mpi", "parallel.backend", Exit.CONFIG, True),
    ("parallel.shard_size=0", "parallel.shard_size", Exit.CONFIG, True),
    ("logger.kind=foo", "logger.kind", Exit.CONFIG, True),
    # the simulator's step against its horizons
    ("sim.enabled=true sim.dt=1", "sim.dt", Exit.CONFIG, True),
    ("sim.enabled=true ++sim.control_period=1", "sim.control_period", Exit.CONFIG, True),
    ("sim.enabled=true ++sim.integrator=leapfrog", "sim.integrator", Exit.CONFIG, True),
    # sizes that cannot fit: refused up front with the estimate
    ("topology.n_subsystems=100000000000", "topology.n_subsystems", Exit.TOO_LARGE, True),
    ("data.T=1000000000", "data.T", Exit.TOO_LARGE, True),
]


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("DDISM_ROOT", str(tmp_path))
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    return tmp_path


def _folders(root: Path) -> list[Path]:
    return sorted({p.parent for p in (root / "outputs").rglob(".hydra")})


def test_the_list_is_long_enough():
    assert len(BAD) >= 50
    assert len({b[0] for b in BAD}) == len(BAD)


@pytest.fixture(scope="module")
def smoke_cfg():
    """The smoke experiment composed once (the validation cases apply their overrides to it)."""
    from ddism_lab.config import compose

    return compose(SMOKE)


def _apply(cfg, overrides: list[str]):
    """A copy of ``cfg`` with Hydra's own override application (as the CLI's composition)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    ConfigLoaderImpl._apply_overrides_to_config(
        OverridesParser.create().parse_overrides(overrides), cfg
    )
    return cfg


def _assert_one_line(err: str, key: str) -> None:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("ddism-lab:")]
    assert len(lines) == 1, err
    assert key in lines[0], lines[0]
    assert "Traceback" not in err


COMPOSITION = [b for b in BAD if not b[3]]
VALIDATION = [b for b in BAD if b[3]]


@pytest.mark.parametrize("override, key, code, folder", COMPOSITION, ids=[b[0] for b in COMPOSITION])
def test_composition_error_is_refused_and_marked(root, capsys, override, key, code, folder):
    """Through the CLI's main (in-process): one line, exit code 2, the folder gets FAILED."""
    with pytest.raises(SystemExit) as info:
        main([*SMOKE, *override.split(" ")])
    assert info.value.code == code
    _assert_one_line(capsys.readouterr().err, key)
    (failed,) = (root / "outputs").rglob("FAILED")
    text = failed.read_text()
    assert key in text.splitlines()[0] and f"exit code {int(code)}" in text
    assert [p.name for p in failed.parent.iterdir()] == ["FAILED"]  # nothing was designed
    from ddism_lab.tables import load_run

    assert load_run(failed.parent)["status"] == "failed"


@pytest.mark.parametrize("override, key, code, folder", VALIDATION, ids=[b[0] for b in VALIDATION])
def test_validation_error_marks_the_folder_failed(tmp_path, capsys, smoke_cfg, override, key,
                                                  code, folder):
    """The job (``run_job``) on the composed config: one line, the exit code, FAILED."""
    from ddism_lab.cli import run_job

    try:
        cfg = _apply(smoke_cfg, override.split(" "))
    except Exception as exc:  # noqa: BLE001 - the schema refused it while composing
        pytest.fail(f"{override} was expected to compose, got {exc}")
    out = tmp_path / "run"
    out.mkdir()
    with pytest.raises(SystemExit) as info:
        run_job(cfg, out)
    assert info.value.code == code
    _assert_one_line(capsys.readouterr().err, key)
    failed = (out / "FAILED").read_text()
    assert key in failed.splitlines()[0] and f"exit code {int(code)}" in failed
    assert not (out / "COMPLETE").exists() and not (out / "metrics.json").exists()


@pytest.mark.parametrize("override, key, code", [
    ("+design.kapa=1", "design.kapa", Exit.CONFIG),
    ("plant.B=5", "plant.B", Exit.CONFIG),
    ("data.T=1000000000", "data.T", Exit.TOO_LARGE),
])
def test_validation_error_through_main(root, capsys, override, key, code):
    """The same path end to end through Hydra (in-process): the run folder gets FAILED."""
    with pytest.raises(SystemExit) as info:
        main([*SMOKE, override])
    assert info.value.code == code
    _assert_one_line(capsys.readouterr().err, key)
    (run,) = _folders(root)
    assert key in (run / "FAILED").read_text().splitlines()[0]
    assert "Traceback" in (run / "ddism_lab.log").read_text()  # the traceback is in the log


def test_edge_list_with_a_nan_weight(root, capsys, tmp_path):
    edges = tmp_path / "edges.csv"
    edges.write_text("i,j,weight\n0,1,0.01\n1,2,nan\n2,0,0.01\n")
    with pytest.raises(SystemExit) as info:
        main([*SMOKE, "topology=edge_list", "topology.n_subsystems=3",
              f"topology.params.path={edges}"])
    assert info.value.code == Exit.CONFIG
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "weight" in line and ("nan" in line.lower() or "finite" in line)


def test_n_jobs_beyond_the_cores_is_clipped_with_a_warning(root, capsys):
    main([*SMOKE, "parallel.n_jobs=1000"])
    (run,) = _folders(root)
    assert (run / "COMPLETE").is_file()
    m = json.loads((run / "metrics.json").read_text())
    from ddism_lab.parallel import available_cpus

    assert m["parallel"]["n_jobs"] == available_cpus()
    assert "parallel.n_jobs=1000 exceeds" in (run / "ddism_lab.log").read_text()


def test_complete_is_the_last_artefact(root):
    main(SMOKE)
    (run,) = _folders(root)
    files = [p for p in run.rglob("*") if p.is_file()]
    newest = max(files, key=lambda p: p.stat().st_mtime_ns)
    assert newest.name in ("COMPLETE", "ddism_lab.log")
    assert (run / "COMPLETE").stat().st_mtime_ns >= (run / "timings.json").stat().st_mtime_ns
    for name in ("metrics.json", "timings.json"):  # strict JSON
        json.loads((run / name).read_text(), parse_constant=_refuse)


def _refuse(name: str):
    raise ValueError(f"non-strict JSON constant {name}")


# ------------------------------------------------------------------------------ subprocesses
def _env(root: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["DDISM_ROOT"] = str(root)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parent.parent)
    return env


def _launch(root: Path, *args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ddism_lab", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(root),
        start_new_session=True,
        **kw,
    )


def _check_folder(run: Path, killed: bool = False) -> str:
    """COMPLETE, FAILED or incomplete; every file on disk parseable.

    ``killed`` (SIGKILL): a writer's temporary file may be left (the file it was replacing
    is intact); any other ending leaves none.
    """
    for p in run.rglob("*"):
        if not p.is_file() or p.stat().st_size == 0 and p.suffix in (".json", ".yaml"):
            continue
        if p.name.endswith(".tmp"):
            assert killed, f"a temporary file was left: {p}"
            continue
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".yaml":
            from omegaconf import OmegaConf

            OmegaConf.load(p)
        elif p.suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.read_table(p)
    if (run / "COMPLETE").exists():
        assert not (run / "FAILED").exists()
        for name in ("config.yaml", "metrics.json", "design.parquet", "timings.json"):
            assert (run / name).is_file(), name
        return "complete"
    if (run / "FAILED").exists():
        return "failed"
    return "incomplete"


def test_concurrent_runs_and_sweeps_never_share_a_folder(tmp_path):
    """Two single runs and two sweeps started together from one directory."""
    procs = [_launch(tmp_path, *SMOKE, f"seed={s}") for s in (1, 2)]
    procs += [_launch(tmp_path, "-m", *SMOKE, f"seed={s},{s + 10}") for s in (4, 5)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    runs = sorted((tmp_path / "outputs" / "runs" / "smoke").iterdir())
    sweeps = sorted((tmp_path / "outputs" / "multirun").iterdir())
    assert len(runs) == 2 and len(sweeps) == 2
    seeds = []
    for run in runs + [j for s in sweeps for j in s.iterdir() if j.is_dir()]:
        assert _check_folder(run) == "complete"
        m = json.loads((run / "metrics.json").read_text())
        stored = (run / ".hydra" / "overrides.yaml").read_text()
        assert f"seed={m['seed']}" in stored
        seeds.append(m["seed"])
    assert sorted(seeds) == [1, 2, 4, 5, 14, 15]


def _signal_run(tmp_path: Path, sig: int, stage: str, delay: float, extra: list[str]):
    run = tmp_path / f"run_{stage}_{sig}"
    args = {
        "design": ["experiment=paper_binary_tree", "sim.enabled=false", "parallel.n_jobs=2"],
        "sim": ["experiment=smoke", "sim.scenarios.0.horizon=30", "sim.scenarios.1.horizon=30"],
        "figures": ["experiment=smoke"],
    }[stage]
    p = _launch(tmp_path, *args, *extra, f"hydra.run.dir={run}")
    import psutil

    deadline = time.monotonic() + 120
    while not (run / "config.yaml").exists() and time.monotonic() < deadline:
        if p.poll() is not None:
            break
        time.sleep(0.02)
    if stage == "design" and delay < 0:  # once the shard workers are up (SIGINT theirs to ignore)
        t_wait = time.monotonic() + 60
        while time.monotonic() < t_wait and p.poll() is None and not _workers_ready(p.pid):
            time.sleep(0.05)
    time.sleep(max(delay, 0.0))
    try:
        kids = psutil.Process(p.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        kids = []
    if p.poll() is None:
        os.killpg(p.pid, sig) if sig == signal.SIGINT else os.kill(p.pid, sig)
    try:
        _, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"{stage}: the run did not end within 60 s of signal {sig}")
    t_end = time.monotonic() + 15
    while time.monotonic() < t_end and any(_alive(k) for k in kids):
        time.sleep(0.2)
    assert not [k.pid for k in kids if _alive(k)], "worker processes outlived their parent"
    return run, p.returncode, err


def _workers_ready(pid: int) -> bool:
    """The run's loky workers exist and ignore SIGINT (their initializer ran)."""
    import psutil

    try:
        workers = [c for c in psutil.Process(pid).children() if "loky" in " ".join(c.cmdline())
                   and "resource_tracker" not in " ".join(c.cmdline())]
        masks = [Path(f"/proc/{c.pid}/status").read_text() for c in workers]
    except (psutil.Error, OSError):
        return False
    ign = [int(ln.split()[1], 16) for m in masks for ln in m.splitlines() if ln.startswith("SigIgn")]
    return len(workers) >= 2 and len(ign) == len(workers) and all(v & 2 for v in ign)


def _alive(proc) -> bool:
    import psutil

    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_sigint_during_the_design_marks_interrupted(tmp_path):
    """Ctrl-C (to the whole process group, as a terminal sends it) while shards run.

    Known limit: a Ctrl-C in the second or so while loky workers are still importing can print
    their own KeyboardInterrupt tracebacks; the run is marked the same way.
    """
    run, code, err = _signal_run(tmp_path, signal.SIGINT, "design", -1.0, [])
    assert code == Exit.INTERRUPTED, err
    assert (run / "FAILED").read_text().splitlines()[0] == "interrupted"
    lines = [ln for ln in err.splitlines() if ln.startswith("ddism-lab:")]
    assert lines == [f"ddism-lab: interrupted [{run}]"]
    assert "Traceback" not in err
    assert _check_folder(run) == "failed"


def test_sigkill_during_the_design_leaves_no_worker(tmp_path):
    run, code, _ = _signal_run(tmp_path, signal.SIGKILL, "design", 1.0, [])
    assert code == -signal.SIGKILL
    assert _check_folder(run, killed=True) == "incomplete"


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["design", "sim", "figures"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_signal_at_a_random_point(tmp_path, stage, sig):
    delay = random.Random(f"{stage}{sig}").uniform(0.0, 4.0)
    run, code, err = _signal_run(tmp_path, sig, stage, delay, [])
    state = _check_folder(run, killed=sig == signal.SIGKILL)
    if state == "complete":  # the run finished before the signal
        assert code == 0
        return
    if sig == signal.SIGKILL:
        assert state == "incomplete" and code == -signal.SIGKILL
    else:
        expected = Exit.INTERRUPTED if sig == signal.SIGINT else Exit.TERMINATED
        assert code == expected, err
        assert state == "failed"
        lines = [ln for ln in err.splitlines() if ln.startswith("ddism-lab:")]
        assert len(lines) == 1 and ("interrupted" in lines[0] or "SIGTERM" in lines[0]), err
        # known limit: worker processes still starting (simulation scenarios) may print their
        # own KeyboardInterrupt traceback; the run's process prints none
        assert "ddism_lab/cli.py" not in err and "hydra/_internal" not in err
    if (run / "design.parquet").exists():  # what a finished stage wrote is kept
        import pyarrow.parquet as pq

        assert pq.read_table(run / "design.parquet").num_rows > 0


@pytest.mark.slow
def test_sweep_with_a_failing_job_goes_on_and_exits_with_its_code(tmp_path):
    sweep = tmp_path / "sweep"
    p = _launch(tmp_path, "-m", *SMOKE, "design.kappa=1,-1", f"hydra.sweep.dir={sweep}")
    _, err = p.communicate(timeout=300)
    assert p.returncode == Exit.CONFIG, err
    assert _check_folder(sweep / "0") == "complete"
    assert _check_folder(sweep / "1") == "failed"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_signal_with_scenario_workers(tmp_path, sig):
    """sim.n_jobs=2: the scenario workers start with the run (one compiles the kernel while
    the design runs); a signal at any point ends them all and marks the run as usual."""
    delay = random.Random(f"workers{sig}").uniform(0.5, 4.0)
    long = ["sim.n_jobs=2", "sim.scenarios.0.horizon=3000", "sim.scenarios.1.horizon=3000"]
    run, code, err = _signal_run(tmp_path, sig, "sim", delay, long)
    state = _check_folder(run, killed=sig == signal.SIGKILL)
    if sig == signal.SIGKILL:
        assert state == "incomplete" and code == -signal.SIGKILL
    else:
        assert code == Exit.INTERRUPTED, err
        assert state == "failed"
        lines = [ln for ln in err.splitlines() if ln.startswith("ddism-lab:")]
        assert len(lines) == 1 and "interrupted" in lines[0], err
        assert "Traceback" not in err, err
