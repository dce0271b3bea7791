"""Tests of ``ddism_lab.topology``: Section V topologies and the Section IV small-gain test."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import time
from pathlib import Path

import numpy as np
import pytest

from ddism_lab.topology import (
    MAX_DENSE_ALL_TO_ALL,
    TOPOLOGIES,
    Interconnection,
    TopologyError,
    binary_tree,
    build_topology,
    erdos_renyi,
    from_edge_list,
    fully_connected,
    grid,
    line,
    ring,
    small_world,
    star,
)

PATTERN = np.array([[0.0, 1.0], [1.0, 0.0]])  # the paper's D_ij pattern, ||PATTERN|| = 1


def all_senders(net: Interconnection) -> list[list[int]]:
    return [net.senders(i)[0].tolist() for i in range(net.n_subsystems)]


def dense(net: Interconnection) -> np.ndarray:
    """Dense receiver-by-sender reference matrix."""
    if net.kind == "all_to_all":
        n = net.n_subsystems
        return net.weight * (np.ones((n, n)) - np.eye(n))
    return net.to_scipy().toarray()


def small_gain_xi(
    net: Interconnection, mu: float, kappa: float, alpha1: float
) -> tuple[np.ndarray, np.ndarray]:
    """rho_i = ||D_i||^2 / mu_i and Xi_j = -kappa_j + sum_{i: j->i} rho_i / alpha1_j."""
    norm_sq = np.linalg.norm(PATTERN, 2) ** 2
    rho = net.in_weight_sq_sum() * norm_sq / mu
    return rho, -kappa + net.out_sum(rho) / alpha1


SMALL_NETWORKS = [
    fully_connected(5, 0.3),
    fully_connected(1, 0.3),
    ring(4, 0.01),
    ring(2, 0.5),
    ring(1, 0.5),
    line(4, 0.01),
    star(5, 0.01),
    binary_tree(7, 0.01),
    binary_tree(10, 0.2),
    grid(3, 3, 1.5),
    grid(3, 3, 1.5, periodic=True),
    grid(2, 3, 0.7, periodic=True),
    grid(1, 5, 0.7, periodic=True),
    erdos_renyi(30, 0.2, 0.1, seed=3),
    erdos_renyi(30, 0.2, 0.1, seed=3, directed=False),
    small_world(30, 4, 0.3, 0.2, seed=2),
    from_edge_list(np.array([[0, 2, 0.5], [2, 0, -1.0], [1, 2, 2.0]]), 4),
]


# ----------------------------------------------------------------------------------------------
# Hand-checked structure
# ----------------------------------------------------------------------------------------------


def test_ring_4_senders_and_degrees():
    net = ring(4, 0.01)
    assert all_senders(net) == [[3], [0], [1], [2]]  # subsystem 0 fed by the last one
    np.testing.assert_array_equal(net.in_degree(), [1, 1, 1, 1])
    np.testing.assert_array_equal(net.out_degree(), [1, 1, 1, 1])
    np.testing.assert_allclose(net.senders(0)[1], [0.01])
    assert net.kind == "sparse" and net.n_edges == 4


def test_ring_degenerate_sizes():
    assert all_senders(ring(2, 1.0)) == [[1], [0]]
    assert ring(1, 1.0).n_edges == 0  # the only candidate would be a self loop


def test_line_4():
    net = line(4, 0.01)
    assert all_senders(net) == [[], [0], [1], [2]]
    np.testing.assert_array_equal(net.in_degree(), [0, 1, 1, 1])
    np.testing.assert_array_equal(net.out_degree(), [1, 1, 1, 0])
    assert line(1, 1.0).n_edges == 0


def test_star_5():
    net = star(5, 0.01)
    assert all_senders(net) == [[], [0], [0], [0], [0]]
    np.testing.assert_array_equal(net.in_degree(), [0, 1, 1, 1, 1])
    np.testing.assert_array_equal(net.out_degree(), [4, 0, 0, 0, 0])


def test_binary_tree_7():
    net = binary_tree(7, 0.01)
    # paper 1-based: i in {2j, 2j+1} receives from j; 0-based: c receives from (c - 1) // 2
    assert all_senders(net) == [[], [0], [0], [1], [1], [2], [2]]
    np.testing.assert_array_equal(net.out_degree(), [2, 2, 2, 0, 0, 0, 0])
    # any N is accepted, not only 2**l - 1
    assert all_senders(binary_tree(4, 1.0)) == [[], [0], [0], [1]]


def test_fully_connected_4():
    net = fully_connected(4, 0.5)
    assert net.kind == "all_to_all" and net.indptr is None and net.indices is None
    assert all_senders(net) == [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]
    np.testing.assert_array_equal(net.in_degree(), [3, 3, 3, 3])
    np.testing.assert_array_equal(net.out_degree(), [3, 3, 3, 3])
    assert net.n_edges == 12
    assert fully_connected(1, 0.5).n_edges == 0
    assert net.senders(0)[1].tolist() == [0.5, 0.5, 0.5]


def test_grid_3x3():
    net = grid(3, 3, 1.0)
    assert all_senders(net) == [
        [1, 3],
        [0, 2, 4],
        [1, 5],
        [0, 4, 6],
        [1, 3, 5, 7],
        [2, 4, 8],
        [3, 7],
        [4, 6, 8],
        [5, 7],
    ]
    assert net.name == "grid" and net.is_symmetric()
    np.testing.assert_array_equal(net.in_degree(), net.out_degree())


def test_torus_3x3():
    net = grid(3, 3, 1.0, periodic=True)
    assert net.name == "torus"
    assert all_senders(net) == [
        [1, 2, 3, 6],
        [0, 2, 4, 7],
        [0, 1, 5, 8],
        [0, 4, 5, 6],
        [1, 3, 5, 7],
        [2, 3, 4, 8],
        [0, 3, 7, 8],
        [1, 4, 6, 8],
        [2, 5, 6, 7],
    ]
    np.testing.assert_array_equal(net.in_degree(), np.full(9, 4))


def test_torus_2x3_has_no_duplicates():
    net = grid(2, 3, 1.0, periodic=True)
    # node (0, 0): up and down both wrap to (1, 0) = 3, left (0, 2) = 2, right (0, 1) = 1
    assert all_senders(net) == [[1, 2, 3], [0, 2, 4], [0, 1, 5], [0, 4, 5], [1, 3, 5], [2, 3, 4]]
    np.testing.assert_array_equal(net.in_degree(), np.full(6, 3))
    assert net.is_symmetric()


def test_torus_thin_cases():
    assert all_senders(grid(1, 1, 1.0, periodic=True)) == [[]]
    assert all_senders(grid(1, 2, 1.0, periodic=True)) == [[1], [0]]
    assert all_senders(grid(2, 2, 1.0, periodic=True)) == [[1, 2], [0, 3], [0, 3], [1, 2]]
    # a 1 x 4 torus is a symmetric ring
    assert all_senders(grid(1, 4, 1.0, periodic=True)) == [[1, 3], [0, 2], [1, 3], [0, 2]]


# ----------------------------------------------------------------------------------------------
# Operators against a dense reference
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("net", SMALL_NETWORKS, ids=lambda n: f"{n.name}-{n.n_subsystems}")
def test_apply_and_out_sum_match_dense(net: Interconnection):
    rng = np.random.default_rng(0)
    M = dense(net)
    n = net.n_subsystems
    x = rng.normal(size=n)
    X = rng.normal(size=(n, 2))
    X3 = rng.normal(size=(n, 2, 3))
    np.testing.assert_allclose(net.apply(x), M @ x, atol=1e-12)
    np.testing.assert_allclose(net.apply(X), M @ X, atol=1e-12)
    np.testing.assert_allclose(net.apply(X3), np.einsum("ij,jkl->ikl", M, X3), atol=1e-12)
    pattern = (M != 0).astype(float)
    np.testing.assert_allclose(net.out_sum(x), pattern.T @ x, atol=1e-12)
    np.testing.assert_allclose(net.out_sum(X), pattern.T @ X, atol=1e-12)
    np.testing.assert_allclose(net.out_sum(x, weighted=True), M.T @ x, atol=1e-12)
    np.testing.assert_allclose(net.in_weight_sq_sum(), (M**2).sum(axis=1), atol=1e-14)
    np.testing.assert_array_equal(net.in_degree(), (M != 0).sum(axis=1))
    np.testing.assert_array_equal(net.out_degree(), (M != 0).sum(axis=0))
    rows = np.array([n - 1, 0, n - 1])
    np.testing.assert_allclose(net.apply_rows(rows, X), (M @ X)[rows], atol=1e-12)
    np.testing.assert_allclose(net.apply_rows(0, x), (M @ x)[0], atol=1e-12)
    assert net.apply_rows(np.zeros(0, dtype=int), X).shape == (0, 2)
    assert net.n_edges == int((M != 0).sum())
    np.testing.assert_allclose(net.to_scipy().toarray(), M)
    r, s, w = net.edges()
    D = np.zeros((n, n))
    D[r, s] = w
    np.testing.assert_allclose(D, M)
    assert not np.any(r == s)


def test_coupling_term_reconstructs_paper_dynamics():
    """D_i w_i for the fully connected example (eq. ex1): 5e-4 * sum_{j != i} [x_j2; x_j1]."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(1000, 2))
    coupling = fully_connected(1000, 5e-4).apply(x) @ PATTERN.T
    expected = 5e-4 * (x.sum(axis=0) - x)[:, ::-1]
    np.testing.assert_allclose(coupling, expected, rtol=1e-12)


