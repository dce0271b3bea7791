"""The design and the coupling laid out in storage order, shared by the engines.

A network is classes of subsystems: a homogeneous :class:`~ddism_lab.network.Network` is one
class coupled by its pattern (``D_ij = w_ij pattern``); a network described by classes (an
object with ``classes``, each with ``plant``, ``dictionary`` and ``members``, ``n_subsystems``
and ``coupling_matrix()``, e.g. :class:`ddism_lab.mixed.MixedNetwork`) with one design block
per class (local indices, in class order) is laid out class after class, its states padded
to the widest class, and coupled by the sparse matrix of all ``D_ij`` over the stacked states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ddism_lab.dictionary import Dictionary
from ddism_lab.network import Network
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.simulate.codegen import _KernelSpec
from ddism_lab.simulate.settings import SimulationError

__all__ = ["is_class_network"]


class _ClassNet(NamedTuple):
    """One class seen on its own (what the bounds of :mod:`.bounds` read of a network)."""

    plant: PlantSpec
    dictionary: Dictionary
    n_subsystems: int
    n_states: int


@dataclass
class _ClassRows:
    """One class in storage: rows ``lo:hi`` and its design, in storage order."""

    name: str
    lo: int
    hi: int
    spec: PlantSpec
    plant: Plant
    dictionary: Dictionary
    K: np.ndarray
    CF: np.ndarray
    C: np.ndarray
    Theta: np.ndarray
    P: np.ndarray  # (S, n * n)
    view: Any  # the class as a network of its own (for the bounds)
    block: Any  # its design block

    @property
    def n(self) -> int:
        return self.spec.n_states

    @property
    def m(self) -> int:
        return self.spec.n_inputs

    @property
    def z(self) -> int:
        return self.dictionary.n_features

    @property
    def B(self) -> np.ndarray:
        return np.asarray(self.spec.B, float)

    @property
    def rows(self) -> slice:
        return slice(self.lo, self.hi)


@dataclass
class _Context:
    """Per-(network, design) arrays shared by both engines (storage order).

    ``n``/``m`` are the widest class's; ``order[r]`` is the subsystem stored in row ``r``.
    ``coupling`` is the kernel spec's: ``pattern`` (one class; ``indptr``/``indices``/
    ``weights`` over rows, or the all-to-all operator) or ``matrix`` (``M`` over the stacked
    states, ``offsets`` of the classes in it; see :class:`~.params.DesignArrays`).
    """

    network: Any
    classes: list[_ClassRows]
    spec: _KernelSpec
    N: int
    n: int
    m: int
    PR: np.ndarray
    P: np.ndarray
    pattern: np.ndarray | None
    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    comps: np.ndarray
    sbase: np.ndarray
    a2a: bool
    a2a_weight: float
    order: np.ndarray  # storage row r holds subsystem order[r]
    M: Any = None
    offsets: np.ndarray | None = None

    @property
    def coupling(self) -> str:
        return self.spec.coupling

    @property
    def bounds(self) -> np.ndarray:
        return np.array([c.lo for c in self.classes] + [self.N], np.int64)

    @property
    def gamma_bounds(self) -> np.ndarray:
        """``Gamma`` of each row's class."""
        out = np.empty(self.N)
        for c in self.classes:
            out[c.rows] = float(c.spec.gamma_bound)
        return out


def is_class_network(network: Any) -> bool:
    """Whether ``network`` is described by classes (``classes`` and ``coupling_matrix()``)
    rather than by one plant and a coupling pattern array (a homogeneous network, simulated
    with the pattern coupling)."""
    one_class = hasattr(network, "plant") and isinstance(
        getattr(network, "pattern", None), np.ndarray
    )
    return not one_class and hasattr(network, "classes") and hasattr(network, "coupling_matrix")


def _build_context(network: Any, block: Any, controller: str, *, reorder: bool = False) -> _Context:
    """The storage layout of ``network`` and its design ``block`` (per-class blocks for a
    network of classes)."""
    if is_class_network(network):
        return _build_classes(network, block, controller)
    return _build_one_class(network, block, controller, reorder=reorder)


def _packed(C: np.ndarray, F: np.ndarray, K: np.ndarray, Theta: np.ndarray, controller: str):
    if controller != "ism":
        F, C, Theta = np.nan_to_num(F), np.nan_to_num(C), np.nan_to_num(Theta)
    CF = np.einsum("imn,inz->imz", C, F)  # C_i F_i of eq. transient_new
    S = K.shape[0]
    PR = np.concatenate(
        [K.reshape(S, -1), CF.reshape(S, -1), C.reshape(S, -1), Theta[:, None]], axis=1
    )
    return C, Theta, CF, PR


