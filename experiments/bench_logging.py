"""Benchmark: what do the recorders add to a simulation's wall time?

Target (the paper's fully connected N = 1000 network, 5 s at dt = 1e-4 = 50,000 steps, 10
representative subsystems plus the network aggregates): logging must add at most 20 % to the
simulation's wall time (~1.5-3 s).

Three measurements (the ``*_proc`` variants set ``logger.process: true``: the recorders run in a
child process; the others record in the simulating process, the default):

1. **Isolated**: the recorders alone on a synthetic stream of that size, chunked like the
   simulator (``--block-steps``), decimated by the simulator (``--decimate``, i.e.
   ``sim.decimate``). ``wall`` is construction to ``close()`` (the file complete on disk);
   ``blocking`` is the time the caller spends inside ``log_chunk``/``log_design`` (the child
   process, the MCAP writer thread and Rerun's own threads work in the background; ``wall``
   of the process variants includes starting the child, ~0.5 s, which overlaps a real run).
2. **Overlapped**: a stand-in simulator doing ``--sim-seconds`` of CPU work per run (numpy
   ufuncs on a large array, which release the GIL like a compiled kernel; ``--gil`` uses many
   tiny numpy calls instead, which hold it), with and without each recorder; the difference is
   what logging adds to the simulation's wall time.
3. **End to end** (``--e2e``): design the paper network (``--e2e-experiment``), then time
   ``ddism_lab.simulate.simulate_from_config`` (one ``ism`` scenario, same horizon, dt,
   representatives and decimation) with each recorder as its chunk callback.

Run::

    python experiments/bench_logging.py                    # decimate 1 and 10
    python experiments/bench_logging.py --decimate 10 --repeat 5 --json bench.json
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ddism_lab.recorders.base import SimChunk
from ddism_lab.recorders.factory import make_recorder
from ddism_lab.recorders.mcap_encoding import strict_json

RECORDERS = {
    "none": {"kind": "none"},
    # in the simulating process (the default, logger.process: false)
    "rerun": {"kind": "rerun"},
    "mcap": {"kind": "mcap"},
    "mcap_sync": {"kind": "mcap", "mcap": {"threaded": False}},
    "mcap_cdr": {"kind": "mcap", "mcap": {"encoding": "cdr"}},
    "mcap_pywriter": {"kind": "mcap", "mcap": {"writer": "mcap"}},
    "mcap_cdr_pywriter": {"kind": "mcap", "mcap": {"encoding": "cdr", "writer": "mcap"}},
    "all": {"kind": "all"},
    "all_cdr": {"kind": "all", "mcap": {"encoding": "cdr"}},
    # in a child process (logger.process: true)
    "rerun_proc": {"kind": "rerun", "process": True},
    "mcap_proc": {"kind": "mcap", "process": True},
    "mcap_cdr_proc": {"kind": "mcap", "process": True, "mcap": {"encoding": "cdr"}},
    "all_proc": {"kind": "all", "process": True},
    "all_cdr_proc": {"kind": "all", "process": True, "mcap": {"encoding": "cdr"}},
    # the MCAP recorder of an earlier revision (--before REV), in-process, threaded
    "before_mcap": {"before": "json"},
    "before_mcap_cdr": {"before": "cdr"},
}
#: ``git show`` revision of the ``before_*`` recorders (set by ``--before``).
BEFORE = {"rev": None, "module": None}


def _before_module(rev: str):
    """``ddism_lab/recorders/mcap_recorder.py`` as of git revision ``rev``, as a module."""
    import importlib.util
    import subprocess

    if BEFORE["module"] is None or BEFORE["rev"] != rev:
        root = Path(__file__).resolve().parents[1]
        src = subprocess.check_output(
            ["git", "show", f"{rev}:ddism_lab/recorders/mcap_recorder.py"], cwd=root
        )
        spec = importlib.util.spec_from_loader(f"mcap_recorder_{rev}", loader=None)
        mod = importlib.util.module_from_spec(spec)
        exec(compile(src, f"{rev}:mcap_recorder.py", "exec"), mod.__dict__)  # noqa: S102
        BEFORE.update(rev=rev, module=mod)
    return BEFORE["module"]


def build_recorder(name: str, out: Path, run_id: str = "bench"):
    """The recorder ``name`` of :data:`RECORDERS` writing into ``out``."""
    cfg = RECORDERS[name]
    if "before" in cfg:
        from ddism_lab.recorders.base import FanOut

        if BEFORE["rev"] is None:
            raise SystemExit(f"{name}: give the revision to compare with, e.g. --before main")
        mod = _before_module(BEFORE["rev"])
        out.mkdir(parents=True, exist_ok=True)
        return FanOut([mod.McapRecorder(out / "run.mcap", run_id=run_id, encoding=cfg["before"])])
    return make_recorder(cfg, out_dir=out, run_id=run_id, config={"bench": True}, version="bench")


def synthetic_stream(
    steps: int, dt: float, reps: int, n: int, m: int, block: int, decimate: int, seed: int = 0
) -> list[SimChunk]:
    """Chunks like the simulator's: ``block`` integration steps each, every ``decimate``-th kept."""
    rng = np.random.default_rng(seed)
    out = []
    index = np.arange(reps, dtype=np.int64) * 97
    for a in range(0, steps, block):
        st = np.arange(a, min(a + block, steps), dtype=np.int64)
        st = st[st % decimate == 0]
        k = len(st)
        t = st * dt
        decay = np.exp(-3.0 * t)[:, None, None]
        out.append(
            SimChunk(
                scenario="ism",
                t=t,
                step=st,
                index=index,
                x=rng.standard_normal((k, reps, n)) * decay,
                sigma=rng.standard_normal((k, reps, m)) * 1e-3,
                u=rng.standard_normal((k, reps, m)) * 20.0,
                aggregates={
                    "V": np.exp(-3.0 * t) * (1 + 0.01 * rng.random(k)),
                    "norm_x": np.exp(-1.5 * t),
                    "max_abs_sigma": rng.random(k) * 1e-3,
                },
            )
        )
    return out


