"""Scaling study: the paper's ring network from N = 1e3 to 1e6 subsystems (design and simulation).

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

The simulator is off in the design study. Arguments after ``--`` are passed to every job as
Hydra overrides. Each design job is also sampled from outside (psutil, every 0.5 s, the job and
all its worker processes): ``outer peak RSS (MB)`` and the 1-minute load average at its start and
end (the machine is shared, so wall times are only comparable at similar load). The per-stage
columns are the time summed over subsystems per subsystem (us): flat in N means linear cost.

Two more parts (each alone, or together with ``--design``)::

    python experiments/scaling.py --sim                 # simulate N = 1e4, 1e5 for 1 s, one core
    python experiments/scaling.py --cold                # first `ddism-lab` on a fresh machine
    python experiments/scaling.py --sizes 1000000 -- ism.region=0 parallel.n_jobs=2

``--sim`` designs the paper ring (N = 2000) in this process, tiles its controllers over a ring of
each size in ``--sim-sizes`` (the simulated dynamics and coupling are those of the larger ring;
what the design of a larger ring would change is only which of the ~2000 distinct controllers a
subsystem gets) and simulates the ISM scenario from [-1, 1] for ``--horizon`` s at dt = 1e-4 on
one thread with the default recording (10 representatives, every 10th step), reporting the
wall time, the kernel's subsystem-steps/s and the peak RSS above the RSS before the run.

``--cold`` runs the default experiment (``ddism-lab`` with no overrides but the run dir) once
with empty numba / kernel / matplotlib caches (``NUMBA_CACHE_DIR``, ``DDISM_LAB_KERNEL_CACHE`` and
``MPLCONFIGDIR`` pointed at new temporary folders, so nothing shared is deleted), then once more
warm, and reports both wall times and where the time went (the run log's timestamps
of the design, the kernel compile and the scenarios). The kernel compiles in a scenario worker
while the design runs; "kernel compile after the design end" is the part of it that delays the
scenarios. ``--cold-repeat K`` repeats the cold/warm pair K times (medians in the table).
The installed packages keep their bytecode: ``pip install`` writes it, so a fresh machine has it.
``--cold-bytecode`` also points ``PYTHONPYCACHEPREFIX`` at an empty folder (the study's setting
until 2026-12-22). Where ``PYTHONDONTWRITEBYTECODE`` is set, as in this project's sessions, the
folder then stays empty, and every import of every process compiles from source, warm runs
included (measured: 4.8-5.2 s instead of 1.5 s to import ddism_lab.cli, cvxpy and numba; the
default run 21-25 s instead of 12-13 s warm).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import REPO, Job, output_root, split_overrides

SIZES = (1000, 3000, 10000, 30000, 100000)


def sampled_job(
    *overrides: str, env: dict | None = None, interval: float = 0.5, cwd: Path = REPO
) -> tuple[Job, dict]:
    """Run ``python -m ddism_lab overrides...`` and sample its RSS (with every descendant) and
    the load average from outside; returns the job and ``{peak_rss_mb, load_start, load_end,
    cpu_s}`` (``cpu_s``: CPU time of the job and all its workers, as last sampled)."""
    import psutil

    args = [sys.executable, "-m", "ddism_lab", *overrides]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    cpu_seen: dict[int, float] = {}  # CPU time of every descendant, at its last sample
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        proc = subprocess.Popen(args, stdout=fo, stderr=fe, text=True, cwd=cwd, env=env)
        peak = 0
        root = psutil.Process(proc.pid)
        while proc.poll() is None:
            try:
                procs = [root, *root.children(recursive=True)]
                total = 0
                for q in procs:
                    try:
                        total += q.memory_info().rss
                        ct = q.cpu_times()
                        cpu_seen[q.pid] = ct.user + ct.system
                    except psutil.Error:
                        pass
                peak = max(peak, total)
            except psutil.Error:
                pass
            time.sleep(interval)
        wall = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        job = Job(list(overrides), proc.returncode, wall, fo.read(), fe.read())
    # sampled: a process's last slice before it ends (< interval) is missed
    cpu = sum(cpu_seen.values())
    return job, {
        "peak_rss_mb": peak / 2**20,
        "load_start": load0,
        "load_end": os.getloadavg()[0],
        "cpu_s": cpu,
    }


def study(out: Path, sizes: tuple[int, ...], *, resume: bool, overrides: list[str]) -> pd.DataFrame:
    """Run the ring at every size and gather one row per size."""
    rows = []
    for N in sizes:
        run = out / f"N{N}"
        job, outer = sampled_job(
            "experiment=paper_ring",
            f"topology.n_subsystems={N}",
            f"hydra.run.dir={run}",
            f"resume={str(resume).lower()}",
            "sim=none",
            "parallel.progress=false",
            *overrides,
        )
        print(
            f"[{job.wall_s:7.1f} s] N={N}: {job.last_line} (outer peak RSS"
            f" {outer['peak_rss_mb']:.0f} MB, load {outer['load_start']:.1f}->"
            f"{outer['load_end']:.1f})",
            flush=True,
        )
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
                "outer peak RSS (MB)": outer["peak_rss_mb"],
                "load avg start": outer["load_start"],
                "load avg end": outer["load_end"],
                "certified": m.get("certified"),
                "kappa": m.get("kappa"),
                "round sizes": ",".join(str(r["n_attempted"]) for r in m.get("rounds") or []),
            }
        )
        for stage, sec in (m.get("stage_s") or {}).items():
            row[f"{stage} (us/subsystem)"] = 1e6 * sec / N
        rows.append(row)
    return pd.DataFrame(rows)


class _SelfPeak:
    """Peak RSS of this process alone (the simulation runs in it), sampled every 20 ms."""

    def __enter__(self) -> _SelfPeak:
        import psutil

        self._proc = psutil.Process()
        self.peak = self._proc.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, self._proc.memory_info().rss)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._proc.memory_info().rss)


def sim_study(sizes: tuple[int, ...], *, horizon: float, overrides: list[str]) -> pd.DataFrame:
    """Simulate the tiled paper ring at every size for ``horizon`` s on one thread."""
    import warnings

    from hydra import compose, initialize_config_dir

    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.metrics import rss_bytes
    from ddism_lab.network import Network
    from ddism_lab.pipeline import run
    from ddism_lab.simulate import simulate
    from ddism_lab.topology import ring

    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=["experiment=paper_ring", "parallel.progress=false", "sim=none", *overrides],
        )
    t0 = time.perf_counter()
    res = run(cfg)
    print(
        f"designed the paper ring N={res.network.n_subsystems} in {time.perf_counter() - t0:.1f} s"
    )
    try:  # the design's worker processes are not part of the simulation's memory
        from joblib.externals.loky import get_reusable_executor

        get_reusable_executor().shutdown(wait=True)
    except Exception:  # noqa: BLE001 - only a measurement nicety
        pass
    net0, b0 = res.network, res.block
    with warnings.catch_warnings():  # load the kernel first: the rows' memory is the run's own
        warnings.simplefilter("ignore")
        simulate(net0, b0, scenario="ism", x0=1.0, horizon=0.01, threads=1)
    rows = []
    for N in sizes:
        net = Network(net0.plant, net0.dictionary, ring(N, 0.01), net0.pattern)
        reps = -(-N // len(b0))
        n, m, z = net.n_states, net.plant.n_inputs, net.dictionary.n_features
        block = DesignBlock.empty(np.arange(N), n, m, z)
        for name in ("K", "F", "C", "P", "B_hat"):
            getattr(block, name)[:] = np.tile(getattr(b0, name), (reps, 1, 1))[:N]
        block.scalars["Theta"][:] = np.tile(b0.scalars["Theta"], reps)[:N]
        rss_before = rss_bytes(include_children=False)
        load0 = os.getloadavg()[0]
        cpu0 = time.process_time()
        with warnings.catch_warnings(), _SelfPeak() as mem:
            warnings.simplefilter("ignore")
            r = simulate(net, block, scenario="ism", x0=1.0, horizon=horizon, threads=1)
        cpu = time.process_time() - cpu0
        mt = r.metrics
        rows.append(
            {
                "N": N,
                "horizon (s)": horizon,
                "steps": mt["steps"],
                "wall (s)": mt["wall_s"],
                "of which compile/load (s)": mt["compile_s"],
                "CPU (s)": cpu,
                "subsystem-steps/s": mt["subsystem_steps_per_s"],
                "RSS before (MB)": rss_before / 2**20,
                "peak RSS (MB)": mem.peak / 2**20,
                "peak RSS above before (MB)": (mem.peak - rss_before) / 2**20,
                "bytes/subsystem": (mem.peak - rss_before) / N,
                "load avg start": load0,
                "load avg end": os.getloadavg()[0],
                "status": mt["status"],
            }
        )
        print(
            f"  N={N}: {mt['wall_s']:.1f} s wall ({mt['compile_s']:.2f} s compile/load),"
            f" {mt['subsystem_steps_per_s']:.3g} subsystem-steps/s, +{rows[-1]['peak RSS above before (MB)']:.0f}"
            f" MB, status {mt['status']}, load {load0:.1f}",
            flush=True,
        )
        del net, block, r
    return pd.DataFrame(rows)


_STAMP = re.compile(r"^\[?(\d{4}-\d\d-\d\d[ T]\d\d:\d\d:\d\d[,.]\d+)")


def _log_timeline(log: Path, t_start: float) -> list[str]:
    """The run log's lines with their time since the process started (s)."""
    from datetime import datetime

    out = []
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return out
    for ln in lines:
        mt = _STAMP.match(ln)
        if not mt:
            continue
        stamp = datetime.fromisoformat(mt.group(1).replace(",", ".")).timestamp()
        msg = re.sub(r"^\]?(\[[^]]*\])*\s*-?\s*", "", ln[mt.end() :])
        out.append(f"{stamp - t_start:7.1f} s  {msg.strip()[:150]}")
    return out


