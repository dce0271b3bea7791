"""The paper's five networks at the paper's N with the 9-term dictionary (Section V)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER_EXPERIMENTS

from ddism_lab.design.status import Status

TRUE_NONLINEAR_K = np.array([-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0])
PAPER_KAPPA = {
    "paper_fully_connected": 0.0688,
    "paper_ring": 0.9994,
    "paper_binary_tree": 0.4990,
    "paper_star": 4.2379e-3,
    "paper_line": 0.3285,
}


@pytest.mark.parametrize("experiment", PAPER_EXPERIMENTS)
def test_paper_network_certified(paper_result, experiment):
    res = paper_result(experiment)
    m, b = res.metrics, res.block
    N = m["N"]
    assert N == m["paper"]["N"]
    assert m["T"] == 10 and m["tau"] == 0.01
    # every subsystem certified and verified
    assert b.ok.all(), {Status(s).label for s in b.status}
    assert m["n_certified"] == N and m["n_failed"] == 0
    # rho_i = ||D_i||^2 / mu_i equals the paper's to 4 significant digits where D_i != 0
    rho = b.scalars["rho"]
    has_senders = res.network.interconnection.in_degree() > 0
    assert has_senders.sum() >= N - 1
    paper_rho = m["paper"]["rho"]
    assert {f"{r:.4e}" for r in rho[has_senders]} == {f"{paper_rho:.4e}"}
    np.testing.assert_array_equal(rho[~has_senders], 0.0)
    # the controller cancels exactly the true nonlinearities and ignores the extraneous terms
    np.testing.assert_allclose(b.K[:, 0, 2:], np.broadcast_to(TRUE_NONLINEAR_K, (N, 7)), atol=1e-6)
    # data-based B_i = [0; 1]
    np.testing.assert_allclose(b.B_hat[:, :, 0], np.broadcast_to([0.0, 1.0], (N, 2)), atol=1e-6)
    # Theta_i = 20.1 for Gamma = 20, C_i = [1 1]
    np.testing.assert_allclose(b.C[:, 0, :], np.ones((N, 2)))
    np.testing.assert_allclose(b.scalars["Theta"], 20.1, rtol=1e-9)
    # small-gain condition (eq. comp con) holds; kappa reported beside the paper's
    assert m["certified"] and res.certificate.certified
    assert np.all(res.certificate.Xi < 0)
    assert m["kappa"] == pytest.approx(-np.max(res.certificate.Xi))
    assert m["paper"]["kappa"] == pytest.approx(PAPER_KAPPA[experiment])
    assert m["kappa"] > 0
    # alpha1 = min alpha1_i, alpha2 = max alpha2_i (Theorem 3)
    assert m["alpha1"] == pytest.approx(np.min(b.scalars["alpha1"]))
    assert m["alpha2"] == pytest.approx(np.max(b.scalars["alpha2"]))


@pytest.mark.parametrize("experiment", ["paper_ring", "paper_star", "paper_binary_tree"])
def test_small_gain_recomputed_by_hand(paper_result, experiment):
    """Xi_j = -kappa_j + sum over the receivers i of x_j of rho_i / alpha1_j (edges only)."""
    res = paper_result(experiment)
    b = res.block
    N = res.metrics["N"]
    net = res.network.interconnection
    rho, a1, kap = b.scalars["rho"], b.scalars["alpha1"], b.scalars["kappa"]
    inflow = np.zeros(N)
    for i in range(N):
        senders, _ = net.senders(i)
        inflow[senders] += rho[i]
    np.testing.assert_allclose(res.certificate.Xi, -kap + inflow / a1, rtol=1e-12)


def test_paper_clf_is_evaluable(paper_result):
    res = paper_result("paper_ring")
    x = np.random.default_rng(0).normal(size=(res.metrics["N"], 2))
    V = res.clf(x)
    a1, a2 = res.clf.bounds()
    assert a1 * np.sum(x**2) <= V <= a2 * np.sum(x**2)
    assert a1 == pytest.approx(res.metrics["alpha1"])
