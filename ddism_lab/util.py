"""Small helpers shared by the config, the CLI, the simulator and the recorders.

* :func:`to_plain`: DictConfig/ListConfig -> plain containers.
* :func:`unknown_key_message`: the one-line "not a known key ... did you mean" message of the
  closed config sections.
* :func:`worker_initializer` / :func:`die_with_parent`: worker processes (loky, multiprocessing)
  that die with their parent, also on SIGKILL, and leave Ctrl-C to it.
* :func:`json_safe`, :func:`dumps_strict`, :func:`write_json_atomic`: the project's strict JSON
  (RFC 8259): numpy scalars and arrays become numbers and lists, and every non-finite number
  (NaN, +inf, -inf) is written as ``null``, so ``jq``, JavaScript and other strict parsers read
  every file the project writes.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import signal
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "to_plain",
    "unknown_key_message",
    "json_safe",
    "dumps_strict",
    "write_json_atomic",
    "die_with_parent",
    "worker_initializer",
]


def to_plain(cfg: Any) -> Any:
    """DictConfig/ListConfig -> plain dict/list (interpolations resolved); others unchanged.

    Examples
    --------
    >>> from omegaconf import OmegaConf
    >>> to_plain(OmegaConf.create({"a": 1, "b": "${a}"}))
    {'a': 1, 'b': 1}
    >>> to_plain([1, 2])
    [1, 2]
    """
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, DictConfig | ListConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return cfg


def unknown_key_message(where: str, key: str, allowed: Iterable[str]) -> str:
    """One line for a key that a closed config section does not have.

    Parameters
    ----------
    where : str
        The dotted section (``"design"``; ``""`` for the root).
    key : str
        The unknown key.
    allowed : iterable of str
        The section's keys.

    Examples
    --------
    >>> print(unknown_key_message("design", "kapa", ["kappa", "mu", "objective"]))
    design.kapa is not a known key of design (did you mean design.kappa?); known: kappa, mu, objective
    >>> print(unknown_key_message("", "sed", ["seed", "resume"]))
    sed is not a known key of the config (did you mean seed?); known: resume, seed
    """
    allowed = sorted(str(a) for a in allowed)
    full = f"{where}.{key}" if where else str(key)
    close = difflib.get_close_matches(str(key), allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {where + '.' if where else ''}{close[0]}?)" if close else ""
    return (
        f"{full} is not a known key of {where or 'the config'}{hint}; known: {', '.join(allowed)}"
    )


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes as strict JSON.

    Non-finite floats become ``None``; numpy scalars and arrays become Python numbers and lists;
    paths become strings; mappings and sequences are converted recursively.

    Examples
    --------
    >>> import numpy as np
    >>> json_safe({"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64(2.5),
    ...            "d": np.array([1, 2]), "e": np.int64(3)})
    {'a': None, 'b': [1.0, None], 'c': 2.5, 'd': [1, 2], 'e': 3}
    """
    if isinstance(obj, bool) or obj is None or isinstance(obj, str | int):
        return obj
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k) if not isinstance(k, str) else k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    try:
        import numpy as np

        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return json_safe(float(obj))
        if isinstance(obj, np.ndarray):
            return json_safe(obj.tolist())
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, list | tuple | set | frozenset):
        return [json_safe(v) for v in obj]
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_strict(obj: Any, **kw: Any) -> str:
    """:func:`json.dumps` of :func:`json_safe` ``(obj)`` with ``allow_nan=False``.

    Examples
    --------
    >>> dumps_strict({"kappa": float("nan"), "N": 8})
    '{"kappa": null, "N": 8}'
    """
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


def write_json_atomic(path: str | Path, obj: Any, *, indent: int | None = 2) -> None:
    """Write strict JSON (:func:`dumps_strict`) to ``path`` via a temporary file and a rename.

    The file is never half-written: readers see the old content or the new one. The temporary
    name carries the process id, so two writers of one path do not clobber each other's
    temporary file.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    text = dumps_strict(obj, indent=indent)
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


_DEATH_SIGNAL_SET = False


def die_with_parent(parent: int) -> None:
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
    return die_with_parent, (os.getpid(),)
