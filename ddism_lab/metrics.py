"""Honest RT / MU measurement (the paper's Table I columns).

RT (s per subsystem)
    the mean over subsystems of the time spent on that subsystem's own work: data
    collection (its share of the vectorised shard), Theorem-2 SDP, ISM design and verification,
    summed over Algorithm-1 rounds; the network's composition time divided by ``N`` is added.
    The wall time of the whole design (``design_wall_s``) is reported beside it.
MU (Mbit per subsystem)
    peak resident memory of the run (this process plus its worker processes, sampled every
    50 ms) above the post-import baseline, divided by ``N``, in megabits (1 Mbit = 1e6 bit).
    The bytes of design results and data held per subsystem are reported beside it
    (``held_bytes_per_subsystem``), which is what stays constant in ``N``.
"""

from __future__ import annotations

import os
import threading
import time

__all__ = ["PeakRSS", "rss_bytes", "to_mbit"]


def rss_bytes(include_children: bool = True) -> int:
    """Resident set size of this process (plus its children) in bytes."""
    import psutil

    proc = psutil.Process(os.getpid())
    total = proc.memory_info().rss
    if include_children:
        for ch in proc.children(recursive=True):
            try:
                total += ch.memory_info().rss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
    return int(total)


def to_mbit(n_bytes: float) -> float:
    """Bytes -> megabits."""
    return float(n_bytes) * 8.0 / 1e6


class PeakRSS:
    """Context manager sampling peak RSS (with children) in a background thread.

    Attributes
    ----------
    baseline : int
        RSS at entry (after imports), bytes.
    peak : int
        Largest RSS seen, bytes.
    """

    def __init__(self, interval: float = 0.05) -> None:
        self.interval = interval
        self.baseline = 0
        self.peak = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_bytes())
            time.sleep(self.interval)

    def __enter__(self) -> PeakRSS:
        self.baseline = rss_bytes()
        self.peak = self.baseline
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak = max(self.peak, rss_bytes())

    @property
    def above_baseline(self) -> int:
        """Peak minus baseline, bytes (>= 0)."""
        return max(0, self.peak - self.baseline)