def _build_classes(network: Any, blocks: Sequence[Any], controller: str) -> _Context:
    """Classes one after another; the coupling matrix's columns as (row, component)."""
    classes = list(network.classes)
    if isinstance(blocks, dict) or len(blocks) != len(classes):
        raise SimulationError(
            f"a network of {len(classes)} classes needs one design block per class (in class "
            "order, local indices), e.g. MixedDesign.blocks"
        )
    N = int(network.n_subsystems)
    n_max = max(c.plant.n_states for c in classes)
    m_max = max(c.plant.n_inputs for c in classes)
    rows: list[_ClassRows] = []
    PRs, Ps, order = [], [], []
    lo = 0
    for c, b in zip(classes, blocks, strict=True):
        members = np.asarray(c.members, np.int64)
        S, n = members.size, c.plant.n_states
        view = _ClassNet(c.plant, c.dictionary, S, n)
        arr = _design_arrays(view, b, controller)  # local order 0..S-1 = members order
        C, Theta, CF, PR = _packed(arr["C"], arr["F"], arr["K"], arr["Theta"], controller)
        rows.append(
            _ClassRows(
                name=str(getattr(c, "name", f"class{len(rows)}")),
                lo=lo,
                hi=lo + S,
                spec=c.plant,
                plant=Plant(c.plant),
                dictionary=c.dictionary,
                K=np.ascontiguousarray(arr["K"]),
                CF=np.ascontiguousarray(CF),
                C=np.ascontiguousarray(C),
                Theta=np.ascontiguousarray(Theta),
                P=np.ascontiguousarray(arr["P"].reshape(S, n * n)),
                view=view,
                block=b,
            )
        )
        PRs.append(PR)
        Ps.append(rows[-1].P)
        order.append(members)
        lo += S
    if lo != N:
        raise SimulationError(f"the classes cover {lo} subsystem(s) but the network has N={N}")
    width = max(p.shape[1] for p in PRs)
    PR = np.zeros((N, width))
    P = np.zeros((N, n_max * n_max))
    for r, pr, pp in zip(rows, PRs, Ps, strict=True):
        PR[r.rows, : pr.shape[1]] = pr
        P[r.rows, : pp.shape[1]] = pp
    M, off = network.coupling_matrix()
    M = M.tocsr()
    M.sort_indices()
    # stacked index q of class k, member position s, state a: off[k] + s n_k + a
    q_row = np.empty(int(off[-1]), np.int64)
    q_comp = np.empty(int(off[-1]), np.int64)
    sbase = np.empty(N, np.int64)
    for k, r in enumerate(rows):
        S = r.hi - r.lo
        q_row[off[k] : off[k + 1]] = np.repeat(np.arange(r.lo, r.hi), r.n)
        q_comp[off[k] : off[k + 1]] = np.tile(np.arange(r.n), S)
        sbase[r.rows] = off[k] + np.arange(S) * r.n
    cols = np.asarray(M.indices, np.int64)
    return _Context(
        network=network,
        classes=rows,
        spec=_KernelSpec.build_classes([(r.spec, r.dictionary) for r in rows]),
        N=N,
        n=n_max,
        m=m_max,
        PR=PR,
        P=P,
        pattern=None,
        indptr=np.array(M.indptr, np.int64),
        indices=q_row[cols] if cols.size else np.zeros(1, np.int64),
        weights=np.array(M.data, np.float64) if cols.size else np.zeros(1),
        comps=q_comp[cols] if cols.size else np.zeros(1, np.int64),
        sbase=sbase,
        a2a=False,
        a2a_weight=0.0,
        order=np.concatenate(order),
        M=M,
        offsets=np.asarray(off, np.int64),
    )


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


def _build_one_class(
    network: Network, block: Any, controller: str, *, reorder: bool = False
) -> _Context:
    """A homogeneous network: one class, coupled by the pattern (the original layout)."""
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
    rows = _ClassRows(
        name=getattr(network.plant, "name", "") or "subsystems",
        lo=0,
        hi=N,
        spec=network.plant,
        plant=Plant(network.plant),
        dictionary=network.dictionary,
        K=np.ascontiguousarray(arr["K"]),
        CF=np.ascontiguousarray(CF),
        C=np.ascontiguousarray(C),
        Theta=np.ascontiguousarray(Theta),
        P=np.ascontiguousarray(arr["P"].reshape(N, n * n)),
        view=network,
        block=block,
    )
    return _Context(
        network=network,
        classes=[rows],
        spec=_KernelSpec.build(network.plant, network.dictionary, pattern),
        N=N,
        n=n,
        m=m,
        PR=np.ascontiguousarray(PR),
        P=rows.P,
        pattern=pattern,
        indptr=indptr,
        indices=indices,
        weights=weights,
        comps=np.zeros(1, np.int64),
        sbase=np.zeros(1, np.int64),
        a2a=a2a,
        a2a_weight=weight,
        order=order,
    )
