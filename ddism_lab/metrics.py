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


Bounds (used by :func:`ddism_lab.config.validate_config` before any work, and by the shard
planner in :mod:`ddism_lab.parallel`): :func:`available_cpus`, :func:`effective_jobs`,
:func:`available_memory` and the up-front :func:`estimate_design_memory`.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PeakRSS",
    "rss_bytes",
    "to_mbit",
    "available_cpus",
    "effective_jobs",
    "auto_shard_size",
    "available_memory",
    "MemoryEstimate",
    "estimate_design_memory",
]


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


# ------------------------------------------------------------------------------ bounds
def available_cpus() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def effective_jobs(n_jobs: int, n_tasks: int | None = None) -> int:
    """Number of worker processes used: ``-1`` = all cores; never more than the cores or tasks.

    Examples
    --------
    >>> effective_jobs(1)
    1
    >>> effective_jobs(10**6) == available_cpus()
    True
    >>> effective_jobs(-1, n_tasks=1)
    1
    """
    cpus = available_cpus()
    jobs = cpus if n_jobs < 0 else max(1, min(int(n_jobs), cpus))
    if n_tasks is not None:
        jobs = max(1, min(jobs, int(n_tasks)))
    return jobs


def auto_shard_size(N: int, n_jobs: int, z: int | None = None) -> int:
    """The automatic shard size for ``N`` subsystems: about 2 shards per worker, 256..4096.

    The floor of 256 shares the vectorised collection's fixed cost per time step among
    subsystems whose design takes about a millisecond (the paper's ``z = 9``). A subsystem's
    design grows about like ``z^2`` (measured: 0.5 ms at ``z = 9``, 45 ms at ``z = 65``), so
    with a dictionary of ``z`` terms the floor is ``256 (9 / z)^2`` (at least 8): a network of
    100 ten-state subsystems then runs on every worker instead of in one shard.

    Examples
    --------
    >>> auto_shard_size(100, 2), auto_shard_size(100, 2, z=65), auto_shard_size(10**5, 2)
    (256, 25, 4096)
    """
    floor = 256 if z is None or z <= 9 else int(np.clip(256 * (9 / z) ** 2, 8, 256))
    return int(np.clip(np.ceil(N / (2 * effective_jobs(n_jobs))), floor, 4096))


# ------------------------------------------------------------------------------ memory bound
@dataclass(frozen=True)
class MemoryEstimate:
    """Up-front lower estimate of the design's memory (bytes).

    Attributes
    ----------
    total : int
        Shards in flight (``n_jobs`` of them) plus what the driver holds for all ``N``.
    largest : int
        The largest single array (the dictionary matrix of one shard, or a network-wide array).
    largest_what : str
        What that array is.
    """

    total: int
    largest: int
    largest_what: str

    def describe(self) -> str:
        """``"about 12.3 GB (largest array 4.1 GB: ...)"``."""
        return (
            f"about {_gb(self.total)} (largest array {_gb(self.largest)}: {self.largest_what})"
        )


def _gb(n: float) -> str:
    return f"{n / 1e9:.3g} GB"


def estimate_design_memory(
    N: int,
    n: int,
    m: int,
    z: int,
    T: int,
    *,
    n_jobs: int,
    shard_size: int | None,
    extended: bool = True,
) -> MemoryEstimate:
    """Lower estimate of what Algorithm 1's round 0 allocates.

    Per subsystem of a shard in flight: the two trajectories (states, inputs, derivatives) and
    the two dictionary matrices ``Z(X)``, ``Z(Xbar)`` of ``z x T`` samples (in ``np.longdouble``
    with extended precision), each at least once more as a temporary. Per subsystem of the
    network: the design results (``K_i, P_i, B_i, C_i``, about 40 scalars) in the block, the
    table and the metrics, and the topology's row pointers.

    Examples
    --------
    >>> est = estimate_design_memory(8, 2, 1, 9, 10, n_jobs=1, shard_size=None)
    >>> est.total < 10**6
    True
    >>> est = estimate_design_memory(8, 2, 1, 9, 10**9, n_jobs=1, shard_size=None)
    >>> est.largest_what
    'the dictionary matrix Z(X) of one shard: 8 subsystems x z=9 x T=1000000000'
    """
    N, n, m, z, T = (max(1, int(v)) for v in (N, n, m, z, T))
    wide = 16 if extended else 8
    S = min(N, shard_size if shard_size else auto_shard_size(N, n_jobs, z))
    per_sub = T * (8 * (2 * n + 2 * m) + wide * (2 * n + 2 * z)) * 2
    shards_in_flight = min(effective_jobs(n_jobs), -(-N // S))
    held = N * 8 * (n * n + 3 * m * n + 40) * 3 + N * 16
    total = shards_in_flight * S * per_sub + held
    z_shard = S * z * T * wide
    net = N * 8 * max(n * n, 40)
    if z_shard >= net:
        return MemoryEstimate(
            int(total),
            int(z_shard),
            f"the dictionary matrix Z(X) of one shard: {S} subsystems x z={z} x T={T}",
        )
    return MemoryEstimate(int(total), int(net), f"a network-wide array over N={N} subsystems")


def available_memory() -> int:
    """Bytes the OS can give without swapping (``psutil.virtual_memory().available``)."""
    import psutil

    return int(psutil.virtual_memory().available)
