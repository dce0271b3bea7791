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
import importlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ddism_lab.config import ParallelSettings
from ddism_lab.metrics import (
    MemoryEstimate,
    auto_shard_size,
    available_cpus,
    available_memory,
    effective_jobs,
    estimate_design_memory,
)
from ddism_lab.util import die_with_parent as _die_with_parent
from ddism_lab.util import worker_initializer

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
    "auto_shard_size",
    "available_memory",
]

log = logging.getLogger("ddism_lab")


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


# ------------------------------------------------------------------------------ workers
@dataclass
class ShardFailure:
    """A shard whose worker died or raised: its subsystems are reported, not lost silently."""

    shard: int
    indices: np.ndarray
    error: str


_DASK: dict[str, object] = {}


@contextlib.contextmanager
def dask_client(
    address: str | None,
    *,
    n_workers: int | None = None,
    dashboard: bool = False,
    warm: Sequence[str] = (),
) -> Iterator[object]:
    """The run's :class:`distributed.Client` (created on first use, kept until shutdown).

    ``address`` connects to a running scheduler; ``None`` starts one ``LocalCluster``
    (``n_workers`` single-threaded worker processes, default one per core; the dashboard only
    with ``dashboard=True``; distributed's logs at WARNING). ``warm``: modules every worker
    imports once (the shard task's), so the first round does not pay for them.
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
        _DASK[key] = client
    for module in warm:  # workers import the task's module once, up front
        if module not in _WARM.setdefault(key, set()):
            with contextlib.suppress(Exception):
                client.run(importlib.import_module, module)  # type: ignore[attr-defined]
            _WARM[key].add(module)
    yield client


_WARM: dict[str, set[str]] = {}


def shutdown_workers(*, kill: bool = False) -> None:
    """End the run's worker processes: the loky executor and the Dask client/cluster.

    ``kill=True`` (on a signal or an error) terminates loky workers at once, then any child
    process still alive; otherwise the idle workers are stopped and waited for, and joblib's
    memmapping folder is deleted.
    """
    try:
        from joblib.externals.loky import reusable_executor

        ex = getattr(reusable_executor, "_executor", None)
        if ex is not None:
            # joblib's terminate waits for the workers and deletes the memmapping folder: the
            # console script ends with os._exit, so neither may be left to atexit (the
            # resource tracker then warned of leaked semlocks and folders after every run)
            stop = getattr(ex, "terminate", None)
            if stop is not None:
                stop(kill_workers=kill)
            else:
                ex.shutdown(wait=not kill, kill_workers=kill)
            reusable_executor._executor = None
    except Exception:  # noqa: BLE001 - best effort on the way out
        pass
    _WARM.clear()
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
                        warm=(func.__module__,),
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
