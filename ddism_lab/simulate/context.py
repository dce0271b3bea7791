"""Per-(network, design) arrays shared by the engines, in storage order."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddism_lab.network import Network
from ddism_lab.plant import Plant
from ddism_lab.simulate.settings import SimulationError

log = logging.getLogger("ddism_lab")


@dataclass
class _Context:
    """Per-(network, design) arrays shared by both engines."""

    network: Network
    plant: Plant
    N: int
    n: int
    m: int
    z: int
    K: np.ndarray
    CF: np.ndarray
    C: np.ndarray
    Theta: np.ndarray
    P: np.ndarray
    PR: np.ndarray
    B: np.ndarray
    pattern: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    a2a: bool
    a2a_weight: float
    order: np.ndarray  # storage row r holds subsystem order[r]


def _design_arrays(network: Network, block: Any, controller: str) -> dict[str, np.ndarray]:
    """Order the block by subsystem index and check that every subsystem can be simulated."""
    N = network.n_subsystems
    index = np.asarray(block.index, dtype=np.int64)
    if index.shape != (N,) or not np.array_equal(np.sort(index), np.arange(N)):
        raise SimulationError(
            f"the design block covers {index.size} subsystem(s) but the network has N={N}: "
            "simulate the block returned by the design of this network"
        )
    order = np.argsort(index, kind="stable")
    out = {
        "K": np.asarray(block.K, float)[order],
        "F": np.asarray(block.F, float)[order],
        "C": np.asarray(block.C, float)[order],
        "P": np.asarray(block.P, float)[order],
        "B_hat": np.asarray(block.B_hat, float)[order],
        "Theta": np.asarray(block.scalars["Theta"], float)[order],
    }
    need = ["K", "P"] + (["F", "C", "Theta"] if controller == "ism" else [])
    bad = np.zeros(N, bool)
    for name in need:
        a = out[name]
        bad |= ~np.isfinite(a.reshape(N, -1)).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise SimulationError(
            f"{int(bad.sum())} of {N} subsystem(s) have no usable design (NaN in "
            f"{'/'.join(need)}; first: subsystem {first}); the network can only be simulated "
            "when every subsystem is designed (see the design status in metrics.json)"
        )
    return out


def _locality_order(net: Any) -> np.ndarray | None:
    """A storage order of the subsystems with neighbours close together, or None.

    Depth-first preorder of the (undirected) interconnection, kept when it at least halves the
    mean index distance over the edges (e.g. the binary tree, whose breadth-first indices put
    a parent N/4 rows away from its children on average). Only the storage order changes:
    every subsystem sums its senders in the original order, so trajectories are bitwise the
    same; only the order of the network-wide sums (aggregates) differs.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, depth_first_order

    N = net.n_subsystems
    if net.kind != "sparse" or N < 1024 or net.indices.size == 0:
        return None
    rows = np.repeat(np.arange(N), np.diff(net.indptr))
    cols = np.asarray(net.indices)
    base = float(np.abs(rows - cols).mean())
    G = csr_matrix((np.ones(rows.size), (rows, cols)), shape=(N, N))
    G = G + G.T
    n_comp, labels = connected_components(G, directed=False)
    if n_comp > 64:
        return None
    parts = []
    for c in range(n_comp):
        start = int(np.flatnonzero(labels == c)[0])
        parts.append(depth_first_order(G, start, directed=False, return_predecessors=False))
    order = np.concatenate(parts).astype(np.int64)
    pos = np.empty(N, np.int64)
    pos[order] = np.arange(N)
    if float(np.abs(pos[rows] - pos[cols]).mean()) > 0.5 * base:
        return None
    return order


def _build_context(
    network: Network, block: Any, controller: str, *, reorder: bool = False
) -> _Context:
    arr = _design_arrays(network, block, controller)
    N, n = network.n_subsystems, network.n_states
    m = network.plant.n_inputs
    z = network.dictionary.n_features
    if arr["K"].shape != (N, m, z):
        raise SimulationError(
            f"block.K has shape {arr['K'].shape} but the network needs (N, m, z) = ({N}, {m}, {z})"
        )
    pattern = np.asarray(network.pattern, float)
    F = np.nan_to_num(arr["F"]) if controller != "ism" else arr["F"]
    C = np.nan_to_num(arr["C"]) if controller != "ism" else arr["C"]
    Theta = np.nan_to_num(arr["Theta"]) if controller != "ism" else arr["Theta"]
    CF = np.einsum("imn,inz->imz", C, F)  # C_i F_i of eq. transient_new
    PR = np.concatenate(
        [arr["K"].reshape(N, -1), CF.reshape(N, -1), C.reshape(N, -1), Theta[:, None]],
        axis=1,
    )  # fmt: skip
    net = network.interconnection
    a2a = net.kind == "all_to_all"
    if a2a:
        indptr = np.zeros(N + 1, np.int64)
        indices = np.zeros(1, np.int64)
        weights = np.zeros(1)
        weight = float(net.weight) if N > 1 else 0.0
    else:
        # writable copies: numba compiles read-only arrays (the topology's views) separately
        indptr = np.array(net.indptr, np.int64)
        indices = np.array(net.indices, np.int64)
        weights = np.array(net.weights, np.float64)
        weight = 0.0
    order = _locality_order(net) if reorder else None
    if order is None:
        order = np.arange(N, dtype=np.int64)
    else:
        inv = np.empty(N, np.int64)
        inv[order] = np.arange(N)
        deg = np.diff(indptr)[order]
        new_ptr = np.concatenate([[0], np.cumsum(deg)]).astype(np.int64)
        src = np.repeat(indptr[order], deg) + (
            np.arange(new_ptr[-1]) - np.repeat(new_ptr[:-1], deg)
        )
        indptr, indices, weights = new_ptr, inv[indices[src]], weights[src].copy()
        arr = {k: v[order] for k, v in arr.items()}
        F, C, Theta, CF, PR = F[order], C[order], Theta[order], CF[order], PR[order]
    return _Context(
        network=network,
        plant=Plant(network.plant),
        N=N,
        n=n,
        m=m,
        z=z,
        K=np.ascontiguousarray(arr["K"]),
        CF=np.ascontiguousarray(CF),
        C=np.ascontiguousarray(C),
        Theta=np.ascontiguousarray(Theta),
        P=np.ascontiguousarray(arr["P"].reshape(N, n * n)),
        PR=np.ascontiguousarray(PR),
        B=np.asarray(network.plant.B, float),
        pattern=pattern,
        indptr=indptr,
        indices=indices,
        weights=weights,
        a2a=a2a,
        a2a_weight=weight,
        order=order,
    )
