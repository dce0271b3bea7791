"""The Theorem-2 SDP at the size of the problem (issue 19): eliminated Gamma, closed forms.

Each shortcut is checked against the full SDP it replaces, and a user's plant of n = 6 states
written as config strings is designed with the defaults.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose

from ddism_lab.design.direct import assemble_batch, solve_assembled, solve_reduced
from ddism_lab.design.iss_region import closed_form_gamma, fully_actuated_optimum, in_region
from ddism_lab.pipeline import run


def _lmi_max(Phi, Gam, M1, M2, kappa=1.0, mu=1.0):
    W = M1 @ Phi + M2 @ Gam
    return np.linalg.eigvalsh(W + W.T + kappa * Phi + mu * np.eye(Phi.shape[0]))[-1]


def _data(n, m, seed):
    """``M1`` (open loop) and ``M2 = E N`` of rank m for a chain-like plant (n x (m + 1))."""
    rng = np.random.default_rng(seed)
    M1 = np.diag(np.ones(n - 1), 1) + 0.1 * rng.standard_normal((n, n))
    B = np.vstack([np.zeros((n - m, m)), np.eye(m)])
    M2 = B @ rng.standard_normal((m, m + 1))  # one direction of Gamma is inert
    return M1, M2


@pytest.mark.parametrize(("n", "m", "cap"), [(4, 2, 1e4), (5, 3, 1e2), (6, 2, 1e6)])
def test_reduced_sdp_has_the_full_sdps_optimum(n, m, cap):
    """Elimination lemma: same optimum lambda_max(Phi); the closed-form Gamma satisfies thm4."""
    M1, M2 = _data(n, m, seed=n)
    A, b = assemble_batch(
        M1[None],
        M2[None],
        np.ones(1),
        np.ones(1),
        lmi_margin=1e-6,
        cond_cap=cap,
        objective="max_alpha1",
    )
    st_full, Phi_full, _ = solve_assembled(A[0], b[0], n, M2.shape[1], "max_alpha1")
    U, s, _ = np.linalg.svd(M2)
    Nn = U[:, m:]
    st_red, Phi = solve_reduced(
        M1, Nn, kappa=1.0, mu=1.0, lmi_margin=1e-6, cond_cap=cap, objective="max_alpha1"
    )
    assert st_full == st_red
    if st_full != "optimal":
        pytest.skip(f"this draw is {st_full} at cap {cap:g}")
    t_full, t_red = np.linalg.eigvalsh(Phi_full)[-1], np.linalg.eigvalsh(Phi)[-1]
    assert t_red == pytest.approx(t_full, rel=1e-5)
    G = closed_form_gamma(Phi, M1, M2, 1.0, 1.0, 1e-6)
    assert _lmi_max(Phi, G, M1, M2) < 0  # eq. thm4 with the returned numbers
    # unactuated block untouched, actuated block -mu I (basis [R, N]): nothing faster needed
    W = M1 @ Phi + M2 @ G
    L = W + W.T + Phi + (1 + 1e-6) * np.eye(n)
    R = U[:, :m]
    np.testing.assert_allclose(R.T @ L @ R, -np.eye(m), atol=1e-8 * np.abs(L).max())
    np.testing.assert_allclose(R.T @ L @ Nn, 0.0, atol=1e-8 * np.abs(L).max())


def test_fully_actuated_optimum_is_the_region_sdps():
    """rank(E N) = n: Phi = t* I, every mode at -omega; the region's SDP gives the same t*."""
    n, omega = 4, 2000.0
    rng = np.random.default_rng(1)
    M1 = rng.standard_normal((n, n))
    M2 = rng.standard_normal((n, n + 1))
    Phi, G = fully_actuated_optimum(M1, M2, 1.0, 1.0, 1e-6, omega)
    assert _lmi_max(Phi, G, M1, M2) < 0
    lam = np.linalg.eigvals((M1 @ Phi + M2 @ G) @ np.linalg.inv(Phi))
    assert in_region(lam, omega).all()
    np.testing.assert_allclose(lam, -omega, rtol=1e-9)
    A, b = assemble_batch(
        M1[None],
        M2[None],
        np.ones(1),
        np.ones(1),
        lmi_margin=1e-6,
        cond_cap=100.0,
        objective="max_alpha1",
        disk=np.array([omega]),
    )
    status, Phi_sdp, _ = solve_assembled(A[0], b[0], n, n + 1, "max_alpha1", disk=True)
    assert status == "optimal"
    # the SDP cannot beat the closed form (up to its tolerance)
    assert np.linalg.eigvalsh(Phi_sdp)[-1] >= Phi[0, 0] * (1 - 1e-5)
    assert np.linalg.eigvalsh(Phi_sdp)[-1] == pytest.approx(Phi[0, 0], rel=1e-4)
    # not fully actuated: no closed form
    assert fully_actuated_optimum(M1, M2[:, :2] @ np.ones((2, n + 1)), 1, 1, 1e-6, omega) is None


