"""Shard planning and execution over joblib (loky by default, Dask through joblib's backend).

Each shard task is plain data; the worker compiles the plant, the dictionary and the
Theorem-2 problem once per process (module-level caches) and returns a compact
:class:`~ddism_lab.design.algorithm.DesignBlock`. Results never depend on ``n_jobs``, the shard
size or the backend: per-subsystem randomness comes from the root seed and the index.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ddism_lab.config import ParallelSettings

__all__ = ["plan_shards", "execute", "ShardFailure", "effective_jobs"]


def effective_jobs(n_jobs: int) -> int:
    """Number of worker processes joblib would use."""
    cpus = os.cpu_count() or 1
    return cpus if n_jobs < 0 else max(1, min(n_jobs, cpus * 4))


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
        jobs = effective_jobs(n_jobs)
        shard_size = int(np.clip(np.ceil(indices.size / (2 * jobs)), 256, 4096))
    return [indices[k : k + shard_size] for k in range(0, indices.size, shard_size)]


@dataclass
class ShardFailure:
    """A shard whose worker died or raised: its subsystems are reported, not lost silently."""

    shard: int
    indices: np.ndarray
    error: str


@contextlib.contextmanager
def _dask_backend(address: str | None) -> Iterator[None]:
    import joblib

    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise RuntimeError(
            "parallel=dask needs the dask extra: pip install 'ddism_lab[dask]'"
        ) from exc
    cluster = None
    if address:
        client = Client(address)
    else:
        cluster = LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    try:
        with joblib.parallel_config(backend="dask"):
            yield
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def execute(
    func: Callable[[dict], object],
    tasks: Sequence[dict],
    settings: ParallelSettings,
    *,
    desc: str = "shards",
) -> tuple[list[object | None], list[ShardFailure]]:
    """Run ``func`` on every task; returns results in task order and the failed shards.

    A worker that dies (e.g. killed) or raises does not lose the results of the shards that
    finished: they are returned, and the lost ones are listed in the failures.
    """
    import joblib

    results: list[object | None] = [None] * len(tasks)
    failures: list[ShardFailure] = []
    if not tasks:
        return results, failures
    bar = None
    if settings.progress:
        try:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(tasks), desc=desc, unit="shard", leave=False, mininterval=0.5)
        except ImportError:  # pragma: no cover
            bar = None

    def tagged(k: int, task: dict):
        return k, func(task)

    def run_serial():
        for k, t in enumerate(tasks):
            try:
                results[k] = func(t)
            except Exception as exc:  # noqa: BLE001 - reported per shard
                failures.append(ShardFailure(k, np.asarray(t["index"]), repr(exc)))
            if bar is not None:
                bar.update(1)

    backend = settings.backend
    try:
        # one job needs no worker process (and keeps tracebacks and profiles in-process)
        if backend == "sequential" or (backend != "dask" and settings.n_jobs == 1):
            run_serial()
            return results, failures
        ctx = _dask_backend(settings.address) if backend == "dask" else contextlib.nullcontext()
        with ctx:
            kw = {} if backend == "dask" else {"backend": backend}
            par = joblib.Parallel(n_jobs=settings.n_jobs, return_as="generator_unordered", **kw)
            gen = par(joblib.delayed(tagged)(k, t) for k, t in enumerate(tasks))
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