def cold_breakdown(run: Path, t_start: float, wall: float) -> dict:
    """Where the wall time of one finished run went (s), from its timings, metrics and log."""
    from datetime import datetime

    def stamp(pattern: str) -> float | None:
        for ln in (run / "ddism_lab.log").read_text().splitlines():
            mt = _STAMP.match(ln)
            if mt and re.search(pattern, ln):
                return datetime.fromisoformat(mt.group(1).replace(",", ".")).timestamp() - t_start
        return None

    tm = json.loads((run / "timings.json").read_text())
    m = json.loads((run / "metrics.json").read_text())
    done = (run / "COMPLETE").stat().st_mtime - t_start
    job0 = done - tm["job_wall_s"]  # the pipeline's clock starts after the imports
    design_end = job0 + tm["design_wall_s"]
    c0, c1 = stamp(r"compiling the simulation kernel"), stamp(r"compiled the simulation kernel")
    s_end = stamp(r"\bsim \S+: final")
    sc = (m.get("sim") or {}).get("scenarios") or {}
    compiled = c0 is not None and c1 is not None
    # the kernel is ready when the compile ends (or, warm, at the design's end); only the part
    # of the compile after the design's end delays the scenarios
    ready = max(design_end, c1) if compiled else design_end
    out = {
        "start-up and imports": job0,
        "design": tm["design_wall_s"],
        "design end -> kernel": max(0.0, c0 - design_end) if c0 is not None else 0.0,
        "kernel compile": (c1 - c0) if compiled else 0.0,
        "kernel compile after the design end": (c1 - max(c0, design_end)) if compiled else 0.0,
        "scenarios (parallel processes)": (s_end - ready) if s_end else None,
        "longest scenario (inside its process)": max((v["wall_s"] for v in sc.values()), default=0),
        "figures and artefacts": done - (s_end or design_end),
        "exit after COMPLETE": wall - done,
    }
    return {k: (round(v, 1) if v is not None else None) for k, v in out.items()}