def test_all_to_all_large_is_linear_cost():
    net = fully_connected(1_000_000, 1e-7)
    X = np.ones((1_000_000, 2))
    t0 = time.perf_counter()
    Y = net.apply(X)
    s = net.out_sum(np.ones(1_000_000))
    assert time.perf_counter() - t0 < 2.0
    np.testing.assert_allclose(Y, 999_999 * 1e-7)
    np.testing.assert_allclose(s, 999_999)
    with pytest.raises(TopologyError, match="refusing"):
        net.to_scipy()
    with pytest.raises(TopologyError, match="max_edges"):
        net.edges()


def test_bad_operator_inputs():
    net = ring(4, 1.0)
    with pytest.raises(TopologyError, match=r"shape \(N, \.\.\.\) with N = 4"):
        net.apply(np.ones(3))
    with pytest.raises(TopologyError, match="values"):
        net.out_sum(np.ones((5, 2)))
    with pytest.raises(TopologyError, match="rows must lie"):
        net.apply_rows([4], np.ones(4))
    with pytest.raises(TopologyError, match="integer"):
        net.apply_rows([0.5], np.ones(4))
    with pytest.raises(TopologyError, match=r"\[0, 4\)"):
        net.senders(4)
    with pytest.raises(TopologyError, match=r"\[0, 4\)"):
        fully_connected(4, 1.0).senders(-1)


