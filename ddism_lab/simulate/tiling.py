"""The plan of the time-tiled Euler kernel: blocks of rows, their ghost rows and coupling.

The kernel (:mod:`~ddism_lab.simulate.kernel_source`) advances ``steps`` steps over one block
of contiguous storage rows (whole reduction chunks, sized to stay in the core's cache) before
the next block. A block reads, within ``steps`` steps, the rows within ``steps`` in-edges of its
own rows: those become its *ghost* rows (copies stored after the ``N`` real rows, stepped with
the block). The plan's CSR is the network's with every edge from outside a block redirected to
that block's copy of the sender (same order of the senders, so the same sums), and the ghosts'
own in-edges kept where they stay inside the block's window (a ghost on the window's edge is
only read while it is still exact). When the ghosts would add more than ``max_ghost`` of the
rows (a hub, a dense graph) the number of steps is halved, down to one step and one block.

Examples
--------
>>> import numpy as np
>>> N = 4096  # a ring: each row reads its two neighbours
>>> i = np.arange(N)
>>> indptr = np.arange(0, 2 * N + 1, 2)
>>> indices = np.stack([(i - 1) % N, (i + 1) % N], axis=1).ravel()
>>> plan = plan_tiling(indptr, indices, np.ones(2 * N), N, chunk=256, row_bytes=512, steps=8)
>>> plan.steps, len(plan.bseg) - 1, plan.ghost.size  # 4 blocks, 2 x 8 ghosts each
(8, 4, 64)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tiling", "plan_tiling", "untiled"]

#: Bytes of a block's working set the plan aims at (the 512 KB L2 of one core of the measured EPYC).
CACHE_BYTES = 512 * 1024
#: Steps per pass over a block (8, 16 and 32 ran alike at N = 100,000; 1 was 20% slower).
STEPS = 16
#: Largest share of ghost rows (beside the N real rows) before the steps are halved.
MAX_GHOST = 0.05


@dataclass(frozen=True)
class Tiling:
    """A plan: ``steps`` per pass; segments ``seg`` (``lo, hi, chunk``: the block's ghost rows
    with chunk -1, then its chunks) of each block (``bseg``); the source row of each ghost
    ``N + g`` (``ghost``); the CSR with the ghost rows (``indptr``, ``indices``, ``weights``)."""

    steps: int
    seg: np.ndarray
    bseg: np.ndarray
    ghost: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray


def untiled(
    N: int, chunk: int, indptr: np.ndarray, indices: np.ndarray, weights: np.ndarray
) -> Tiling:
    """One block of every chunk, no ghosts, one step per pass (the one-step kernel's order)."""
    lo = np.arange(0, N, chunk, dtype=np.int64)
    seg = np.stack([lo, np.minimum(lo + chunk, N), np.arange(lo.size)], axis=1)
    return Tiling(
        1, seg.reshape(-1, 3), np.array([0, lo.size], np.int64), np.zeros(0, np.int64),
        indptr, indices, weights,
    )  # fmt: skip


def _edge_ids(indptr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The in-edge positions of ``rows`` (row after row, each row's in CSR order)."""
    start, deg = indptr[rows], indptr[rows + 1] - indptr[rows]
    total = int(deg.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    base = np.repeat(start - np.concatenate([[0], np.cumsum(deg)[:-1]]), deg)
    return base + np.arange(total)


def _ghosts(indptr: np.ndarray, indices: np.ndarray, lo: int, hi: int, steps: int) -> np.ndarray:
    """Rows outside ``lo:hi`` within ``steps`` in-edges of the block's rows (sorted)."""
    found: list[np.ndarray] = []
    frontier = np.arange(lo, hi)
    seen = np.zeros(0, np.int64)
    for _ in range(steps):
        nb = np.unique(indices[_edge_ids(indptr, frontier)])
        nb = nb[(nb < lo) | (nb >= hi)]
        nb = np.setdiff1d(nb, seen, assume_unique=True)
        if nb.size == 0:
            break
        found.append(nb)
        seen = np.union1d(seen, nb)
        frontier = nb
    return seen


def plan_tiling(
    indptr: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    N: int,
    *,
    chunk: int,
    row_bytes: int,
    steps: int | None = None,
    cache_bytes: int | None = None,
    max_ghost: float | None = None,
) -> Tiling:
    """The tiling of a network coupled by the CSR in-edges ``indptr``/``indices``/``weights``
    (storage rows): blocks of whole chunks with about ``cache_bytes`` of rows (``row_bytes``
    each), ``steps`` steps per pass (halved while the ghosts exceed ``max_ghost * N``); the
    defaults are the module's :data:`STEPS`, :data:`CACHE_BYTES` and :data:`MAX_GHOST`."""
    steps = STEPS if steps is None else steps
    cache_bytes = CACHE_BYTES if cache_bytes is None else cache_bytes
    max_ghost = MAX_GHOST if max_ghost is None else max_ghost
    indptr = np.asarray(indptr, np.int64)
    indices = np.asarray(indices, np.int64)
    per_block = max(1, cache_bytes // (row_bytes * chunk)) * chunk
    n_blocks = -(-N // per_block)
    while steps > 1 and n_blocks > 1:
        blocks = [(b * per_block, min(N, (b + 1) * per_block)) for b in range(n_blocks)]
        ghosts, total = [], 0
        for lo, hi in blocks:
            g = _ghosts(indptr, indices, lo, hi, steps)
            ghosts.append(g)
            total += g.size
            if total > max_ghost * N:
                break
        if total <= max_ghost * N:
            return _assemble(indptr, indices, weights, N, chunk, steps, blocks, ghosts)
        steps //= 2
    return untiled(N, chunk, indptr, indices, weights)


def _assemble(
    indptr: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    N: int,
    chunk: int,
    steps: int,
    blocks: list[tuple[int, int]],
    ghosts: list[np.ndarray],
) -> Tiling:
    """The plan's segments and CSR (the real rows' edges redirected to their block's ghosts)."""
    new_idx = indices.copy()
    g_ptr, g_idx, g_w, seg, bseg = [np.zeros(1, np.int64)], [], [], [], [0]
    base = N
    for (lo, hi), gh in zip(blocks, ghosts, strict=True):

        def local(t: np.ndarray, lo: int = lo, hi: int = hi, gh: np.ndarray = gh, base: int = base):
            """Rows of this block's window for senders ``t`` (-1: outside the window)."""
            out = np.full(t.shape, -1, np.int64)
            own = (t >= lo) & (t < hi)
            out[own] = t[own]
            pos = np.searchsorted(gh, t[~own])
            pos_c = np.minimum(pos, max(gh.size - 1, 0))
            hit = (pos < gh.size) & (gh[pos_c] == t[~own]) if gh.size else np.zeros(pos.shape, bool)
            out[np.flatnonzero(~own)[hit]] = base + pos[hit]
            return out

        e0, e1 = indptr[lo], indptr[hi]
        new_idx[e0:e1] = local(indices[e0:e1])  # every sender of an own row is in the window
        if gh.size:
            seg.append((base, base + gh.size, -1))
            eid = _edge_ids(indptr, gh)
            tgt = local(indices[eid])
            keep = tgt >= 0
            deg = np.diff(indptr)[gh]
            row_of = np.repeat(np.arange(gh.size), deg)
            g_ptr.append(np.bincount(row_of[keep], minlength=gh.size).astype(np.int64))
            g_idx.append(tgt[keep])
            g_w.append(weights[eid][keep])
        seg.extend((c, min(c + chunk, hi), c // chunk) for c in range(lo, hi, chunk))
        bseg.append(len(seg))
        base += gh.size
    ghost = np.concatenate(ghosts).astype(np.int64)
    gdeg = np.concatenate(g_ptr)
    ptr = np.concatenate([indptr, indptr[-1] + np.cumsum(gdeg[1:])]).astype(np.int64)
    return Tiling(
        steps=steps,
        seg=np.array(seg, np.int64).reshape(-1, 3),
        bseg=np.array(bseg, np.int64),
        ghost=ghost,
        indptr=ptr,
        indices=np.concatenate([new_idx, *g_idx]).astype(np.int64),
        weights=np.concatenate([np.asarray(weights, np.float64), *g_w]),
    )
