"""A network: classes of subsystems over one interconnection, and their coupling patterns.

A network of ``N`` subsystems is a list of :class:`SubsystemClass` (each: a name, the true
plant, the dictionary ``Z_c`` given to the designer, its members and its validated
``data``/``design``/``ism`` settings) over one :class:`~ddism_lab.topology.Interconnection`.
A homogeneous network -- every network of the paper -- is one class whose members are
``0..N-1``. The coupling block between a receiver ``i`` of class ``a`` and a sender ``j`` of
class ``b`` is ``D_ij = w_ij Pi_ab`` with ``Pi_ab`` an ``n_a x n_b`` pattern (default: the
rectangular identity).

With one class all blocks of the row ``D_i = [D_i1 ... D_iN]`` share one pattern, so
``||D_i||^2 = (sum_j w_ij^2) ||Pi||^2`` exactly (``D_i D_i' = sum_j w_ij^2 Pi Pi'``); with
several classes ``||D_i||`` is computed from the blocks of its senders. The designer receives
``D_i`` restricted to the senders of ``i`` (or, for the all-to-all operator of one class, one
aggregated block acting on ``sum_{j != i} x_j``) plus the exact ``||D_i||``: memory per
subsystem never grows with ``N``.

Config of several classes (see ``conf/experiment/mixed_ring.yaml``)::

    classes:
      - name: paper
        plant: {...}            # a full plant spec (as in conf/plant)
        dictionary: {...}       # a dictionary spec (as in conf/dictionary)
        members: {stride: 2, offset: 0}   # or {indices: [...]} or {range: [lo, hi]}
        data: {T: 10}           # overrides of the data / design / ism groups
    coupling_patterns:
      paper<-motor: [[0, 0, 0], [0, 1, 0]]   # receiver<-sender, n_recv x n_send

Examples
--------
>>> from ddism_lab.plant import paper_plant_spec
>>> from ddism_lab.topology import ring
>>> net = Network(paper_plant_spec(), Dictionary.paper_extended(), ring(4, 0.01), np.eye(2))
>>> [c.name for c in net.classes], net.n_states, net.D_norm().round(4).tolist()
(['paper_nonlinear'], 2, [0.01, 0.01, 0.01, 0.01])
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ddism_lab.dictionary import Dictionary
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.topology import Interconnection, TopologyError, build_topology

__all__ = ["SubsystemClass", "Network", "build_network"]


@dataclass
class SubsystemClass:
    """One class of subsystems: same plant, same dictionary, same settings.

    Attributes
    ----------
    name : str
    plant : PlantSpec
        True dynamics (data collection and simulation only; never seen by the designer).
    dictionary : Dictionary
        Candidate basis ``Z_c`` given to the designer.
    members : ndarray of int
        Sorted global indices of the class's subsystems.
    settings : RunSettings or None
        The validated settings of the class (the run's merged with the class's overrides,
        :func:`ddism_lab.network_config.network_from_config`); ``None``: the run's own. Typed
        loosely here so that the network model does not depend on the config module.
    """

    name: str
    plant: PlantSpec
    dictionary: Dictionary
    members: np.ndarray
    settings: Any = None

    def __post_init__(self) -> None:
        self.members = np.asarray(self.members, dtype=np.int64)
        if self.dictionary.n_states != self.plant.n_states:
            raise ValueError(
                f"class {self.name!r}: dictionary.n_states={self.dictionary.n_states} but the "
                f"plant has {self.plant.n_states} states"
            )

    @property
    def n_subsystems(self) -> int:
        """``S_c``, the number of members."""
        return int(self.members.size)

    @property
    def n_states(self) -> int:
        """``n_c``."""
        return self.plant.n_states

    @property
    def n_inputs(self) -> int:
        """``m_c``."""
        return self.plant.n_inputs


class Network:
    """Classes of subsystems over one interconnection (``D_ij = w_ij Pi_{c(i) c(j)}``).

    ``Network(plant, dictionary, interconnection, pattern)`` is the homogeneous network (one
    class, members ``0..N-1``, ``Pi = pattern``); ``Network(interconnection=...,
    classes=[...], patterns={(a, b): Pi_ab})`` the general one. With one class the
    properties ``plant``, ``dictionary``, ``pattern`` and ``n_states`` give that class's.

    Attributes
    ----------
    classes : list of SubsystemClass
    interconnection : Interconnection
        Who feeds whom.
    patterns : dict of (int, int) -> ndarray
        ``Pi_ab`` given explicitly (receiver class ``a``, sender class ``b``).
    class_of, local_of : ndarray of int, shape (N,)
        The class of every subsystem and its position among the class's members.
    """

    def __init__(
        self,
        plant: PlantSpec | None = None,
        dictionary: Dictionary | None = None,
        interconnection: Interconnection | None = None,
        pattern: Any = None,
        *,
        classes: Sequence[SubsystemClass] | None = None,
        patterns: Mapping[tuple[int, int], Any] | None = None,
    ) -> None:
        if interconnection is None:
            raise TypeError("Network needs an interconnection")
        N = interconnection.n_subsystems
        if classes is None:
            if plant is None or dictionary is None:
                raise TypeError("Network needs a plant and a dictionary, or classes=[...]")
            if dictionary.n_states != plant.n_states:
                raise ValueError(
                    f"dictionary.n_states={dictionary.n_states} but plant has "
                    f"{plant.n_states} states"
                )
            classes = [SubsystemClass(plant.name, plant, dictionary, np.arange(N))]
            patterns = {(0, 0): np.eye(plant.n_states) if pattern is None else pattern}
        elif plant is not None or dictionary is not None or pattern is not None:
            raise TypeError("give either plant/dictionary/pattern (one class) or classes")
        self.classes = list(classes)
        self.interconnection = interconnection
        self.patterns = {}
        for (a, b), M in (patterns or {}).items():
            M = np.asarray(M, dtype=float)
            want = (self.classes[a].n_states, self.classes[b].n_states)
            if M.shape != want:
                raise TopologyError(
                    f"topology.pattern has shape {M.shape} but the plant has n={want[0]} "
                    f"states: give an {want[0]} x {want[1]} matrix"
                    if len(self.classes) == 1
                    else f"coupling_patterns[{self.classes[a].name}<-{self.classes[b].name}] "
                    f"has shape {M.shape}; it must be n_recv x n_send = {want[0]} x {want[1]}"
                )
            self.patterns[(a, b)] = M
        self.class_of, self.local_of = _partition(self.classes, N)

    # -- the network ------------------------------------------------------------------------
    @property
    def n_subsystems(self) -> int:
        """``N``."""
        return self.interconnection.n_subsystems

    @property
    def n_classes(self) -> int:
        """Number of subsystem classes (1: a homogeneous network)."""
        return len(self.classes)

    def pattern_of(self, a: int, b: int) -> np.ndarray:
        """``Pi_ab`` (``n_a x n_b``): receiver class ``a``, sender class ``b``."""
        got = self.patterns.get((a, b))
        if got is not None:
            return got
        return np.eye(self.classes[a].n_states, self.classes[b].n_states)

    # -- the one class of a homogeneous network ---------------------------------------------
    def _only(self, what: str) -> SubsystemClass:
        if len(self.classes) != 1:
            raise AttributeError(
                f"network.{what} is defined for one class; this network has "
                f"{len(self.classes)} ({', '.join(c.name for c in self.classes)}): use "
                f"network.classes[k].{what}"
            )
        return self.classes[0]

    @property
    def plant(self) -> PlantSpec:
        """True dynamics of the one class (data collection and the simulator only)."""
        return self._only("plant").plant

    @property
    def dictionary(self) -> Dictionary:
        """Candidate basis ``Z_i`` of the one class."""
        return self._only("dictionary").dictionary

    @property
    def pattern(self) -> np.ndarray:
        """Coupling block pattern ``Pi`` (``n x n``) of the one class."""
        self._only("pattern")
        return self.pattern_of(0, 0)

    @property
    def n_states(self) -> int:
        """``n_i`` of the one class."""
        return self._only("n_states").n_states

    # -- coupling seen by the designer ------------------------------------------------------
    def D_norm(self) -> np.ndarray:
        """``||D_i||`` for all subsystems, shape (N,)."""
        if len(self.classes) == 1:
            net = self.interconnection
            return np.sqrt(net.in_weight_sq_sum()) * np.linalg.norm(self.pattern_of(0, 0), 2)
        out = np.zeros(self.n_subsystems)
        for c in self.classes:
            out[c.members] = self.coupling_for(c.members)[1]
        return out

    def coupling_for(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D_i`` over the senders (zero-padded to a common width) and ``||D_i||`` for ``rows``.

        ``rows`` are global indices of subsystems of one class. Returns ``D`` of shape
        (S, n_c, width) and ``D_norm`` of shape (S,).
        """
        rows = np.asarray(rows, dtype=np.int64)
        if len(self.classes) == 1:
            return self._coupling_one_class(rows)
        return self._coupling_blocks(rows)

    def _coupling_one_class(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.classes[0].n_states
        pattern = self.pattern_of(0, 0)
        net = self.interconnection
        norms = self.D_norm()[rows]
        if net.kind == "all_to_all":
            D = np.broadcast_to(net.weight * pattern, (rows.size, n, n)).copy()
            if net.n_subsystems == 1:
                D[:] = 0.0
            return D, norms
        deg = (net.indptr[rows + 1] - net.indptr[rows]).astype(np.int64)
        kmax = int(deg.max(initial=0))
        D = np.zeros((rows.size, n, n * kmax))
        for r, i in enumerate(rows):
            lo = net.indptr[i]
            for k in range(deg[r]):
                D[r, :, k * n : (k + 1) * n] = net.weights[lo + k] * pattern
        return D, norms

    def _coupling_blocks(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kinds = np.unique(self.class_of[rows])
        if kinds.size > 1:
            raise ValueError("coupling_for: the rows must belong to one class")
        k = int(kinds[0]) if kinds.size else 0
        n = self.classes[k].n_states
        csr = self._csr()
        blocks, widths = [], []
        for i in rows:
            lo, hi = csr.indptr[i], csr.indptr[i + 1]
            parts = [
                w * self.pattern_of(k, int(self.class_of[j]))
                for j, w in zip(csr.indices[lo:hi], csr.data[lo:hi], strict=True)
            ]
            Di = np.hstack(parts) if parts else np.zeros((n, 0))
            blocks.append(Di)
            widths.append(Di.shape[1])
        p = max(widths, default=0)
        D = np.zeros((rows.size, n, p))
        norms = np.zeros(rows.size)
        for r, Di in enumerate(blocks):
            D[r, :, : Di.shape[1]] = Di
            norms[r] = np.linalg.norm(Di, 2) if Di.size else 0.0
        return D, norms

    def _csr(self) -> sp.csr_matrix:
        csr = getattr(self, "_csr_cache", None)
        if csr is None:
            csr = self._csr_cache = self.interconnection.to_scipy().tocsr()
        return csr

    def class_view(self, k: int) -> Network:
        """Class ``k`` as a one-class network over its members (local indices ``0..S_k-1``).

        Its interconnection holds the edges among the class's members only; its
        :meth:`coupling_for` and :meth:`D_norm` are the whole network's (every sender of
        every class). A one-class network is its own view.
        """
        if len(self.classes) == 1:
            return self
        return _ClassView(self, k)

    # -- coupling seen by the simulator -----------------------------------------------------
    def coupling_matrix(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """The sparse ``sum n_i x sum n_i`` matrix of all ``D_ij`` in class-contiguous order.

        Returns the matrix and the offsets of the classes in the stacked state vector (the
        states of class ``k`` are ``X[off[k]:off[k+1]].reshape(S_k, n_k)``).
        """
        sizes = [c.members.size * c.n_states for c in self.classes]
        off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        start = np.empty(self.n_subsystems, np.int64)  # first state of subsystem i, stacked
        for k, c in enumerate(self.classes):
            start[c.members] = off[k] + np.arange(c.members.size) * c.n_states
        csr = self._csr()
        rr, cc, vv = [], [], []
        for i in range(self.n_subsystems):
            a = int(self.class_of[i])
            lo, hi = csr.indptr[i], csr.indptr[i + 1]
            for j, w in zip(csr.indices[lo:hi], csr.data[lo:hi], strict=True):
                blk = w * self.pattern_of(a, int(self.class_of[j]))
                nz = np.nonzero(blk)
                rr.append(start[i] + nz[0])
                cc.append(start[j] + nz[1])
                vv.append(blk[nz])
        size = int(off[-1])
        if not rr:
            return sp.csr_matrix((size, size)), off
        M = sp.csr_matrix(
            (np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(size, size)
        )
        return M, off

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_csr_cache", None)
        return state


class _ClassView(Network):
    """One class of a network seen by Algorithm 1 (see :meth:`Network.class_view`)."""

    def __init__(self, parent: Network, k: int) -> None:
        c = parent.classes[k]
        local = dataclasses.replace(c, members=np.arange(c.n_subsystems))
        super().__init__(interconnection=parent.interconnection.subnetwork(c.members),
                         classes=[local], patterns={})  # fmt: skip
        self._parent, self._k = parent, k

    def D_norm(self) -> np.ndarray:  # noqa: D102 - see Network.D_norm
        return self._parent.coupling_for(self._parent.classes[self._k].members)[1]

    def coupling_for(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: D102
        members = self._parent.classes[self._k].members
        return self._parent.coupling_for(members[np.asarray(rows, np.int64)])


def _partition(classes: Sequence[SubsystemClass], N: int) -> tuple[np.ndarray, np.ndarray]:
    """``class_of`` and ``local_of``; every subsystem in exactly one class (else ValueError)."""
    class_of = np.full(N, -1, np.int64)
    local_of = np.full(N, -1, np.int64)
    for k, c in enumerate(classes):
        if c.members.size and (c.members.min() < 0 or c.members.max() >= N):
            raise ValueError(f"classes[{c.name}].members: indices must lie within 0..{N - 1}")
        clash = class_of[c.members] >= 0
        if clash.any():
            i = int(c.members[clash][0])
            raise ValueError(
                f"classes: subsystem {i} belongs to class {classes[class_of[i]].name!r} and to "
                f"{c.name!r}; give every subsystem exactly one class (members: stride/offset, "
                f"indices or range)"
            )
        class_of[c.members] = k
        local_of[c.members] = np.arange(c.members.size)
    missing = np.flatnonzero(class_of < 0)
    if missing.size:
        raise ValueError(
            f"classes: {missing.size} subsystem(s) of the N={N} have no class (first: "
            f"{int(missing[0])}); the members of the classes must cover 0..N-1"
        )
    return class_of, local_of


# ------------------------------------------------------------------------------ building
def topology_from_config(topo_cfg: Mapping) -> Interconnection:
    """The :class:`Interconnection` of a ``topology`` group (name, size, weight, params)."""
    params = dict(topo_cfg.get("params") or {})
    n_sub, weight = topo_cfg.get("n_subsystems"), topo_cfg.get("weight")
    return build_topology(
        str(topo_cfg["name"]),
        None if n_sub is None else int(n_sub),
        None if weight is None else float(weight),
        **params,
    )


def plant_and_dictionary(
    plant_cfg: Mapping, dict_cfg: Mapping, where: str = ""
) -> tuple[PlantSpec, Dictionary]:
    """A compiled-once plant spec and its dictionary (``where`` prefixes the config keys)."""
    plant = PlantSpec.from_config(plant_cfg, key=f"{where}plant")
    Plant(plant)  # compile the expressions now: a bad string fails before any work starts
    dcfg = dict(dict_cfg)
    dcfg.setdefault("n_states", plant.n_states)
    return plant, Dictionary.from_config(dcfg, key=f"{where}dictionary")


def build_network(plant_cfg: Mapping, dict_cfg: Mapping, topo_cfg: Mapping) -> Network:
    """Build a one-class :class:`Network` from the ``plant``, ``dictionary`` and ``topology`` groups."""
    plant, dictionary = plant_and_dictionary(plant_cfg, dict_cfg)
    net = topology_from_config(topo_cfg)
    pattern = topo_cfg.get("pattern")
    if pattern is None:
        pattern = np.eye(plant.n_states)
    return Network(plant, dictionary, net, np.asarray(pattern, dtype=float))