# ----------------------------------------------------------------------------------------------
# Paper numbers (Section V): rho_i = ||D_i||^2 / mu_i and Xi_j (eqs. new11, comp con)
# ----------------------------------------------------------------------------------------------


def test_paper_fully_connected():
    rho, xi = small_gain_xi(fully_connected(1000, 5e-4), mu=1.0, kappa=2.0, alpha1=0.1292)
    np.testing.assert_allclose(rho, 2.4975e-4, rtol=1e-12)
    # Xi_j = -2 + 999 rho / 0.1292 = -0.06888...; the paper's kappa = 0.0688 < -max Xi
    np.testing.assert_allclose(xi, -2.0 + 999 * 2.4975e-4 / 0.1292, rtol=1e-12)
    assert abs(xi.max() - (-0.0688)) < 1e-4
    assert 0.0688 < -xi.max()


def test_paper_ring():
    rho, xi = small_gain_xi(ring(2000, 0.01), mu=1.0, kappa=1.0, alpha1=0.1674)
    np.testing.assert_allclose(rho, 1e-4, rtol=1e-12)
    assert round(float(xi.max()), 4) == -0.9994
    np.testing.assert_allclose(xi, xi[0])  # every node feeds exactly one other


def test_paper_binary_tree():
    net = binary_tree(4095, 0.01)
    rho, xi = small_gain_xi(net, mu=1.2, kappa=0.5, alpha1=0.1676)
    np.testing.assert_allclose(rho[1:], 8.3333e-5, rtol=1e-4)
    assert rho[0] == 0.0  # the root receives nothing
    assert round(float(xi.max()), 4) == -0.4990  # internal nodes with two children
    np.testing.assert_allclose(xi[2047:], -0.5)  # leaves feed nobody


