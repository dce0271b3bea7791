"""Random topologies: Erdos-Renyi and Watts-Strogatz small worlds (seeded, O(N + E))."""

from __future__ import annotations

import math

import numpy as np

from ddism_lab.topology.base import (
    Interconnection,
    TopologyError,
    _check_bool,
    _check_float,
    _check_int,
    _check_prob,
)
from ddism_lab.topology.regular import _from_pairs, _from_senders

__all__ = ["erdos_renyi", "small_world"]

_SMALL_WORLD_ROUNDS = 16


def _bernoulli_positions(total: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted positions in ``[0, total)`` kept independently with probability ``p``.

    Geometric skipping (Batagelj & Brandes 2005): ``O(kept)`` time and memory.
    """
    if total == 0 or p == 0.0:
        return np.zeros(0, dtype=np.int64)
    if p == 1.0:
        return np.arange(total, dtype=np.int64)
    mean = p * total
    chunk = int(mean + 6.0 * math.sqrt(mean) + 64)
    parts: list[np.ndarray] = []
    last = -1
    while True:
        gaps = np.minimum(rng.geometric(p, size=chunk), total + 1)
        pos = last + np.cumsum(gaps)
        beyond = pos >= total
        if beyond.any():
            parts.append(pos[: int(np.argmax(beyond))])
            break
        parts.append(pos)
        last = int(pos[-1])
    return np.concatenate(parts)


def erdos_renyi(
    n_subsystems: int, p: float, weight: float, *, seed: int, directed: bool = True
) -> Interconnection:
    """Erdos-Renyi ``G(N, p)`` network, ``O(N + E)`` time and memory.

    Directed: each ordered pair ``j -> i`` (``i != j``) is present independently with
    probability ``p``. Undirected: each unordered pair is present with probability ``p`` and
    feeds both ways (symmetric). The present pairs are drawn by geometric skipping over the
    row-major enumeration of all pairs, which is exactly Bernoulli(``p``) per pair and never
    forms anything of size ``N**2``.

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1`` (at most ``2**31``).
    p : float
        Edge probability in ``[0, 1]``; mean in-degree ``p (N - 1)``.
    weight : float
        Uniform coupling weight.
    seed : int
        Seed of ``numpy.random.default_rng``; same seed, same graph.
    directed : bool, default True
        Directed or symmetric network.

    Returns
    -------
    Interconnection

    Examples
    --------
    >>> net = erdos_renyi(1000, 0.01, 1.0, seed=1, directed=False)
    >>> net.is_symmetric(), net == erdos_renyi(1000, 0.01, 1.0, seed=1, directed=False)
    (True, True)
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    if n > 2**31:
        raise TopologyError(f"topology.n_subsystems must be <= 2**31 for erdos_renyi, got {n}")
    prob = _check_prob(p, "topology.p")
    w = _check_float(weight, "topology.weight")
    sd = _check_int(seed, "topology.seed")
    dirc = _check_bool(directed, "topology.directed")
    rng = np.random.default_rng(sd)
    params = {"p": prob, "seed": sd, "directed": dirc, "weight": w}
    if dirc:
        pos = _bernoulli_positions(n * (n - 1), prob, rng)
        if n == 1:
            recv = send = pos
        else:
            recv, r = np.divmod(pos, n - 1)
            send = r + (r >= recv)
        counts = np.bincount(recv, minlength=n)
        return _from_senders("erdos_renyi", n, send, counts, w, params)
    # unordered pairs (a, b), b < a, enumerated as pos = a (a - 1) / 2 + b
    pos = _bernoulli_positions(n * (n - 1) // 2, prob, rng)
    a = np.floor((1.0 + np.sqrt(1.0 + 8.0 * pos.astype(np.float64))) / 2.0).astype(np.int64)
    a -= (a * (a - 1) // 2) > pos
    a += ((a + 1) * a // 2) <= pos
    b = pos - a * (a - 1) // 2
    recv = np.concatenate([a, b])
    send = np.concatenate([b, a])
    return _from_pairs("erdos_renyi", n, recv, send, np.full(recv.size, w), params)


def small_world(
    n_subsystems: int, k: int, beta: float, weight: float, *, seed: int
) -> Interconnection:
    """Watts-Strogatz small-world network (symmetric).

    Start from a ring lattice where every node is linked to its ``k / 2`` nearest neighbours
    on each side; each lattice edge ``(u, u + j)`` is then rewired with probability ``beta``
    to ``(u, v')`` with ``v'`` uniform among the nodes that are neither ``u``, the old
    endpoint, nor already linked to ``u`` (so no self loops or duplicates).

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1``.
    k : int
        Even lattice degree, ``0 <= k <= N - 1``.
    beta : float
        Rewiring probability in ``[0, 1]``.
    weight : float
        Uniform coupling weight.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    Interconnection

    Notes
    -----
    Vectorised: all rewired edges draw their new endpoint at once and conflicting draws are
    redrawn (a few rounds, then an exact per-edge draw among the allowed nodes). This is
    Watts-Strogatz up to the order in which conflicts are resolved, so graphs differ from
    networkx's for the same seed. An edge whose node is already linked to everybody keeps
    its endpoint (as in networkx); an edge waiting for rewiring keeps its old pair reserved.
    The number of undirected links is always ``N k / 2``.

    Examples
    --------
    >>> net = small_world(20, 4, 0.0, 1.0, seed=0)
    >>> net.senders(0)[0]
    array([ 1,  2, 18, 19])
    >>> small_world(20, 4, 0.3, 1.0, seed=0).n_edges
    80
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    kk = _check_int(k, "topology.k")
    if kk % 2 or kk > n - 1:
        raise TopologyError(f"topology.k must be even and <= N - 1 = {n - 1}, got {k!r}")
    b = _check_prob(beta, "topology.beta")
    w = _check_float(weight, "topology.weight")
    sd = _check_int(seed, "topology.seed")
    rng = np.random.default_rng(sd)
    params = {"k": kk, "beta": b, "seed": sd, "weight": w}
    half = kk // 2
    # lattice edges in networkx order: j outer, u inner
    u = np.tile(np.arange(n, dtype=np.int64), half)
    v = (u + np.repeat(np.arange(1, half + 1, dtype=np.int64), n)) % n
    if u.size and b > 0.0 and kk < n - 1:
        v = _rewire(n, u, v, rng.random(u.size) < b, rng)
    recv = np.concatenate([u, v])
    send = np.concatenate([v, u])
    return _from_pairs("small_world", n, recv, send, np.full(recv.size, w), params)


def _rewire(
    n: int, u: np.ndarray, v: np.ndarray, mask: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """New second endpoints for the undirected edges ``(u, v)`` selected by ``mask``.

    As in the sequential algorithm, an edge waiting to be rewired still occupies its old pair
    until it has found a new one, so nobody else can take that pair meanwhile.
    """

    def key(a: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.minimum(a, c) * n + np.maximum(a, c)

    def taken(keys: np.ndarray, table: np.ndarray) -> np.ndarray:
        if table.size == 0:
            return np.zeros(keys.shape, dtype=bool)
        pos = np.minimum(np.searchsorted(table, keys), table.size - 1)
        return table[pos] == keys

    v = v.copy()
    kept = np.sort(key(u[~mask], v[~mask]))
    pending = np.flatnonzero(mask)
    accepted = np.zeros(0, dtype=np.int64)
    for _ in range(_SMALL_WORLD_ROUNDS):
        if pending.size == 0:
            break
        uu, vv = u[pending], v[pending]
        reserved = np.sort(key(uu, vv))
        cand = rng.integers(0, n, size=pending.size)
        keys = key(uu, cand)
        ok = (cand != uu) & (cand != vv)
        ok &= ~taken(keys, kept) & ~taken(keys, accepted) & ~taken(keys, reserved)
        # among this round's candidates the first occurrence of a pair wins
        _, first = np.unique(np.where(ok, keys, -1 - np.arange(keys.size)), return_index=True)
        winner = np.zeros(keys.size, dtype=bool)
        winner[first] = True
        ok &= winner
        v[pending[ok]] = cand[ok]
        accepted = np.sort(np.concatenate([accepted, keys[ok]]))
        pending = pending[~ok]
    if pending.size:  # exact sequential fallback, only reached for dense or unlucky draws
        used = set(kept.tolist()) | set(accepted.tolist())
        used |= set(key(u[pending], v[pending]).tolist())
        for e in pending.tolist():
            a, old = int(u[e]), int(v[e])
            allowed = [
                x for x in range(n) if x not in (a, old) and min(a, x) * n + max(a, x) not in used
            ]
            if allowed:  # otherwise node a is linked to everybody: keep the edge (as networkx)
                new = int(allowed[rng.integers(len(allowed))])
                used.discard(min(a, old) * n + max(a, old))
                used.add(min(a, new) * n + max(a, new))
                v[e] = new
    return v