def design_stub(n_sub: int):
    """A design table and network summary of the paper's shape."""
    import pyarrow as pa

    rng = np.random.default_rng(1)
    table = pa.table(
        {
            "i": np.arange(n_sub),
            "status": ["ok"] * n_sub,
            "verified": [True] * n_sub,
            "alpha1": rng.random(n_sub),
            "alpha2": rng.random(n_sub) + 1,
            "rho": rng.random(n_sub) * 1e-3,
            "kappa_i": np.ones(n_sub),
            "mu_i": np.ones(n_sub),
            "Theta": np.full(n_sub, 20.1),
            "Xi": rng.random(n_sub),
        }
    )
    i = rng.integers(0, n_sub, 500)
    j = rng.integers(0, n_sub, 500)
    summary = {
        "name": "fully_connected",
        "n_subsystems": n_sub,
        "kind": "fully_connected",
        "n_edges": n_sub * (n_sub - 1),
        "edges": (i, j, np.full(500, 1e-3)),
        "certified": True,
        "kappa": 1.0,
        "alpha1": 0.1,
        "alpha2": 2.0,
    }
    return table, summary


def run_recorder(cfg: str, chunks: list[SimChunk], design, out: Path, work=None) -> dict:
    """Feed the stream (optionally interleaved with ``work()`` per chunk); time everything."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    t0 = time.perf_counter()
    blocking = 0.0
    rec = build_recorder(cfg, out)
    b0 = time.perf_counter()
    rec.log_design(*design)
    blocking += time.perf_counter() - b0
    for c in chunks:
        if work is not None:
            work()
        b0 = time.perf_counter()
        rec.log_chunk(c)
        blocking += time.perf_counter() - b0
    c0 = time.perf_counter()
    rec.close()
    t1 = time.perf_counter()
    size = sum(p.stat().st_size for p in out.iterdir())
    return {
        "wall_s": t1 - t0,
        "blocking_s": blocking,
        "close_s": t1 - c0,
        "mb": size / 1e6,
    }


def writer_bench(chunks: list[SimChunk], tmp: Path, repeat: int) -> list[dict]:
    """The MCAP writer libraries alone: the block's messages, pre-encoded, written and closed."""
    from ddism_lab.recorders.factory import concat_chunks, time_ns
    from ddism_lab.recorders.mcap_encoding import encode_cdr_batch, encode_json_batch
    from ddism_lab.recorders.mcap_recorder import _FoxgloveSink, _McapLibSink

    c = concat_chunks(chunks)
    keys = tuple(c.aggregates)
    R = c.x.shape[1]
    logs = time_ns(c.t).tolist()
    out = []
    for enc, fn in (("json", encode_json_batch), ("cdr", encode_cdr_batch)):
        t0 = time.perf_counter()
        payload = fn(c, keys)
        t_enc = time.perf_counter() - t0
        for wname, cls in (("foxglove", _FoxgloveSink), ("mcap", _McapLibSink)):
            best = math.inf
            for _ in range(repeat):
                path = tmp / f"w_{wname}_{enc}.mcap"
                t0 = time.perf_counter()
                sink = cls(path, compression="zstd", level=1, chunk_size=1 << 20)
                sink.schema(1, "s", "jsonschema" if enc == "json" else "ros2msg", b"{}")
                for cid in range(1, R + 2):
                    sink.channel(cid, f"/t{cid}", enc, 1, {})
                sink.messages(list(range(1, R + 2)), logs, payload)
                sink.finish()
                best = min(best, time.perf_counter() - t0)
            out.append(
                {
                    "encoding": enc,
                    "writer": wname,
                    "messages": len(payload),
                    "encode_s": t_enc,
                    "write_s": best,
                    "mb": path.stat().st_size / 1e6,
                }
            )
            print(
                f"{enc:<5} {wname:<9} {len(payload):>8} msgs  encode {t_enc:6.3f} s  "
                f"write {best:6.3f} s  {out[-1]['mb']:6.2f} MB"
            )
    return out