def test_paper_star():
    net = star(2000, 0.01)
    rho, xi = small_gain_xi(net, mu=0.7, kappa=1.5, alpha1=0.1909)
    np.testing.assert_allclose(rho[1:], 1.4286e-4, rtol=1e-4)
    # the hub collects 1999 leaves: Xi_0 = -1.5 + 1999 rho / alpha1 is the critical one
    assert np.argmax(xi) == 0
    np.testing.assert_allclose(xi[1:], -1.5)
    # -1.5 + 1999e-4 / 0.7 / 0.1909 = -4.078e-3: the paper's -4.2379e-3 is a small
    # difference of large terms and matches only with the unrounded alpha1 (0.19092...),
    # so check that it lies in the range spanned by alpha1 in [0.19085, 0.19095].
    assert abs(xi[0] - (-4.2379e-3)) < 2e-4
    lo = small_gain_xi(net, mu=0.7, kappa=1.5, alpha1=0.19095)[1][0]
    hi = small_gain_xi(net, mu=0.7, kappa=1.5, alpha1=0.19085)[1][0]
    assert lo < -4.2379e-3 < hi < 0
    alpha1_implied = 1999 * 1e-4 / 0.7 / (1.5 - 4.2379e-3)
    assert round(alpha1_implied, 4) == 0.1909
    assert f"{small_gain_xi(net, 0.7, 1.5, alpha1_implied)[1][0]:.4e}" == "-4.2379e-03"


def test_paper_line():
    rho, xi = small_gain_xi(line(2000, 0.01), mu=0.15, kappa=0.33, alpha1=0.4373)
    np.testing.assert_allclose(rho[1:], 6.6667e-4, rtol=1e-4)
    assert round(float(xi.max()), 4) == -0.3285
    assert xi[-1] == -0.33  # the last subsystem feeds nobody


# ----------------------------------------------------------------------------------------------
# Random graphs
# ----------------------------------------------------------------------------------------------


def _no_loops_or_dups(net: Interconnection) -> None:
    r, s, _ = net.edges()
    assert not np.any(r == s)
    keys = r * net.n_subsystems + s
    assert np.unique(keys).size == keys.size


@pytest.mark.parametrize("directed", [True, False])
def test_erdos_renyi_reproducible_and_counts(directed: bool):
    n, p = 2000, 0.005
    a = erdos_renyi(n, p, 0.1, seed=7, directed=directed)
    b = erdos_renyi(n, p, 0.1, seed=7, directed=directed)
    c = erdos_renyi(n, p, 0.1, seed=8, directed=directed)
    assert a == b and a != c
    pairs = n * (n - 1) if directed else n * (n - 1) // 2
    links = a.n_edges if directed else a.n_edges // 2
    assert abs(links - p * pairs) < 5 * math.sqrt(p * pairs)
    assert a.is_symmetric() is (not directed)
    _no_loops_or_dups(a)
    np.testing.assert_allclose(a.weights, 0.1)
    assert a.params == {"p": p, "seed": 7, "directed": directed, "weight": 0.1}


def test_erdos_renyi_is_uniform_over_pairs():
    """Every ordered pair equally likely: per-row and per-column counts look binomial."""
    n, p = 400, 0.05
    net = erdos_renyi(n, p, 1.0, seed=11)
    for deg in (net.in_degree(), net.out_degree()):
        assert abs(deg.mean() - p * (n - 1)) < 0.5
        assert abs(deg.var() - p * (1 - p) * (n - 1)) < 5.0
    # senders of a row are not biased towards low or high indices
    r, s, _ = net.edges()
    offset = (s - r) % n
    assert abs(offset.mean() - n / 2) < 10


def test_erdos_renyi_extremes():
    assert erdos_renyi(50, 0.0, 1.0, seed=0).n_edges == 0
    full = erdos_renyi(50, 1.0, 1.0, seed=0)
    assert full.n_edges == 50 * 49
    np.testing.assert_allclose(full.to_scipy().toarray(), dense(fully_connected(50, 1.0)))
    und = erdos_renyi(50, 1.0, 1.0, seed=0, directed=False)
    assert und.n_edges == 50 * 49 and und.is_symmetric()
    assert erdos_renyi(1, 0.5, 1.0, seed=0).n_edges == 0


def test_erdos_renyi_100k_is_fast_and_sparse():
    n = 100_000
    t0 = time.perf_counter()
    net = erdos_renyi(n, 4 / (n - 1), 1.0, seed=0)
    und = erdos_renyi(n, 4 / (n - 1), 1.0, seed=0, directed=False)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, elapsed
    assert abs(net.in_degree().mean() - 4) < 0.05
    assert abs(und.in_degree().mean() - 4) < 0.05
    assert net.nbytes() < 100 * n  # O(N + E), nowhere near N**2
    _no_loops_or_dups(und)
    assert und.is_symmetric()


