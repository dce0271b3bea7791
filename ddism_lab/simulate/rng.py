"""Counter-based random numbers: one splitmix64 mixer for numpy, the keys and the kernels.

The value drawn for (key, subsystem index, component, counter) is a pure function of these
four integers: it never depends on ``N``, on chunking or on the order of evaluation. The mixer
:func:`_mix64` and :func:`_uniform` are written once, here, and work on numpy ``uint64``
scalars and arrays; the generated kernel module compiles the same functions
(:func:`rng_source` hands over their source).

Examples
--------
>>> key = _stream_key(3, "random", 1)
>>> u = _uniform_np(key, np.arange(4), 1, 7)
>>> bool(((0.0 <= u) & (u < 1.0)).all()), u.shape
(True, (4,))
>>> float(_uniform_np(key, 2, 1, 7)) == float(u[2])
True
"""

from __future__ import annotations

import inspect
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from ddism_lab.simulate.settings import _box

__all__ = ["draw_initial_states", "rng_source"]

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_SH30, _SH27, _SH31, _SH11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO_M53 = 1.1102230246251565e-16  # 2**-53
_MASK64 = (1 << 64) - 1


def _mix64(z):  # noqa: ANN001, ANN202 - numpy uint64 scalar/array, or numba uint64
    """The splitmix64 finaliser (a bijection of 64-bit integers)."""
    z = (z ^ (z >> _SH30)) * _M1
    z = (z ^ (z >> _SH27)) * _M2
    return z ^ (z >> _SH31)


def _uniform(key, i, c, q):  # noqa: ANN001, ANN202 - numpy (broadcast) or numba scalars
    """Uniform [0, 1) for (index ``i``, component ``c``, counter ``q``) of stream ``key``."""
    h = _mix64(key + _GOLD * np.uint64(i + 1))
    h = _mix64(h + _GOLD * np.uint64(c + 1))
    h = _mix64(h + _GOLD * np.uint64(q + 1))
    return (h >> _SH11) * _TWO_M53


def _stream_key(seed: int, stream: str, *parts: int) -> np.uint64:
    """A 64-bit key from the root seed, a stream name and integers."""
    with np.errstate(over="ignore"):
        h = _mix64(np.uint64((int(seed) + 0x243F6A8885A308D3) & _MASK64))
        for p in (zlib.crc32(stream.encode()), *parts):
            h = _mix64(h + _GOLD * np.uint64((int(p) + 1) & _MASK64))
    return np.uint64(h)


def _uniform_np(key: np.uint64, i: Any, c: Any, q: Any) -> np.ndarray:
    """:func:`_uniform` for (index, component, counter) arrays broadcast together."""
    as_u = [np.asarray(v, dtype=np.int64) for v in (i, c, q)]
    with np.errstate(over="ignore"):
        return np.asarray(_uniform(np.uint64(key), *as_u), dtype=np.float64)


def rng_source() -> str:
    """Source of the constants, :func:`_mix64` and :func:`_uniform` for the kernel module."""
    lines = [
        f"_M1 = np.uint64({int(_M1):#x})",
        f"_M2 = np.uint64({int(_M2):#x})",
        f"_GOLD = np.uint64({int(_GOLD):#x})",
        "_SH30, _SH27, _SH31, _SH11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)",
        f"_TWO_M53 = {_TWO_M53!r}",
        "",
    ]
    for fn in (_mix64, _uniform):
        lines += ["", '@njit(cache=True, error_model="numpy")', inspect.getsource(fn)]
    return "\n".join(lines)


def draw_initial_states(
    n_subsystems: int, n_states: int, box: float | Sequence[float], *, seed: int, draw: int = 0
) -> np.ndarray:
    """Initial states uniform in a box, one independent stream per subsystem.

    Parameters
    ----------
    n_subsystems, n_states : int
        ``N`` and ``n``.
    box : float or (float, float)
        Half-width ``a`` (box ``[-a, a]``) or ``(lo, hi)``; the paper uses ``[-1, 1]``,
        ``[-5000, 5000]`` and ``[-5e5, 5e5]``.
    seed : int
        Root seed.
    draw : int
        Index of the draw (different draws are independent).

    Returns
    -------
    ndarray, shape (N, n)
        Entry ``(i, a)`` depends only on ``(seed, draw, i, a)``: not on ``N`` or on chunking.

    Examples
    --------
    >>> x0 = draw_initial_states(1000, 2, 5e5, seed=1)
    >>> bool(np.all(np.abs(x0) <= 5e5)), x0.shape
    (True, (1000, 2))
    """
    lo, hi = _box(box, "x0_box") if not isinstance(box, tuple) else box
    key = _stream_key(seed, "x0", draw)
    u = _uniform_np(key, np.arange(n_subsystems)[:, None], np.arange(n_states)[None, :], 0)
    return lo + (hi - lo) * u
