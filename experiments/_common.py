"""Helpers shared by the recipes: where outputs go and how one ``ddism-lab`` job is launched."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def output_root() -> Path:
    """``$DDISM_ROOT/outputs`` (the repository's ``outputs/`` by default), as ``conf/paths``."""
    return Path(os.environ.get("DDISM_ROOT", REPO)).resolve() / "outputs"


@dataclass
class Job:
    """One finished ``ddism-lab`` process."""

    args: list[str]
    returncode: int
    wall_s: float
    stdout: str
    stderr: str

    @property
    def last_line(self) -> str:
        """The job's own last message (its summary, or its error when it failed)."""
        lines = [ln for ln in self.stdout.splitlines() if ln.startswith("ddism-lab:")]
        if self.returncode != 0:
            lines += [ln for ln in self.stderr.splitlines() if ln.startswith("ddism-lab:")]
        if not lines:
            text = (self.stdout + self.stderr).strip().splitlines()
            lines = [ln for ln in text if ln.strip() and "HYDRA_FULL_ERROR" not in ln] or [""]
        return lines[-1]


def ddism_lab(*overrides: str, quiet: bool = True) -> Job:
    """Run ``python -m ddism_lab overrides...`` in a fresh process (honest MU: no memory shared
    with earlier jobs) and return its exit code, wall time and output."""
    args = [sys.executable, "-m", "ddism_lab", *overrides]
    t0 = time.perf_counter()
    proc = subprocess.run(args, capture_output=quiet, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    return Job(list(overrides), proc.returncode, wall, proc.stdout or "", proc.stderr or "")


def split_overrides(argv: list[str] | None) -> tuple[list[str], list[str]]:
    """``[args..., "--", overrides...]`` -> ``(args, overrides)`` (argv defaults to sys.argv)."""
    import sys

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" in argv:
        k = argv.index("--")
        return argv[:k], argv[k + 1 :]
    return argv, []