def test_small_world_lattice_and_rewiring():
    lattice = small_world(20, 4, 0.0, 1.0, seed=0)
    assert all_senders(lattice)[0] == [1, 2, 18, 19]
    assert all_senders(lattice)[10] == [8, 9, 11, 12]
    np.testing.assert_array_equal(lattice.in_degree(), np.full(20, 4))
    n, k, beta = 5000, 6, 0.2
    net = small_world(n, k, beta, 1.0, seed=4)
    assert net == small_world(n, k, beta, 1.0, seed=4)
    assert net != small_world(n, k, beta, 1.0, seed=5)
    assert net.n_edges == n * k and net.is_symmetric()
    _no_loops_or_dups(net)
    base = small_world(n, k, 0.0, 1.0, seed=4).to_scipy()
    moved = 1 - base.multiply(net.to_scipy()).nnz / base.nnz
    assert abs(moved - beta) < 0.03


@pytest.mark.parametrize(("n", "k"), [(7, 4), (10, 8), (12, 10), (9, 8), (30, 26)])
def test_small_world_dense_stays_simple(n: int, k: int):
    for seed in range(10):
        net = small_world(n, k, 1.0, 1.0, seed=seed)
        assert net.n_edges == n * k and net.is_symmetric()
        _no_loops_or_dups(net)


def test_small_world_bad_params():
    with pytest.raises(TopologyError, match="topology.k"):
        small_world(10, 3, 0.1, 1.0, seed=0)
    with pytest.raises(TopologyError, match="topology.k"):
        small_world(10, 10, 0.1, 1.0, seed=0)
    with pytest.raises(TopologyError, match="topology.beta"):
        small_world(10, 2, 1.5, 1.0, seed=0)
    with pytest.raises(TopologyError, match="topology.seed"):
        small_world(10, 2, 0.5, 1.0, seed=-1)


# ----------------------------------------------------------------------------------------------
# Edge lists
# ----------------------------------------------------------------------------------------------


def _csv(tmp_path: Path, text: str, name: str = "edges.csv") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_edge_list_csv_roundtrip(tmp_path: Path):
    path = _csv(tmp_path, "i,j,weight\n# comment\n1,0,0.5\n\n0,2,0.25\n1,2,-1\n")
    net = from_edge_list(path)
    assert net.n_subsystems == 3 and net.name == "edge_list"
    assert all_senders(net) == [[2], [0, 2], []]
    np.testing.assert_allclose(net.senders(1)[1], [0.5, -1.0])
    assert net.params["path"] == str(path)
    json.dumps(net.summary())
    assert from_edge_list(str(path), 10).n_subsystems == 10


def test_edge_list_column_order_and_default_weight(tmp_path: Path):
    net = from_edge_list(_csv(tmp_path, "j,i\n0,1\n1,2\n"), default_weight=0.01)
    assert all_senders(net) == [[], [0], [1]]
    np.testing.assert_allclose(net.weights, 0.01)
    net = from_edge_list(_csv(tmp_path, "weight,j,i\n,0,1\n2,1,2\n", "b.csv"), default_weight=3)
    np.testing.assert_allclose(net.weights, [3.0, 2.0])
    assert net == from_edge_list(np.array([[1, 0, 3.0], [2, 1, 2.0]]))


@pytest.mark.parametrize(
    ("text", "kwargs", "match"),
    [
        ("i,j,weight\n0,1,1\n2,2,1\n", {}, r"line 3: self loop i = j = 2.*remove this row"),
        ("i,j,weight\n0,5,1\n", {"n_subsystems": 3}, r"line 2: index out of range.*N = 3"),
        ("i,j,weight\n0,-1,1\n", {}, r"line 2: column 'j' is negative.*0-based"),
        ("i,j,weight\n0,1.5,1\n", {}, r"line 2: column 'j' must be a non-negative integer"),
        ("i,j,weight\n0,a,1\n", {}, r"line 2: column 'j' must be a non-negative integer"),
        ("i,j,weight\n0,1,1\n2,0,1\n0,1,3\n", {}, r"line 4: duplicate edge i=0, j=1.*line 2"),
        ("i,j,weight\n0,1,nan\n", {}, r"line 2: weight must be finite"),
        ("i,j,weight\n0,1,inf\n", {}, r"line 2: weight must be finite"),
        ("i,j,weight\n0,1,heavy\n", {}, r"line 2: weight must be a real number"),
        ("i,j,weight\n0,1,\n", {}, r"line 2: empty weight.*default_weight"),
        ("i,weight\n0,1\n", {}, r"line 1: bad header.*missing \['j'\].*'i,j,weight'"),
        ("i,j,wieght\n0,1,1\n", {}, r"line 1: bad header.*unknown \['wieght'\]"),
        ("i,j\n0,1\n", {}, r"line 1: no 'weight' column.*default_weight"),
        ("i,j,weight\n0,1\n", {}, r"line 2: expected 3 fields"),
        ("", {}, r"empty edge-list file.*'i,j,weight'"),
        ("\n# nothing\n", {}, r"empty edge-list file"),
        ("i,j,weight\n", {}, r"no edges, so N cannot be inferred.*n_subsystems"),
    ],
)
def test_edge_list_errors(tmp_path: Path, text: str, kwargs: dict, match: str):
    path = _csv(tmp_path, text)
    with pytest.raises(TopologyError, match=match) as info:
        from_edge_list(path, **kwargs)
    assert str(path) in str(info.value)