def _round_robin(names: list[str], repeat: int, fn) -> dict[str, dict]:
    """Run ``fn(name)`` ``repeat`` times per name, interleaved; keep each name's fastest run
    (the machine may be shared: the minimum is the least disturbed measurement)."""
    best: dict[str, dict] = {}
    for _ in range(repeat):
        for name in names:
            r = fn(name)
            cpu = min(r.get("cpu_s", math.inf), best.get(name, {}).get("cpu_s", math.inf))
            if name not in best or r["wall_s"] < best[name]["wall_s"]:
                best[name] = r
            if math.isfinite(cpu):
                best[name]["cpu_s"] = cpu  # the least CPU time of the repeats
    return best


def make_work(total_s: float, n_blocks: int, gil: bool):
    """A per-block CPU load summing to about ``total_s`` seconds."""
    a = np.random.default_rng(2).random(200_000)
    b = np.empty_like(a)
    small = np.random.default_rng(3).random(2000)

    def unit() -> None:
        if gil:
            for _ in range(50):
                np.sin(small, out=small[:])
        else:
            np.sin(a, out=b)
            np.multiply(b, 1.0000001, out=a)

    unit()
    t0 = time.perf_counter()
    reps = 20
    for _ in range(reps):
        unit()
    per_unit = (time.perf_counter() - t0) / reps
    units = max(1, round(total_s / n_blocks / per_unit))

    def work() -> None:
        for _ in range(units):
            unit()

    return work


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--dt", type=float, default=1e-4)
    p.add_argument("--reps", type=int, default=10, help="representative subsystems")
    p.add_argument("--n", type=int, default=2)
    p.add_argument("--m", type=int, default=1)
    p.add_argument("--n-sub", type=int, default=1000, help="subsystems in the design table")
    p.add_argument("--block-steps", type=int, default=2000, help="steps per simulator chunk")
    p.add_argument("--decimate", type=int, nargs="+", default=[1, 10])
    p.add_argument(
        "--recorders",
        nargs="+",
        default=["none", "rerun", "mcap", "mcap_cdr", "all", "all_cdr", "all_proc", "all_cdr_proc"],
        choices=list(RECORDERS),
    )
    p.add_argument("--repeat", type=int, default=3, help="best of N")
    p.add_argument("--sim-seconds", type=float, default=2.0, help="stand-in simulation (0: skip)")
    p.add_argument("--gil", action="store_true", help="stand-in simulator holds the GIL")
    p.add_argument("--e2e", action="store_true", help="also time simulate_from_config")
    p.add_argument("--e2e-experiment", default="paper_fully_connected")
    p.add_argument("--e2e-override", nargs="*", default=[], help="extra Hydra overrides")
    p.add_argument(
        "--before",
        default=None,
        metavar="REV",
        help="git revision whose MCAP recorder the before_* recorders run (e.g. main)",
    )
    p.add_argument(
        "--writers",
        action="store_true",
        help="also time the MCAP writer libraries alone on the pre-encoded message mix",
    )
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    BEFORE["rev"] = args.before

    tmp = Path(tempfile.mkdtemp(prefix="bench_logging_"))
    design = design_stub(args.n_sub)
    results: dict = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "isolated": [],
        "overlap": [],
    }
    print(
        f"stream: {args.steps} steps x dt={args.dt:g} ({args.steps * args.dt:g} s), "
        f"{args.reps} representatives, n={args.n}, m={args.m}, chunks of {args.block_steps} steps; "
        f"{os.cpu_count()} cores"
    )
    try:
        for dec in args.decimate:
            chunks = synthetic_stream(
                args.steps, args.dt, args.reps, args.n, args.m, args.block_steps, dec
            )
            samples = sum(len(c) for c in chunks)
            print(
                f"\n== decimate={dec}: {samples} samples, "
                f"{samples * (args.reps + 1)} MCAP messages, {samples * (3 * args.reps + 4)} Rerun "
                "rows"
            )
            if args.writers:
                print("-- writer libraries alone (pre-encoded messages, best of --repeat)")
                results.setdefault("writers", []).extend(
                    {"decimate": dec, **r} for r in writer_bench(chunks, tmp, args.repeat)
                )
            print(f"{'recorder':<10} {'wall s':>8} {'blocking s':>11} {'close s':>8} {'MB':>7}")
            iso = _round_robin(
                args.recorders,
                args.repeat,
                lambda name, chunks=chunks: run_recorder(name, chunks, design, tmp / name),
            )
            for name in args.recorders:
                best = iso[name]
                results["isolated"].append({"recorder": name, "decimate": dec, **best})
                print(
                    f"{name:<10} {best['wall_s']:8.3f} {best['blocking_s']:11.3f} "
                    f"{best['close_s']:8.3f} {best['mb']:7.1f}"
                )
            if args.sim_seconds > 0:
                work = make_work(args.sim_seconds, len(chunks), args.gil)
                print(
                    f"-- with a stand-in simulator of ~{args.sim_seconds:g} s "
                    f"({'GIL-bound' if args.gil else 'GIL-free'} work per chunk)"
                )
                print(f"{'recorder':<10} {'sim+log s':>10} {'added s':>8} {'added %':>8}")
                names = ["none", *[r for r in args.recorders if r != "none"]]
                ov = _round_robin(
                    names,
                    args.repeat,
                    lambda name, chunks=chunks, work=work: run_recorder(
                        name, chunks, design, tmp / name, work=work
                    ),
                )
                base = ov["none"]["wall_s"]
                for name in names:
                    added = ov[name]["wall_s"] - base
                    results["overlap"].append(
                        {
                            "recorder": name,
                            "decimate": dec,
                            "wall_s": ov[name]["wall_s"],
                            "added_s": added,
                            "added_pct": 100 * added / base,
                        }
                    )
                    print(
                        f"{name:<10} {ov[name]['wall_s']:10.3f} {added:8.3f} "
                        f"{100 * added / base:7.1f}%"
                    )
        if args.e2e:
            results["e2e"] = end_to_end(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        args.json.write_text(strict_json(results, indent=2))  # NaN/inf as null
    return 0


def end_to_end(args, tmp: Path) -> dict | None:
    """Time ``simulate_from_config`` on the designed paper network with and without recorders."""
    try:
        from ddism_lab.simulate import simulate_from_config
    except ImportError:
        print("\n(e2e: ddism_lab.simulate.simulate_from_config not available; skipped)")
        return None
    from hydra import compose, initialize_config_dir

    from ddism_lab.cli import CONF_DIR
    from ddism_lab.pipeline import run

    overrides = [
        f"experiment={args.e2e_experiment}",
        "sim.enabled=false",
        "logger=none",
        "parallel.progress=false",
        *args.e2e_override,
    ]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    t0 = time.perf_counter()
    res = run(cfg)
    print(
        f"\n== end to end: {args.e2e_experiment} (N={res.network.n_subsystems}) designed in "
        f"{time.perf_counter() - t0:.1f} s; one scenario (ism), {args.steps * args.dt:g} s at "
        f"dt={args.dt:g}, {args.reps} representatives"
    )
    from ddism_lab.pipeline import design_table

    design = (
        design_table(res.block, res.certificate),
        {"name": res.network.interconnection.name, "n_subsystems": res.network.n_subsystems},
    )

    def sim_cfg(horizon: float, dec: int) -> dict:
        return {
            "enabled": True,
            "horizon": horizon,
            "dt": args.dt,
            "decimate": dec,
            "representatives": args.reps,
            "block_steps": args.block_steps,
            "figures": False,
            "progress": False,
            "n_jobs": 1,
            "scenarios": [{"name": "ism", "controller": "ism"}],
        }

    simulate_from_config(res.network, res.block, res.certificate, sim_cfg(0.01, 1), seed=0)
    out: list[dict] = []
    for dec in args.decimate:
        print(f"-- decimate={dec} (wall: best of --repeat; CPU: this process, all threads)")
        print(
            f"{'recorder':<10} {'sim+log s':>10} {'added s':>8} {'added %':>8} "
            f"{'CPU s':>7} {'added CPU %':>11}"
        )

        def one(name: str, dec: int = dec) -> dict:
            d = tmp / f"e2e_{name}"
            shutil.rmtree(d, ignore_errors=True)
            t0, c0 = time.perf_counter(), time.process_time()
            rec = build_recorder(name, d, run_id="e2e")
            rec.log_design(*design)
            simulate_from_config(
                res.network,
                res.block,
                res.certificate,
                sim_cfg(args.steps * args.dt, dec),
                seed=0,
                callbacks=[rec],
            )
            rec.close()
            return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}

        names = ["none", *[r for r in args.recorders if r != "none"]]
        best = _round_robin(names, args.repeat, one)
        base = best["none"]["wall_s"]
        cbase = best["none"]["cpu_s"]
        for name in names:
            added = best[name]["wall_s"] - base
            cpu = best[name]["cpu_s"]
            out.append(
                {
                    "recorder": name,
                    "decimate": dec,
                    "wall_s": best[name]["wall_s"],
                    "added_s": added,
                    "added_pct": 100 * added / base,
                    "cpu_s": cpu,
                    "added_cpu_pct": 100 * (cpu - cbase) / cbase,
                }
            )
            print(
                f"{name:<10} {best[name]['wall_s']:10.3f} {added:8.3f} {100 * added / base:7.1f}% "
                f"{cpu:7.3f} {100 * (cpu - cbase) / cbase:10.1f}%"
            )
    return {"runs": out}


if __name__ == "__main__":
    sys.exit(main())
