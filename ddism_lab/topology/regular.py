"""Regular topologies: the paper's five networks (Section V) and grids/tori."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ddism_lab.topology.base import (
    Interconnection,
    _check_bool,
    _check_float,
    _check_int,
)

__all__ = ["fully_connected", "ring", "line", "star", "binary_tree", "grid"]


# ----------------------------------------------------------------------------------------------
# Builders
# ----------------------------------------------------------------------------------------------


def _from_senders(
    name: str, n: int, senders: np.ndarray, counts: np.ndarray, weight: float, params: dict
) -> Interconnection:
    """Uniform-weight sparse network from row-ordered senders and per-receiver counts."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    senders = np.asarray(senders, dtype=np.int64)
    return Interconnection(
        name,
        n,
        "sparse",
        indptr,
        senders,
        np.full(senders.shape[0], weight, dtype=np.float64),
        None,
        params,
    )


def _from_pairs(
    name: str, n: int, recv: np.ndarray, send: np.ndarray, weights: np.ndarray, params: dict
) -> Interconnection:
    """Sparse network from unsorted, duplicate-free ``(receiver, sender)`` pairs."""
    order = np.lexsort((send, recv))
    recv, send, weights = recv[order], send[order], weights[order]
    counts = np.bincount(recv, minlength=n)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    return Interconnection(
        name,
        n,
        "sparse",
        indptr,
        send.astype(np.int64, copy=False),
        weights.astype(np.float64, copy=False),
        None,
        params,
    )


def _chain(
    name: str, n: int, parent: Callable[[np.ndarray], np.ndarray], weight: float, params: dict
) -> Interconnection:
    """Node 0 receives nothing; node ``c >= 1`` receives from ``parent(c)``."""
    counts = np.ones(n, dtype=np.int64)
    counts[0] = 0
    return _from_senders(name, n, parent(np.arange(1, n, dtype=np.int64)), counts, weight, params)


def fully_connected(n_subsystems: int, weight: float) -> Interconnection:
    """Every subsystem receives from all others (paper Section V-A, eq. ``ex1``).

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1``.
    weight : float
        Uniform coupling weight (``5e-4`` in the paper).

    Returns
    -------
    Interconnection
        ``kind="all_to_all"``; ``O(1)`` storage.

    Examples
    --------
    >>> net = fully_connected(1000, 5e-4)
    >>> net.kind, net.n_edges, net.nbytes()
    ('all_to_all', 999000, 0)
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return Interconnection("fully_connected", n, "all_to_all", weight=w, params={"weight": w})


def ring(n_subsystems: int, weight: float) -> Interconnection:
    """Subsystem ``i`` receives from ``i - 1``; subsystem 0 from ``N - 1`` (eq. ``ex2``).

    For ``N = 1`` the only candidate is a self loop, so the network has no edges.

    Examples
    --------
    >>> ring(4, 0.01).indices
    array([3, 0, 1, 2])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    params = {"weight": w}
    if n == 1:
        return _from_senders("ring", 1, np.zeros(0, np.int64), np.zeros(1, np.int64), w, params)
    senders = (np.arange(n, dtype=np.int64) - 1) % n
    return _from_senders("ring", n, senders, np.ones(n, dtype=np.int64), w, params)


def line(n_subsystems: int, weight: float) -> Interconnection:
    """Subsystem ``i >= 1`` receives from ``i - 1``; subsystem 0 receives nothing.

    Examples
    --------
    >>> line(4, 0.01).in_degree()
    array([0, 1, 1, 1])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("line", n, lambda c: c - 1, w, {"weight": w})


def star(n_subsystems: int, weight: float) -> Interconnection:
    """Every leaf ``1..N-1`` receives from the hub 0; the hub receives nothing (eq. ``ex4``).

    Examples
    --------
    >>> star(5, 0.01).senders(3)
    (array([0]), array([0.01]))
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("star", n, np.zeros_like, w, {"weight": w})


def binary_tree(n_subsystems: int, weight: float) -> Interconnection:
    """Child ``c`` receives from its parent ``(c - 1) // 2``; the root 0 receives nothing.

    This is the paper's ``i in {2j, 2j + 1}`` receives from ``j`` (1-based) in 0-based form.
    The paper uses ``N = 2**l - 1`` (complete tree) but any ``N >= 1`` is accepted.

    Examples
    --------
    >>> binary_tree(7, 1.0).indices
    array([0, 0, 1, 1, 2, 2])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("binary_tree", n, lambda c: (c - 1) // 2, w, {"weight": w})


def grid(rows: int, cols: int, weight: float, *, periodic: bool = False) -> Interconnection:
    """2-D 4-neighbour grid (torus when ``periodic``); node ``r * cols + c``.

    Each node receives from its up to 4 neighbours. On a periodic grid with ``rows <= 2`` or
    ``cols <= 2`` wrapped neighbours coincide or equal the node itself; such duplicates and
    self loops are removed, so e.g. a ``2 x 3`` torus has in-degree 3.

    Parameters
    ----------
    rows, cols : int
        Grid size (``>= 1`` each).
    weight : float
        Uniform coupling weight.
    periodic : bool, default False
        Wrap around both directions.

    Returns
    -------
    Interconnection
        Symmetric sparse network named ``"grid"`` or ``"torus"``.

    Examples
    --------
    >>> grid(3, 3, 1.0).senders(4)[0]
    array([1, 3, 5, 7])
    >>> grid(3, 3, 1.0, periodic=True).senders(0)[0]
    array([1, 2, 3, 6])
    """
    nr = _check_int(rows, "topology.rows", 1)
    nc = _check_int(cols, "topology.cols", 1)
    w = _check_float(weight, "topology.weight")
    per = _check_bool(periodic, "topology.periodic")
    n = nr * nc
    r = np.repeat(np.arange(nr, dtype=np.int64), nc)
    c = np.tile(np.arange(nc, dtype=np.int64), nr)
    me = r * nc + c
    cand = np.empty((n, 4), dtype=np.int64)
    for k, (dr, dc) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
        rr, cc = r + dr, c + dc
        if per:
            rr %= nr
            cc %= nc
            cand[:, k] = rr * nc + cc
        else:
            ok = (rr >= 0) & (rr < nr) & (cc >= 0) & (cc < nc)
            cand[:, k] = np.where(ok, rr * nc + cc, -1)
    cand[cand == me[:, None]] = -1
    cand.sort(axis=1)
    dup = np.zeros_like(cand, dtype=bool)
    dup[:, 1:] = cand[:, 1:] == cand[:, :-1]
    cand[dup] = -1
    valid = cand >= 0
    return _from_senders(
        "torus" if per else "grid",
        n,
        cand[valid],
        valid.sum(axis=1),
        w,
        {"rows": nr, "cols": nc, "periodic": per, "weight": w},
    )
