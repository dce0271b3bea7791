"""Render recordings in the real Rerun viewer to PNG under a virtual display (README screenshots).

Usage::

    python experiments/render_viewer.py                       # smoke run + a sampled ring -> docs/
    python experiments/render_viewer.py --rrd RUN.rrd --tab Design --out /tmp/shots

What it does: starts ``Xvfb`` (24-bit visual with the Composite extension; the default visual gave
black frames) on a free display, runs the viewer that ships with ``rerun-sdk`` with
``--renderer vulkan`` (Mesa's software Vulkan, lavapipe; the GL backend crashed under Xvfb) and
``--screenshot-to``, one process per screenshot with a timeout, and checks that every picture is
not blank. To show another tab than the recording's default, the blueprint is rebuilt from the
recording's entities (:func:`ddism_lab.recorders.rerun_layout.layout_of_recording`) with that tab
active and loaded after the recording as an ``.rbl`` file.

Needs ``apt-get install xvfb mesa-vulkan-drivers``; without them the script says what is missing
and exits with status 2. Rendering is CPU-heavy (about 10-20 s per screenshot on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LVP = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"


def _free_display() -> int:
    for n in range(90, 140):
        if not Path(f"/tmp/.X{n}-lock").exists() and not Path(f"/tmp/.X11-unix/X{n}").exists():
            return n
    raise RuntimeError("no free X display number in :90..:139")


class VirtualDisplay:
    """``Xvfb :N -screen 0 WxHx24 +extension Composite`` for the lifetime of a ``with`` block."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.proc: subprocess.Popen | None = None
        self.display = ""

    def __enter__(self) -> VirtualDisplay:
        n = _free_display()
        self.display = f":{n}"
        self.proc = subprocess.Popen(
            # a margin around the viewer's window to park the pointer in (no hover tooltips)
            ["Xvfb", self.display, "-screen", "0", f"{self.width + 200}x{self.height + 200}x24",
             "+extension", "Composite", "-nolisten", "tcp"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        for _ in range(50):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            if self.proc.poll() is not None:
                raise RuntimeError(f"Xvfb {self.display} exited with {self.proc.returncode}")
            time.sleep(0.1)
        if shutil.which("xdotool"):  # the pointer outside the window: no hover tooltip
            subprocess.run(["xdotool", "mousemove", str(self.width + 100), str(self.height + 100)],
                           env=dict(os.environ, DISPLAY=self.display), check=False,
                           capture_output=True, timeout=10)  # fmt: skip
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _entities(rrd: Path) -> tuple[list[str], list[str]]:
    """Entity paths of the recording and the configured scenario order (from /run/config)."""
    from rerun.chunk import RrdReader

    paths: set[str] = set()
    config: dict = {}
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        paths.add(chunk.entity_path)
    from ddism_lab.recorders.recovery import read_rrd

    doc = read_rrd(rrd, static=True, entities=["/run/config"]).get("/run/config")
    if doc is not None:
        text = doc["TextDocument:text"][0][0]
        config = json.loads(text.strip().removeprefix("```json").removesuffix("```"))
    from ddism_lab.recorders.rerun_recorder import _scenario_settings

    order = list(_scenario_settings(config)[0])
    return sorted(paths), order


def with_tab(rrd: Path, tab: str, tmp: Path) -> list[Path]:
    """The recording without its blueprints plus its default blueprint with ``tab`` active.

    Returns ``[data.rrd, layout.rbl]`` (one blueprint only, so the viewer cannot pick another).
    """
    import numpy as np
    from rerun.chunk import RrdReader

    from ddism_lab.recorders.recovery import read_rrd
    from ddism_lab.recorders.rerun_layout import (
        default_blueprint,
        layout_of_recording,
        view_bounds,
    )
    from ddism_lab.recorders.rerun_recorder import APP_ID

    paths, order = _entities(rrd)
    scen, keys, hists, bars, topo = layout_of_recording(paths, order)
    bounds = None
    frame = read_rrd(rrd, static=True, entities=["/topology"]).get("/topology")
    if frame is not None and "GraphNodes:positions" in frame:
        pos = frame["GraphNodes:positions"][0]
        if pos is not None and len(pos):
            bounds = view_bounds(np.array([list(p) for p in pos], float))
    note = read_rrd(rrd, static=True, entities=["/topology/note"]).get("/topology/note")
    note = note["TextDocument:text"][0][0] if note is not None else ""
    bp = default_blueprint(
        scen, design_keys=keys, histograms=hists, bars=bars, topology=topo,
        topology_bounds=bounds, topology_note=note, active_tab=tab,
        timeline="subsystem" if tab.startswith("Over") else "sim_time",
    )  # fmt: skip
    reader = RrdReader(str(rrd))
    (entry,) = reader.recordings()
    data = tmp / "data.rrd"
    reader.stream().write_rrd(data, application_id=APP_ID, recording_id=entry.recording_id)
    layout = tmp / "layout.rbl"
    bp.save(APP_ID, str(layout))
    return [data, layout]


def screenshot(
    rrd: Path, png: Path, *, tab: str | None, size: tuple[int, int], timeout: float
) -> dict:
    """One viewer process: load, screenshot, quit. Returns what happened (time, blank check)."""
    rerun = shutil.which("rerun")
    if rerun is None:
        raise RuntimeError("the `rerun` viewer (rerun-sdk) is not on PATH")
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp, VirtualDisplay(*size) as vd:
        files = [str(rrd)] if tab is None else [str(f) for f in with_tab(rrd, tab, Path(tmp))]
        env = dict(os.environ, DISPLAY=vd.display, WGPU_BACKEND="vulkan", XDG_RUNTIME_DIR=tmp)
        if Path(LVP).exists():
            env["VK_ICD_FILENAMES"] = LVP
        raw = Path(tmp) / "shot.png"
        cmd = [rerun, "--renderer", "vulkan", "--port", "auto", "--hide-welcome-screen",
               "--window-size", f"{size[0]}x{size[1]}", "--screenshot-to", str(raw), *files]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - t0
        if not raw.exists():
            tail = "\n".join((proc.stderr or proc.stdout).splitlines()[-8:])
            raise RuntimeError(f"viewer wrote no screenshot (exit {proc.returncode}):\n{tail}")
        warnings = [
            line
            for line in (proc.stderr + proc.stdout).splitlines()
            if (" WARN" in line or " ERROR" in line) and _relevant_warning(line)
        ]
        stats = _save_png(raw, png, size)
    return {"png": str(png), "wall_s": round(wall, 1), "warnings": warnings, **stats}


def _relevant_warning(line: str) -> bool:
    """Viewer warnings about the file or the blueprint (not about the headless machine)."""
    machine = ("Docker", "XSETTINGS", "XRandR", "Software rasterizer", "locale", "XDG_RUNTIME")
    return not any(m in line for m in machine)


def _save_png(raw: Path, png: Path, size: tuple[int, int]) -> dict:
    from PIL import Image, ImageStat

    img = Image.open(raw).convert("RGB")
    if img.size != size:
        img = img.resize(size, Image.LANCZOS)
    stat = ImageStat.Stat(img)
    img.save(png, optimize=True)
    mean = sum(stat.mean) / 3
    std = sum(stat.stddev) / 3
    return {"mean": round(mean, 1), "std": round(std, 1), "blank": std < 5.0}


def _run(overrides: list[str], run_dir: Path, timeout: float) -> Path:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "ddism_lab.cli", *overrides, f"hydra.run.dir={run_dir}"]
    subprocess.run(cmd, env=env, check=True, timeout=timeout, capture_output=True)
    return run_dir / "run.rrd"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="render this recording (default: make two)")
    ap.add_argument(
        "--tab", action="append", help="Simulation, Design or Over (subsystem); repeatable"
    )
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="output folder")
    ap.add_argument("--size", default="1600x1000", help="window size WxH (logical points)")
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds per viewer process")
    args = ap.parse_args(argv)
    missing = [t for t in ("Xvfb", "rerun") if shutil.which(t) is None]
    if not Path(LVP).exists():
        missing.append(f"Mesa's software Vulkan ({LVP})")
    if missing:
        print(f"cannot render here: missing {', '.join(missing)} "
              "(apt-get install xvfb mesa-vulkan-drivers)", file=sys.stderr)  # fmt: skip
        return 2
    size = tuple(int(v) for v in args.size.lower().split("x"))
    jobs: list[tuple[Path, str | None, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.rrd is not None:
            for tab in args.tab or [None]:
                jobs.append((args.rrd, tab, f"{args.rrd.stem}_{(tab or 'default').lower()}.png"))
        else:
            t0 = time.perf_counter()
            smoke = _run(["experiment=smoke", "logger=rerun"], Path(tmp) / "smoke", 600)
            ring = _run(
                ["experiment=smoke", "topology.n_subsystems=300", "sim.enabled=false",
                 "logger=rerun"], Path(tmp) / "ring300", 600,
            )  # fmt: skip
            print(f"recordings made in {time.perf_counter() - t0:.1f} s")
            jobs = [
                (smoke, None, "viewer_simulation.png"),  # the file's own blueprint
                (smoke, "Design", "viewer_design.png"),
                (ring, "Design", "viewer_design_sampled.png"),
            ]
        bad = 0
        for rrd, tab, name in jobs:
            info = screenshot(rrd, args.out / name, tab=tab, size=size, timeout=args.timeout)
            bad += bool(info["blank"] or info["warnings"])
            print(json.dumps(info))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
