"""Interconnection topologies of the network (paper eqs. ``internal-connection`` and Section V).

Subsystem ``i`` (the *receiver*) gets the internal input ``w_ij = x_j`` from each of its
*senders* ``j``; the coupling block is ``D_ij = weight_ij * pattern`` with an ``n x n``
``pattern`` kept outside this module. Indices are 0-based: the paper's subsystem 1 is index 0.

Nothing here grows as ``N**2``. Sparse topologies store, for each receiver, its senders in
CSR form (``indptr``, ``indices``, ``weights``). The fully connected network is a structured
operator (``kind="all_to_all"``) described by ``N`` and a single weight; its ``N (N - 1)``
edges are generated only when explicitly asked for a small ``N`` (or as a bounded sample).

The small-gain test of Section IV (eqs. ``new11`` and ``comp con``) only needs two network
reductions, both provided here in ``O(N + E)``:

* ``||D_i||^2 = in_weight_sq_sum()[i] * ||pattern||^2`` (exact, because all blocks of the
  row ``D_i = [D_i1 ... D_iN]`` share one pattern), hence ``rho_i = ||D_i||^2 / mu_i``;
* ``Xi_j = -kappa_j + out_sum(rho)[j] / alpha1_j``, the column sums of
  ``-H + rho_hat`` with ``rho_hat_ij = rho_i / alpha1_j`` for every edge ``j -> i``.

Examples
--------
>>> import numpy as np
>>> net = ring(4, 0.01)
>>> net.senders(0)[0], net.senders(2)[0]
(array([3]), array([1]))
>>> rho = net.in_weight_sq_sum() * 1.0 / 1.0          # ||pattern|| = 1, mu = 1
>>> xi = -1.0 + net.out_sum(rho) / 0.1674             # kappa = 1, alpha1 = 0.1674
>>> print(np.round(xi, 4))
[-0.9994 -0.9994 -0.9994 -0.9994]
"""

from ddism_lab.topology.base import MAX_DENSE_ALL_TO_ALL, Interconnection, TopologyError
from ddism_lab.topology.edge_list import from_edge_list
from ddism_lab.topology.random_graphs import erdos_renyi, small_world
from ddism_lab.topology.registry import TOPOLOGIES, build_topology
from ddism_lab.topology.regular import binary_tree, fully_connected, grid, line, ring, star

__all__ = [
    "TopologyError",
    "Interconnection",
    "fully_connected",
    "ring",
    "line",
    "star",
    "binary_tree",
    "grid",
    "erdos_renyi",
    "small_world",
    "from_edge_list",
    "build_topology",
    "TOPOLOGIES",
    "MAX_DENSE_ALL_TO_ALL",
]