def _chain(n: int) -> list[str]:
    """A chain of integrators, quadratic terms in its two actuated rows (config strings)."""
    f = [f"x{k + 2}" for k in range(n - 2)] + [f"x{n} + x1*x2", f"-x{n - 1} + x1**2 + x{n}**2"]
    rows = ["[0.0,0.0]"] * (n - 2) + ["[1.0,0.0]", "[0.0,1.0]"]
    return [
        "plant.f=[" + ",".join(f"'{e}'" for e in f) + "]",
        "plant.B=[" + ",".join(rows) + "]",
        "plant.gamma=['0.5*sin(10*t)','0']",
        "plant.gamma_bound=0.5",
        "dictionary=polynomial",
        "dictionary.degree=2",
    ]


def test_six_state_chain_certified_with_the_defaults():
    """n = 6, z = 27, m = 2: certified and composed in round 0 with the defaults."""
    cfg = compose(
        [
            "experiment=smoke",
            "topology.n_subsystems=4",
            "topology.pattern=null",
            "parallel=sequential",
            "logger=none",
            "sim.enabled=false",
            *_chain(6),
        ]
    )
    res = run(cfg)
    m, b = res.metrics, res.block
    assert m["z"] == 27 and m["certified"] and len(m["rounds"]) == 1
    assert b.ok.all()
    sc = b.scalars
    assert np.all(sc["lmi_max_eig"] < 0) and np.all(sc["phi_min_eig"] > 0)
    # usable gains: the data-based closed loop inside the LMI region of the run's step
    assert np.all(sc["euler_margin"] > 0)


def test_rescale_restores_the_margin_and_keeps_the_gains():
    """(Phi, Y) -> s (Phi, Y): eq. thm4 regains its margin, G1 = Y P (hence K) is unchanged."""
    from types import SimpleNamespace

    from ddism_lab.design.iss import _rescale

    n, T = 3, 5
    rng = np.random.default_rng(4)
    E = rng.standard_normal((1, n, T))
    Y = (np.linalg.pinv(E[0]) @ (-2.0 * np.eye(n)))[None]  # E Y = -2 I
    Phi = np.eye(n)[None]
    mu = np.array([3.0 + 1e-3])  # L = E Y + Y'E' + Phi + mu I = 1e-3 I: violated
    out = SimpleNamespace(Phi=Phi.copy(), Y=Y.copy())
    G1 = Y[0] @ np.linalg.inv(Phi[0])
    _rescale(out, E, np.ones(1), mu, np.ones(1, bool), 1e-6)
    EY = E[0] @ out.Y[0]
    L = EY + EY.T + out.Phi[0] + mu[0] * np.eye(n)
    assert np.linalg.eigvalsh(L)[-1] <= -1e-6
    np.testing.assert_allclose(out.Y[0] @ np.linalg.inv(out.Phi[0]), G1, rtol=1e-12)
    assert out.Phi[0, 0, 0] > 1.0  # alpha's shrink by 1 / s