def cold_study(
    out: Path,
    overrides: list[str],
    *,
    repeat: int = 1,
    against: Path | None = None,
    bytecode: bool = False,
) -> pd.DataFrame:
    """The default experiment, once with empty caches and once warm, with the log's timeline.

    ``repeat`` pairs (each with new empty caches); ``against`` another checkout of the project
    (e.g. a worktree of main) run the same way, interleaved with this one (its rows are
    labelled ``base``), so both are measured at the same load. ``bytecode`` empties the
    bytecode cache too (``PYTHONPYCACHEPREFIX``; see the module docstring).
    """
    checkouts = [("this", REPO)] + ([("base", Path(against).resolve())] if against else [])
    rows = []
    for rep in range(repeat):
        for who, root in checkouts if rep % 2 == 0 else checkouts[::-1]:
            rows += _cold_pair(out / f"{who}{rep}", overrides, who, root, bytecode=bytecode)
    df = pd.DataFrame(rows)
    if repeat > 1 or against:
        num = [c for c in df.columns if c not in ("checkout", "run", "kernel compiles (s)")]
        med = df.groupby(["checkout", "run"], sort=False)[num].median().reset_index()
        med.insert(2, "runs", df.groupby(["checkout", "run"], sort=False).size().values)
        print("\nmedians:\n" + med.to_markdown(index=False, floatfmt=".4g"))
    return df


