"""Shard planning and execution over joblib (loky by default, Dask through joblib's backend).

Each shard task is plain data; the worker compiles the plant, the dictionary and the
Theorem-2 problem once per process (module-level caches) and returns a compact
:class:`~ddism_lab.design.algorithm.DesignBlock`. Results never depend on ``n_jobs``, the shard
size or the backend: per-subsystem randomness comes from the root seed and the index.

Bounded work
    :func:`available_cpus` is what the machine allows (the CPU affinity mask); ``n_jobs`` is
    clipped to it by :func:`ddism_lab.config.validate_config` (with a warning) and to the number
    of shards by :func:`execute`. :func:`estimate_design_memory` is the up-front estimate that
    refuses sizes that cannot fit.
Workers end with their parent
    loky workers ask the kernel to kill them when their parent dies (``PR_SET_PDEATHSIG`` on
    Linux, set at their first task), so a SIGKILLed run leaves no worker behind;
    :func:`shutdown_workers` ends the executor (and the run's Dask client) on exit, error and
    signal.
Dask
    ``parallel=dask`` opens one :class:`distributed.Client` per run (the given ``address``, or one
    ``LocalCluster`` without dashboard, warnings only) when the job starts (the CLI) or at the
    first shard, warms its workers (they import the design code once), reuses it in every
    Algorithm-1 round and closes it in :func:`shutdown_workers`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ddism_lab.config import ParallelSettings

__all__ = [
    "plan_shards",
    "execute",
    "ShardFailure",
    "effective_jobs",
    "available_cpus",
    "MemoryEstimate",
    "estimate_design_memory",
    "shutdown_workers",
    "dask_client",
    "worker_initializer",
]

log = logging.getLogger("ddism_lab")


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


def plan_shards(indices: np.ndarray, n_jobs: int, shard_size: int | None) -> list[np.ndarray]:
    """Cut ``indices`` into contiguous shards.

    With ``shard_size=None`` the size is chosen so that each worker gets about 2 shards
    (load balance against per-call overheads of the vectorised collection) but no shard has
    fewer than 256 (the vectorised collection has a fixed cost per time step) or more than
    4096 subsystems.

    Examples
    --------
    >>> [s.tolist() for s in plan_shards(np.arange(5), 1, 2)]
    [[0, 1], [2, 3], [4]]
    """
    indices = np.asarray(indices, dtype=np.int64)
    if indices.size == 0:
        return []
    if shard_size is None:
        shard_size = auto_shard_size(indices.size, n_jobs)
    return [indices[k : k + shard_size] for k in range(0, indices.size, shard_size)]


def auto_shard_size(N: int, n_jobs: int) -> int:
    """The shard size :func:`plan_shards` chooses for ``N`` subsystems (256..4096)."""
    return int(np.clip(np.ceil(N / (2 * effective_jobs(n_jobs))), 256, 4096))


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
    S = min(N, shard_size if shard_size else auto_shard_size(N, n_jobs))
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


# ------------------------------------------------------------------------------ workers
@dataclass
class ShardFailure:
    """A shard whose worker died or raised: its subsystems are reported, not lost silently."""

    shard: int
    indices: np.ndarray
    error: str


_DEATH_SIGNAL_SET = False


def _die_with_parent(parent: int) -> None:
    """In a worker process: SIGKILL when the parent ``parent`` dies; Ctrl-C is the parent's.

    The parent turns SIGINT into a FAILED marker and ends its workers itself, so a worker
    ignores the terminal's SIGINT (no traceback per worker on the console).
    """
    global _DEATH_SIGNAL_SET
    if _DEATH_SIGNAL_SET or os.getpid() == parent:
        return
    _DEATH_SIGNAL_SET = True
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # pragma: no cover - not the main thread
        pass
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        return
    if os.getppid() != parent:  # the parent died before the request: follow it now
        os._exit(1)


def worker_initializer() -> tuple[Callable[[int], None], tuple[int]]:
    """``(initializer, initargs)`` for any worker pool of this process (loky, multiprocessing).

    The worker then dies with this process (also on SIGKILL) and leaves Ctrl-C to it, e.g.
    ``get_reusable_executor(max_workers=2, initializer=f, initargs=a)`` or
    ``SyncManager().start(f, a)``.
    """
    return _die_with_parent, (os.getpid(),)


_DASK: dict[str, object] = {}


@contextlib.contextmanager
def dask_client(
    address: str | None, *, n_workers: int | None = None, dashboard: bool = False
) -> Iterator[object]:
    """The run's :class:`distributed.Client` (created on first use, kept until shutdown).

    ``address`` connects to a running scheduler; ``None`` starts one ``LocalCluster``
    (``n_workers`` single-threaded worker processes, default one per core; the dashboard only
    with ``dashboard=True``; distributed's logs at WARNING).
    """
    key = address or "local"
    client = _DASK.get(key)
    if client is None:
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover - depends on the extra
            raise RuntimeError(
                "parallel=dask needs the dask extra: pip install 'ddism_lab[dask]'"
            ) from exc
        for name in ("distributed", "bokeh", "tornado"):
            logging.getLogger(name).setLevel(logging.WARNING)
        if address:
            client = Client(address)
        else:
            cluster = LocalCluster(
                n_workers=n_workers or available_cpus(),
                threads_per_worker=1,
                processes=True,
                dashboard_address=":8787" if dashboard else None,
                silence_logs=logging.WARNING,
            )
            client = Client(cluster)
            _DASK["cluster"] = cluster
        with contextlib.suppress(Exception):  # workers import the design code once, up front
            client.run(_warm_worker)
        _DASK[key] = client
    yield client


def _warm_worker() -> bool:
    import ddism_lab.pipeline  # noqa: F401 - the shard task's module and its imports

    return True


def shutdown_workers(*, kill: bool = False) -> None:
    """End the run's worker processes: the loky executor and the Dask client/cluster.

    ``kill=True`` (on a signal or an error) terminates loky workers at once, then any child
    process still alive; otherwise idle workers are stopped without waiting.
    """
    try:
        from joblib.externals.loky import reusable_executor

        ex = getattr(reusable_executor, "_executor", None)
        if ex is not None:
            ex.shutdown(wait=False, kill_workers=kill)
            reusable_executor._executor = None
    except Exception:  # noqa: BLE001 - best effort on the way out
        pass
    for key in [k for k in _DASK if k != "cluster"]:
        with contextlib.suppress(Exception):
            _DASK.pop(key).close()  # type: ignore[attr-defined]
    cluster = _DASK.pop("cluster", None)
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close()  # type: ignore[attr-defined]
    if kill:
        _kill_children()


def _kill_children(timeout: float = 3.0) -> None:
    try:
        import psutil

        children = []
        for ch in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.Error):
                # loky's resource tracker ignores signals and exits with this process; killing
                # it early makes loky relaunch it and print tracebacks about its lost cache
                if "resource_tracker" not in " ".join(ch.cmdline()):
                    children.append(ch)
        for ch in children:
            with contextlib.suppress(psutil.Error):
                ch.terminate()
        _, alive = psutil.wait_procs(children, timeout=timeout)
        for ch in alive:
            with contextlib.suppress(psutil.Error):
                ch.kill()
    except Exception:  # noqa: BLE001 - best effort
        pass


def _tagged(k: int, task: dict, func: Callable[[dict], object], parent: int):
    _die_with_parent(parent)
    return k, func(task)


def execute(
    func: Callable[[dict], object],
    tasks: Sequence[dict],
    settings: ParallelSettings,
    *,
    desc: str = "shards",
) -> tuple[list[object | None], list[ShardFailure]]:
    """Run ``func`` on every task; returns results in task order and the failed shards.

    A worker that dies (e.g. killed) or raises does not lose the results of the shards that
    finished: they are returned, and the lost ones are listed in the failures. ``n_jobs`` is
    clipped to the cores and to the number of tasks.
    """
    import joblib

    results: list[object | None] = [None] * len(tasks)
    failures: list[ShardFailure] = []
    if not tasks:
        return results, failures
    bar = None
    if settings.progress:
        from ddism_lab.progress import progress

        bar = progress(total=len(tasks), desc=desc, unit="shard", leave=False)

    def run_serial():
        for k, t in enumerate(tasks):
            try:
                results[k] = func(t)
            except Exception as exc:  # noqa: BLE001 - reported per shard
                failures.append(ShardFailure(k, np.asarray(t["index"]), repr(exc)))
            if bar is not None:
                bar.update(1)

    backend = settings.backend
    jobs = effective_jobs(settings.n_jobs, len(tasks))
    try:
        # one job needs no worker process (and keeps tracebacks and profiles in-process)
        if backend == "sequential" or (backend != "dask" and jobs == 1):
            run_serial()
            return results, failures
        with contextlib.ExitStack() as ctx:
            if backend == "dask":
                ctx.enter_context(
                    dask_client(
                        settings.address,
                        n_workers=effective_jobs(settings.n_jobs),
                        dashboard=settings.dashboard,
                    )
                )
                ctx.enter_context(joblib.parallel_config(backend="dask"))
            parent = os.getpid()
            kw: dict = {}
            if backend == "loky":  # workers die with this process, from their start
                from joblib._parallel_backends import LokyBackend

                kw["backend"] = LokyBackend(initializer=_die_with_parent, initargs=(parent,))
            elif backend != "dask":
                kw["backend"] = backend
            n = -1 if backend == "dask" else jobs
            par = joblib.Parallel(n_jobs=n, return_as="generator_unordered", **kw)
            gen = par(joblib.delayed(_tagged)(k, t, func, parent) for k, t in enumerate(tasks))
            try:
                for k, res in gen:
                    results[k] = res
                    if bar is not None:
                        bar.update(1)
            except Exception as exc:  # noqa: BLE001 - a dead worker loses only unfinished shards
                for k, t in enumerate(tasks):
                    if results[k] is None:
                        failures.append(ShardFailure(k, np.asarray(t["index"]), repr(exc)))
    finally:
        if bar is not None:
            bar.close()
    return results, failures
