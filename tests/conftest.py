"""Shared fixtures: composed configs and designed paper networks (designed once per session)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import ddism_lab.config  # noqa: F401 - registers the structured-config schemas (type checks)

REPO = Path(__file__).resolve().parent.parent
CONF = str(REPO / "conf")
PAPER_EXPERIMENTS = (
    "paper_fully_connected",
    "paper_ring",
    "paper_binary_tree",
    "paper_star",
    "paper_line",
)


def compose(overrides: list[str] | None = None):
    """Compose the real config tree with overrides (no Hydra run directory)."""
    from ddism_lab.config import compose as _compose

    return _compose(overrides, CONF)


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto`` (pyproject's addopts): one worker per core available, at most 8.

    On the 2-core CI machine with empty kernel caches the suite took 478 s in one process,
    317-357 s on 2 workers and 312 s on 3; with the caches warm 213-231 s on 2 workers and 269 s
    on 3 (2026-12-22).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(int(cores or 1), 8))


_DESIGNED: dict = {}


def designed(experiment: str, *extra: str):
    """Run the design pipeline of ``experiment`` once per session (no files written)."""
    from ddism_lab.pipeline import run

    key = (experiment, extra)
    if key not in _DESIGNED:
        cfg = compose(
            [
                f"experiment={experiment}",
                "parallel.n_jobs=2",
                "parallel.progress=false",
                "sim.enabled=false",
                "logger=none",
                *extra,
            ]
        )
        _DESIGNED[key] = run(cfg)
    return _DESIGNED[key]


@pytest.fixture(scope="session")
def paper_result():
    """Factory fixture: ``paper_result("paper_ring")`` -> RunResult (cached)."""
    return designed