def _cold_pair(
    out: Path, overrides: list[str], who: str, root: Path, *, bytecode: bool = False
) -> list[dict]:
    fresh = Path(tempfile.mkdtemp(prefix="ddism_cold_"))
    env = dict(os.environ)
    env.update(
        NUMBA_CACHE_DIR=str(fresh / "numba"),
        DDISM_LAB_KERNEL_CACHE=str(fresh / "kernels"),
        MPLCONFIGDIR=str(fresh / "matplotlib"),
        PYTHONPATH=str(root),
    )
    if bytecode:
        env["PYTHONPYCACHEPREFIX"] = str(fresh / "pyc")
    rows = []
    for label in ("cold", "warm"):
        run = out / label
        shutil.rmtree(run, ignore_errors=True)  # a reused folder would append to its old log
        t_start = time.time()
        job, outer = sampled_job(
            f"hydra.run.dir={run}", *overrides, env=env, cwd=root, interval=0.2
        )
        print(
            f"[{job.wall_s:7.1f} s, CPU {outer['cpu_s']:.1f} s] {who} {label}: {job.last_line} (peak RSS"
            f" {outer['peak_rss_mb']:.0f} MB, load {outer['load_start']:.1f}->"
            f"{outer['load_end']:.1f})",
            flush=True,
        )
        timeline = _log_timeline(run / "ddism_lab.log", t_start)
        (out / f"{label}_timeline.txt").write_text("\n".join(timeline) + "\n")
        for ln in timeline:
            if re.search(r"compil|design|scenario|simulat|wrote|written|kernel", ln, re.I):
                print("   ", ln)
        try:
            parts = cold_breakdown(run, t_start, job.wall_s)
        except (OSError, ValueError, KeyError) as err:
            parts = {"breakdown": f"unavailable: {err}"}
        for k, v in parts.items():
            print(f"    {k:<40} {v}")
        compiles = [
            float(x)
            for x in re.findall(
                r"compiled the simulation kernel \S+ in ([\d.]+) s",
                (run / "ddism_lab.log").read_text() if (run / "ddism_lab.log").exists() else "",
            )
        ]
        rows.append(
            {
                "checkout": who,
                "run": label,
                "wall (s)": job.wall_s,
                "CPU (s)": outer["cpu_s"],
                "returncode": job.returncode,
                "kernel compiles (s)": ",".join(f"{c:.1f}" for c in compiles),
                "peak RSS (MB)": outer["peak_rss_mb"],
                "load avg start": outer["load_start"],
                "load avg end": outer["load_end"],
                **{f"{k} (s)": v for k, v in parts.items()},
            }
        )
    return rows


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
    p.add_argument("--design", action="store_true", help="the design study (default when alone)")
    p.add_argument("--sim", action="store_true", help="simulate the tiled ring (--sim-sizes)")
    p.add_argument("--sim-sizes", nargs="+", type=int, default=(10000, 100000))
    p.add_argument("--horizon", type=float, default=1.0, help="simulated seconds (--sim)")
    p.add_argument("--cold", action="store_true", help="first ddism-lab with empty caches")
    p.add_argument("--cold-repeat", type=int, default=1, help="cold/warm pairs (--cold)")
    p.add_argument(
        "--cold-against",
        type=Path,
        default=None,
        help="another checkout (e.g. a worktree of main) measured interleaved (--cold)",
    )
    p.add_argument(
        "--cold-bytecode",
        action="store_true",
        help="empty the bytecode cache too (PYTHONPYCACHEPREFIX; see the module docstring)",
    )
    args = p.parse_args(argv)
    out = (args.out or output_root() / "scaling").resolve()
    out.mkdir(parents=True, exist_ok=True)
    ok = True
    if args.sim:
        df = sim_study(tuple(args.sim_sizes), horizon=args.horizon, overrides=overrides)
        df.to_csv(out / "scaling_sim.csv", index=False)
        print("\n" + df.to_markdown(index=False, floatfmt=".4g"))
    if args.cold:
        df = cold_study(
            out / "cold",
            overrides,
            repeat=args.cold_repeat,
            against=args.cold_against,
            bytecode=args.cold_bytecode,
        )
        df.to_csv(out / "scaling_cold.csv", index=False)
        print("\n" + df.to_markdown(index=False, floatfmt=".4g"))
        ok = ok and bool((df["returncode"] == 0).all())
    if (args.sim or args.cold) and not args.design:
        return 0 if ok else 1
    df = study(out, tuple(args.sizes), resume=args.resume, overrides=overrides)
    df.to_csv(out / "scaling.csv", index=False)
    (out / "scaling.md").write_text(df.to_markdown(index=False, floatfmt=".4g") + "\n")
    print()
    print(df.to_markdown(index=False, floatfmt=".4g"))
    plotted = _plot(df, out / "scaling.png")
    print(f"written: {out / 'scaling.csv'}, scaling.md" + (", scaling.png" if plotted else ""))
    return 0 if ok and (df["returncode"] == 0).all() else 1


if __name__ == "__main__":
    raise SystemExit(main())