def test_edge_list_header_only_with_n(tmp_path: Path):
    net = from_edge_list(_csv(tmp_path, "i,j,weight\n"), 3)
    assert net.n_subsystems == 3 and net.n_edges == 0


def test_edge_list_missing_file(tmp_path: Path):
    with pytest.raises(TopologyError, match="not found"):
        from_edge_list(tmp_path / "nope.csv")


def test_edge_list_array_errors():
    with pytest.raises(TopologyError, match=r"row 1: self loop"):
        from_edge_list(np.array([[0, 1, 1.0], [1, 1, 1.0]]))
    with pytest.raises(TopologyError, match=r"row 0: indices must be integers"):
        from_edge_list(np.array([[0.5, 1, 1.0]]))
    with pytest.raises(TopologyError, match=r"row 0: negative index"):
        from_edge_list(np.array([[-1, 1]]), default_weight=1.0)
    with pytest.raises(TopologyError, match=r"row 1: duplicate edge.*row 0"):
        from_edge_list(np.array([[0, 1], [0, 1]]), default_weight=1.0)
    with pytest.raises(TopologyError, match=r"row 0: weight must be finite"):
        from_edge_list(np.array([[0, 1, np.inf]]))
    with pytest.raises(TopologyError, match=r"shape \(E, 2\) or \(E, 3\)"):
        from_edge_list(np.zeros((2, 4)))
    with pytest.raises(TopologyError, match="no weight column"):
        from_edge_list(np.array([[0, 1]]))


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------


def test_build_topology_dispatch(tmp_path: Path):
    assert build_topology("fully_connected", 10, 0.1) == fully_connected(10, 0.1)
    assert build_topology("Ring", 10, 0.1) == ring(10, 0.1)
    assert build_topology("line", 10, 0.1) == line(10, 0.1)
    assert build_topology("star", 10, 0.1) == star(10, 0.1)
    assert build_topology("binary-tree", 15, 0.1) == binary_tree(15, 0.1)
    assert build_topology("grid", 12, 0.1, rows=3, cols=4) == grid(3, 4, 0.1)
    assert build_topology("grid", 12, 0.1, rows=3) == grid(3, 4, 0.1)
    assert build_topology("grid", 12, 0.1, cols=3) == grid(4, 3, 0.1)
    assert build_topology("grid", 16, 0.1, periodic=True) == grid(4, 4, 0.1, periodic=True)
    assert build_topology("torus", 9, 0.1) == grid(3, 3, 0.1, periodic=True)
    er = build_topology("erdos_renyi", 100, 0.1, p=0.05, seed=3, directed=False)
    assert er == erdos_renyi(100, 0.05, 0.1, seed=3, directed=False)
    assert build_topology("erdos_renyi", 101, 0.1, mean_degree=5, seed=1) == erdos_renyi(
        101, 0.05, 0.1, seed=1
    )
    assert build_topology("small_world", 50, 0.1, k=4, beta=0.2, seed=1) == small_world(
        50, 4, 0.2, 0.1, seed=1
    )
    path = _csv(tmp_path, "i,j\n1,0\n")
    assert build_topology("edge_list", None, 0.5, path=path) == from_edge_list(
        path, default_weight=0.5
    )
    assert set(TOPOLOGIES) >= {"fully_connected", "ring", "line", "star", "binary_tree"}