@pytest.mark.parametrize(
    ("objective", "m", "disk", "seed"),
    [("max_alpha1", 0, False, 0), ("feasibility", 0, False, 1), ("max_alpha1", 1, False, 2),
     ("max_alpha1", 0, True, 3), ("max_alpha1", 0, False, 4)],
)  # fmt: skip
def test_two_state_blocks_as_second_order_cones_solve_the_same_sdp(objective, m, disk, seed):
    """At n = 2 the 2 x 2 PSD blocks go to Clarabel as second-order cones: the optimum is the
    one of the same problem posed with Clarabel's PSD cones, and the returned point satisfies
    every block of the original (svec) formulation."""
    import clarabel
    import scipy.sparse as sp

    from ddism_lab.design.direct import _settings, _structure, _triu

    M1, M2 = _data(2, 1, seed)
    Q1 = Q2 = None
    if m:
        rng = np.random.default_rng(seed)
        Q1, Q2 = rng.standard_normal((1, m, 2)), rng.standard_normal((1, m, M2.shape[1]))
    kw = {"lmi_margin": 1e-6, "cond_cap": 1e4, "objective": objective}
    A, b = assemble_batch(
        M1[None], M2[None], np.ones(1), np.ones(1), Q1=Q1, Q2=Q2,
        disk=np.array([50.0]) if disk else None, **kw,
    )  # fmt: skip
    r = M2.shape[1]
    status, Phi, Gam = solve_assembled(
        A[0], b[0], 2, r, objective, m=m, gain_weight=0.1 if m else 0.0, disk=disk
    )
    st = _structure(2, r, objective, m, disk)
    assert st["rot"] is not None and "SecondOrder" in type(st["cones"][0]).__name__
    psd = [clarabel.PSDTriangleConeT(2) if "SecondOrder" in type(c).__name__ else c
           for c in st["cones"]]  # fmt: skip
    q = st["q"].copy()
    if m:
        q[-1] = 0.1
    ref = clarabel.DefaultSolver(st["P"], q, sp.csc_matrix(A[0]), b[0], psd, _settings(200))
    sol = ref.solve()
    assert status == "optimal" and str(sol.status) == "Solved"
    x_ref = np.asarray(sol.x)
    # the objective value of the returned point is the PSD formulation's optimum
    x = np.zeros_like(x_ref)
    ri, ci, _ = _triu(2)
    x[:3], x[3 : 3 + 2 * r] = Phi[ri, ci], Gam.ravel()  # the variables' order
    x[3 + 2 * r :] = x_ref[3 + 2 * r :]  # t (and beta): read back from the blocks below
    if objective == "max_alpha1":
        x[3 + 2 * r] = np.linalg.eigvalsh(Phi)[-1]
        assert x[3 + 2 * r] == pytest.approx(x_ref[3 + 2 * r], rel=1e-5, abs=1e-7)
    # every 2 x 2 block of the svec formulation holds at the returned Phi, Gamma
    slack = b[0] - A[0] @ x
    for k in range(4 if objective == "max_alpha1" else 2):
        a, s2b, c = slack[3 * k : 3 * k + 3]
        blk = np.array([[a, s2b / np.sqrt(2)], [s2b / np.sqrt(2), c]])
        scale = max(1.0, np.abs(blk).max())
        if objective == "max_alpha1" and k == 2:  # t I - Phi with t = lambda_max(Phi)
            assert np.linalg.eigvalsh(blk)[0] >= -1e-7 * scale
        elif not (objective == "max_alpha1" and k == 3):  # k = 3 depends on t's tolerance
            assert np.linalg.eigvalsh(blk)[0] >= -1e-7 * scale


def test_closed_form_gamma_of_a_stack_is_each_subsystems_own():
    """The batched closed form gives every subsystem the numbers it gets alone or in any other
    stack (a design does not depend on its shard), those of the formula written out for one
    matrix, and NaN with ``ok = False`` where the one-matrix form returns None."""
    from ddism_lab.design.iss_region import closed_form_gamma_batch

    rng = np.random.default_rng(7)
    S, n = 9, 3
    M1 = rng.standard_normal((S, n, n))
    M2 = rng.standard_normal((S, n, 2)) @ np.diag([1.0, 1e-12])  # rank 1 (+ noise direction)
    M2[4] = 0.0  # no input direction: no closed form
    M2[6, 0, 0] = np.nan
    A = rng.standard_normal((S, n, n))
    Phi = A @ np.swapaxes(A, 1, 2) + np.eye(n)
    kappa, mu = rng.uniform(0.5, 2.0, S), rng.uniform(0.5, 2.0, S)
    G, ok = closed_form_gamma_batch(Phi, M1, M2, kappa, mu, 1e-6, rank=2)
    assert ok.tolist() == [k not in (4, 6) for k in range(S)]
    assert np.isnan(G[~ok]).all()
    odd = np.arange(1, S, 2)
    G_odd, _ = closed_form_gamma_batch(Phi[odd], M1[odd], M2[odd], kappa[odd], mu[odd], 1e-6, 2)
    np.testing.assert_array_equal(G_odd, G[odd])  # bitwise: the stack does not matter
    assert closed_form_gamma(Phi[4], M1[4], M2[4], kappa[4], mu[4], 1e-6, rank=2) is None
    for k in np.flatnonzero(ok):
        one = closed_form_gamma(Phi[k], M1[k], M2[k], kappa[k], mu[k], 1e-6, rank=2)
        np.testing.assert_array_equal(G[k], one)  # a stack of one: the same numbers
        # the formula written out for one matrix (R, N_ from the SVD of M2, rank 1 here)
        Uu = np.linalg.svd(M2[k])[0]
        R, Nn = Uu[:, :1], Uu[:, 1:]
        Q = M1[k] @ Phi[k]
        Q = Q + Q.T + kappa[k] * Phi[k] + (mu[k] + 1e-6) * np.eye(n)
        X = -(0.5 * (R.T @ Q @ R) + 0.5 * mu[k] * np.eye(1)) @ R.T - (R.T @ Q @ Nn) @ Nn.T
        np.testing.assert_allclose(G[k], np.linalg.pinv(R.T @ M2[k]) @ X, rtol=1e-10, atol=1e-12)
        # eq. thm4 with its margin holds in the actuated direction: -mu there
        W = M1[k] @ Phi[k] + M2[k] @ G[k]
        L = W + W.T + kappa[k] * Phi[k] + (mu[k] + 1e-6) * np.eye(n)
        u = np.linalg.svd(M2[k])[0][:, 0]
        assert u @ L @ u == pytest.approx(-mu[k], rel=1e-8)
