"""A network: subsystem classes (plant + dictionary), the interconnection and the coupling pattern.

``D_ij = w_ij * pattern`` (n x n), so ``||D_i||^2 = (sum_j w_ij^2) ||pattern||^2`` exactly
(``D_i D_i' = sum_j w_ij^2 pattern pattern'``). The designer receives ``D_i`` restricted to the
senders of ``i`` (or, for the all-to-all operator, one aggregated block acting on
``sum_{j != i} x_j``) plus the exact ``||D_i||``: memory per subsystem never grows with ``N``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ddism_lab.dictionary import Dictionary
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.topology import Interconnection, TopologyError, build_topology

__all__ = ["Network", "build_network"]


@dataclass
class Network:
    """Homogeneous-dimension network of ``N`` subsystems of one class.

    Attributes
    ----------
    plant : PlantSpec
        True dynamics (used by data collection and the simulator only).
    dictionary : Dictionary
        Candidate basis ``Z_i`` given to the designer.
    interconnection : Interconnection
        Who feeds whom.
    pattern : ndarray, shape (n, n)
        Coupling block pattern.
    """

    plant: PlantSpec
    dictionary: Dictionary
    interconnection: Interconnection
    pattern: np.ndarray

    def __post_init__(self) -> None:
        n = self.plant.n_states
        self.pattern = np.asarray(self.pattern, dtype=float)
        if self.pattern.shape != (n, n):
            raise TopologyError(
                f"topology.pattern has shape {self.pattern.shape} but the plant has n={n} "
                f"states: give an {n} x {n} matrix"
            )
        if self.dictionary.n_states != n:
            raise ValueError(
                f"dictionary.n_states={self.dictionary.n_states} but plant has {n} states"
            )

    @property
    def n_subsystems(self) -> int:
        """``N``."""
        return self.interconnection.n_subsystems

    @property
    def n_states(self) -> int:
        """``n_i``."""
        return self.plant.n_states

    def D_norm(self) -> np.ndarray:
        """``||D_i||`` for all subsystems, shape (N,)."""
        return np.sqrt(self.interconnection.in_weight_sq_sum()) * np.linalg.norm(self.pattern, 2)

    def coupling_for(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D_i`` over the senders (zero-padded to a common width) and ``||D_i||`` for ``rows``.

        Returns ``D`` of shape (S, n, n * max_degree) and ``D_norm`` of shape (S,).
        """
        rows = np.asarray(rows, dtype=np.int64)
        n = self.n_states
        net = self.interconnection
        norms = self.D_norm()[rows]
        if net.kind == "all_to_all":
            D = np.broadcast_to(net.weight * self.pattern, (rows.size, n, n)).copy()
            if net.n_subsystems == 1:
                D[:] = 0.0
            return D, norms
        deg = (net.indptr[rows + 1] - net.indptr[rows]).astype(np.int64)
        kmax = int(deg.max(initial=0))
        D = np.zeros((rows.size, n, n * kmax))
        for r, i in enumerate(rows):
            lo = net.indptr[i]
            for k in range(deg[r]):
                D[r, :, k * n : (k + 1) * n] = net.weights[lo + k] * self.pattern
        return D, norms


def build_network(plant_cfg: Mapping, dict_cfg: Mapping, topo_cfg: Mapping) -> Network:
    """Build a :class:`Network` from the ``plant``, ``dictionary`` and ``topology`` groups."""
    plant = PlantSpec.from_config(plant_cfg, key="plant")
    Plant(plant)  # compile the expressions now: a bad string fails before any work starts
    dcfg = dict(dict_cfg)
    dcfg.setdefault("n_states", plant.n_states)
    dictionary = Dictionary.from_config(dcfg, key="dictionary")
    params = dict(topo_cfg.get("params") or {})
    n_sub = topo_cfg.get("n_subsystems")
    weight = topo_cfg.get("weight")
    net = build_topology(
        str(topo_cfg["name"]),
        None if n_sub is None else int(n_sub),
        None if weight is None else float(weight),
        **params,
    )
    pattern = topo_cfg.get("pattern")
    if pattern is None:
        pattern = np.eye(plant.n_states)
    return Network(plant, dictionary, net, np.asarray(pattern, dtype=float))