@pytest.mark.parametrize(
    ("name", "n", "weight", "params", "match"),
    [
        ("hypercube", 8, 1.0, {}, r"unknown topology.name 'hypercube'; known: fully_connected"),
        ("ring", 0, 1.0, {}, r"topology.n_subsystems must be an integer >= 1, got 0"),
        ("ring", 2.5, 1.0, {}, r"topology.n_subsystems"),
        ("ring", True, 1.0, {}, r"topology.n_subsystems"),
        ("star", 5, float("nan"), {}, r"topology.weight must be a finite real number"),
        ("star", 5, float("inf"), {}, r"topology.weight"),
        ("star", 5, None, {}, r"topology.weight is required"),
        ("fully_connected", 5, "x", {}, r"topology.weight"),
        ("erdos_renyi", 5, 1.0, {"p": 1.5}, r"topology.p must lie in \[0, 1\]"),
        ("erdos_renyi", 5, 1.0, {"p": -0.1}, r"topology.p must lie in \[0, 1\]"),
        ("erdos_renyi", 5, 1.0, {}, r"exactly one of topology.p and topology.mean_degree"),
        ("erdos_renyi", 5, 1.0, {"mean_degree": 9}, r"topology.mean_degree"),
        ("erdos_renyi", 5, 1.0, {"p": 0.1, "seed": 1.5}, r"topology.seed"),
        ("erdos_renyi", 5, 1.0, {"p": 0.1, "directed": "yes"}, r"topology.directed"),
        ("small_world", 10, 1.0, {"beta": 0.1}, r"topology.k is required"),
        ("small_world", 10, 1.0, {"k": 2, "beta": 2}, r"topology.beta"),
        ("ring", 5, 1.0, {"k": 2}, r"unknown parameter\(s\) topology.k for topology 'ring'"),
        ("torus", 9, 1.0, {"periodic": False}, r"unknown parameter\(s\) topology.periodic"),
        ("grid", 10, 1.0, {}, r"N = 10 is not a perfect square"),
        ("grid", 10, 1.0, {"rows": 3}, r"topology.rows = 3 does not divide"),
        ("grid", 10, 1.0, {"rows": 3, "cols": 4}, r"rows \* topology.cols = 3 \* 4 = 12"),
        ("grid", 9, 1.0, {"rows": 0, "cols": 3}, r"topology.rows must be an integer >= 1"),
        ("edge_list", None, 1.0, {}, r"topology.path is required"),
    ],
)
def test_build_topology_errors(name, n, weight, params, match):
    with pytest.raises(TopologyError, match=match):
        build_topology(name, n, weight, **params)


def test_topology_error_is_value_error():
    assert issubclass(TopologyError, ValueError)


# ----------------------------------------------------------------------------------------------
# The Interconnection object itself
# ----------------------------------------------------------------------------------------------


def _make(indptr, indices, weights, n=3):
    return Interconnection("custom", n, "sparse", np.array(indptr), np.array(indices), weights)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([0, 1, 1, 1], [0], [1.0]), "self loop at receiver 0"),
        (([0, 2, 2, 2], [2, 1], [1.0, 1.0]), "unsorted senders in row 0"),
        (([0, 2, 2, 2], [1, 1], [1.0, 1.0]), "duplicate sender in row 0"),
        (([0, 1, 1, 1], [3], [1.0]), r"sender index 3 out of range \[0, 3\)"),
        (([0, 1, 1], [1], [1.0]), r"indptr must have shape \(4,\)"),
        (([0, 1, 1, 2], [1], [1.0]), "indptr must start at 0 and end at nnz = 1"),
        (([0, 2, 1, 2], [1, 2], [1.0, 1.0]), "indptr must be non-decreasing"),
        (([0, 1, 1, 1], [1], [np.nan]), "weights must be finite"),
        (([0, 1, 1, 1], [1], [1.0, 2.0]), "equal length"),
        (([0, 1, 1, 1], [1.0], [1.0]), "indices must be an integer array"),
    ],
)
def test_interconnection_validation(args, match):
    indptr, indices, weights = args
    with pytest.raises(TopologyError, match=match):
        _make(indptr, indices, np.array(weights))


def test_interconnection_kind_validation():
    with pytest.raises(TopologyError, match="kind must be one of"):
        Interconnection("x", 2, "dense")  # type: ignore[arg-type]
    with pytest.raises(TopologyError, match="needs a uniform `weight`"):
        Interconnection("x", 2, "all_to_all")
    with pytest.raises(TopologyError, match="stores no indptr"):
        Interconnection("x", 2, "all_to_all", indptr=np.array([0, 0, 0]), weight=1.0)
    with pytest.raises(TopologyError, match="`weight` must be None"):
        Interconnection("x", 1, "sparse", np.array([0, 0]), np.array([], int), np.array([]), 1.0)
    with pytest.raises(TopologyError, match="needs indptr, indices and weights"):
        Interconnection("x", 2, "sparse")
    with pytest.raises(TopologyError, match="n_subsystems must be an integer >= 1"):
        Interconnection("x", 0, "all_to_all", weight=1.0)


def test_interconnection_is_immutable():
    net = ring(5, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        net.name = "other"  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        net.indices[0] = 2
    with pytest.raises(ValueError, match="read-only"):
        net.senders(1)[1][0] = 3.0
    with pytest.raises(TypeError):
        hash(net)


def test_caller_arrays_are_not_frozen():
    indices = np.array([1, 0])
    Interconnection("pair", 2, "sparse", np.array([0, 1, 2]), indices, np.ones(2))
    indices[0] = 1  # still writable for the caller


def test_pickle_roundtrip_drops_caches():
    net = erdos_renyi(200, 0.05, 0.3, seed=2)
    net.apply(np.ones(200))  # populate the cached matrix
    assert net.nbytes(include_cache=True) > net.nbytes()
    clone = pickle.loads(pickle.dumps(net))
    assert clone == net
    assert "_csr" not in clone.__dict__
    assert not clone.indices.flags.writeable
    np.testing.assert_allclose(clone.apply(np.arange(200.0)), net.apply(np.arange(200.0)))


def test_nbytes_scaling():
    small, big = ring(1000, 1.0).nbytes(), ring(10_000, 1.0).nbytes()
    assert 9.5 < big / small < 10.5
    assert fully_connected(10, 1.0).nbytes() == fully_connected(10**7, 1.0).nbytes()
    g = grid(100, 100, 1.0)
    assert g.nbytes() == 8 * (10_000 + 1) + 16 * g.n_edges  # indptr + indices + weights


def test_large_structured_builders_are_vectorised():
    n = 100_000
    t0 = time.perf_counter()
    nets = [ring(n, 0.01), line(n, 0.01), star(n, 0.01), binary_tree(n, 0.01)]
    nets.append(grid(316, 316, 0.01, periodic=True))
    nets.append(small_world(n, 4, 0.1, 0.01, seed=0))
    assert time.perf_counter() - t0 < 3.0
    for net in nets:
        assert net.nbytes() < 100 * n
    assert nets[2].out_degree()[0] == n - 1


def test_edges_sampling():
    net = ring(1000, 1.0)
    r, s, w = net.edges(max_edges=50, rng=np.random.default_rng(3))
    assert r.size == 50 and np.unique(r).size == 50
    np.testing.assert_array_equal(s, (r - 1) % 1000)
    assert np.all(np.diff(r) > 0)
    again = net.edges(max_edges=50)
    np.testing.assert_array_equal(again[0], net.edges(max_edges=50)[0])  # default rng seeded
    assert net.edges(max_edges=5000)[0].size == 1000
    big = fully_connected(100_000, 2.0)
    r, s, w = big.edges(max_edges=1000, rng=np.random.default_rng(0))
    assert r.size == 1000 and not np.any(r == s)
    assert s.min() >= 0 and s.max() < 100_000 and np.all(w == 2.0)
    keys = r * 100_000 + s
    assert np.unique(keys).size == 1000
    assert abs(r.mean() - 50_000) < 5000  # spread over all receivers
    with pytest.raises(TopologyError, match="max_edges"):
        net.edges(max_edges=-1)


def test_to_scipy_limits_and_copy():
    limit = fully_connected(MAX_DENSE_ALL_TO_ALL + 1, 1.0)
    with pytest.raises(TopologyError, match="all-to-all"):
        limit.to_scipy()
    net = ring(4, 1.0)
    m = net.to_scipy()
    m.data[:] = 5.0
    np.testing.assert_allclose(net.apply(np.ones(4)), 1.0)  # the cache is untouched
    np.testing.assert_allclose(fully_connected(1, 1.0).to_scipy().toarray(), [[0.0]])


def test_summary_is_json_able():
    for net in SMALL_NETWORKS + [fully_connected(10**6, 1e-6)]:
        s = net.summary()
        json.dumps(s)
        assert s["name"] == net.name and s["n_subsystems"] == net.n_subsystems
        assert s["kind"] == net.kind and s["n_edges"] == net.n_edges
    s = star(2000, 0.01).summary()
    assert (s["max_in_degree"], s["max_out_degree"]) == (1, 1999)
    s = fully_connected(10**6, 1e-6).summary()
    assert s["max_in_degree"] == 999_999 and s["params"] == {"weight": 1e-6}


def test_repr_is_short():
    assert repr(ring(100_000, 1.0)) == (
        "Interconnection(name='ring', n_subsystems=100000, kind='sparse', n_edges=100000)"
    )
