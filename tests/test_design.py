"""Theorem 2 / Lemma 3 / verification / Algorithm 1 on small networks and bad inputs."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import compose, designed

from ddism_lab.config import ConfigError, validate_config
from ddism_lab.data import CollectionSettings, DataError, Dataset, collect_trajectories
from ddism_lab.design.algorithm import DesignSettings, design_dataset
from ddism_lab.design.iss import (
    ISSProblem,
    ISSSettings,
    data_matrices,
    design_iss_certificate,
)
from ddism_lab.design.status import Status
from ddism_lab.dictionary import Dictionary
from ddism_lab.expressions import ExpressionError
from ddism_lab.network import build_network
from ddism_lab.pipeline import run
from ddism_lab.plant import Plant, paper_plant_spec

PATTERN = np.array([[0.0, 1.0], [1.0, 0.0]])


def _dataset(S=6, T=10, seed=0, **kw) -> Dataset:
    plant = Plant(paper_plant_spec())
    D = np.tile(0.01 * PATTERN, (S, 1, 1))
    return collect_trajectories(
        plant, CollectionSettings(T=T, **kw), np.arange(S), D, np.full(S, 0.01), seed=seed
    )


def _design(ds, dictionary=None, **iss):
    dictionary = dictionary or Dictionary.paper_extended()
    S = ds.n_subsystems
    return design_dataset(
        ds, dictionary, np.ones(S), np.ones(S), DesignSettings(iss=ISSSettings(**iss))
    )


@pytest.mark.parametrize("formulation", ["eliminated", "literal"])
@pytest.mark.parametrize("objective", ["max_alpha1", "feasibility"])
def test_problem_is_dpp(formulation, objective):
    prob = ISSProblem(formulation, objective, n=2, z=9, T=10, lmi_margin=1e-6, cond_cap=100)
    assert prob.is_dpp()


def test_formulations_and_interfaces_agree():
    """Where both are accurate (verified), literal and eliminated give the same certificate."""
    ds = _dataset(S=12, seed=3)
    blocks = {
        (f, i): _design(ds, formulation=f, interface=i)
        for f, i in [("eliminated", "direct"), ("eliminated", "cvxpy"), ("literal", "cvxpy")]
    }
    ref = blocks[("eliminated", "direct")]
    assert ref.ok.sum() >= 9  # the others are flagged, not wrong (Algorithm 1 recollects them)

    def at_cap(b):  # solved within design.cond_cap (not with the relaxed cap of CAP_RELAX)
        return b.ok & (b.scalars["alpha2"] / b.scalars["alpha1"] <= 100 * (1 + 1e-6))

    for key, b in blocks.items():
        both = at_cap(ref) & at_cap(b)
        assert both.sum() >= 6, key
        # alpha1 = 1 / lambda_max(Phi) is the optimum of max_alpha1: unique
        np.testing.assert_allclose(
            b.scalars["alpha1"][both], ref.scalars["alpha1"][both], rtol=1e-4
        )
        np.testing.assert_allclose(b.K[both][:, 0, 2:], ref.K[both][:, 0, 2:], atol=1e-6)
        np.testing.assert_allclose(b.B_hat[both], ref.B_hat[both], atol=1e-8)
    # the two interfaces solve the same conic problem
    cv = blocks[("eliminated", "cvxpy")]
    same = at_cap(cv) & at_cap(ref)
    np.testing.assert_allclose(cv.P[same], ref.P[same], rtol=1e-4)


def test_certificate_rechecked_with_returned_numbers():
    ds = _dataset(S=6)
    b = _design(ds)
    ok = b.ok
    assert ok.sum() >= 4
    sc = {k: v[ok] for k, v in b.scalars.items()}
    assert np.all(sc["phi_min_eig"] > 0)
    assert np.all(sc["lmi_max_eig"] < 0)
    assert np.all(sc["res_thm1"] <= 1e-8) and np.all(sc["res_thm2"] <= 1e-8)
    assert np.all(sc["cb_min_eig"] > 0) and np.all(sc["theta_slack"] > 0)
    # a flagged subsystem says why
    for r in np.flatnonzero(~ok):
        assert "residual" in b.messages[r] or "disagrees" in b.messages[r]
    # independent re-check of the LMI (thm4) from the raw data and the returned P, K
    r = int(np.flatnonzero(ok)[0])
    Delta, E = data_matrices(Dictionary.paper_extended(), ds.X, ds.Xdot, ds.DW())
    cert = design_iss_certificate(
        Delta[r], E[r], ds.U[r], n=2, kappa=1.0, mu=1.0, D_norm=0.01, settings=ISSSettings()
    )
    L = cert.Y.T @ E[r].T + E[r] @ cert.Y + np.eye(2) + cert.Phi
    assert np.linalg.eigvalsh(L)[-1] < 0
    np.testing.assert_allclose(cert.K, ds.U[r] @ cert.G)
    np.testing.assert_allclose(cert.P, np.linalg.inv(cert.Phi))
    np.testing.assert_allclose(cert.P, b.P[r])


def test_feasibility_objective_reports_composition_honestly():
    res = designed("paper_fully_connected", "design.objective=feasibility")
    m = res.metrics
    assert m["objective"] == "feasibility"
    assert res.block.ok.all()
    xi = res.certificate.Xi
    assert m["certified"] == bool(np.max(xi) < 0)
    if not m["certified"]:
        assert "small-gain condition fails" in m["composition_message"]


# ------------------------------------------------------------------ bad inputs
def test_T_not_above_z_is_reported():
    b = _design(_dataset(S=3, T=9))
    assert set(b.status) == {int(Status.DATA_NOT_RICH)}
    assert "T > z_i" in b.messages[0] and "data.T >= 10" in b.messages[0]


def test_constant_trajectory_is_not_rich():
    ds = _dataset(S=2)
    ds.X[:] = 1.0
    ds.Xbar[:] = 1.0
    b = _design(ds)
    assert set(b.status) == {int(Status.DATA_NOT_RICH)}
    assert "rank" in b.messages[0]


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_or_inf_in_data(bad):
    ds = _dataset(S=3)
    ds.Xdot[1, 0, 4] = bad
    b = _design(ds)
    assert b.status[1] == int(Status.DATA_INVALID) and "NaN or inf" in b.messages[1]
    assert b.ok[[0, 2]].all()  # the others are unaffected


def test_D_of_wrong_shape():
    plant = Plant(paper_plant_spec())
    with pytest.raises(DataError, match=r"D has shape \(3, 3, 2\), expected \(S, n, p\)"):
        collect_trajectories(
            plant, CollectionSettings(), np.arange(3), np.zeros((3, 3, 2)), np.zeros(3), seed=0
        )
    ds = _dataset(S=2)
    with pytest.raises(DataError, match="Dataset.D has shape"):
        Dataset(**{**ds.__dict__, "D": np.zeros((2, 3, 2))})


@pytest.mark.parametrize(
    "override, key",
    [
        ("design.kappa=0", "design.kappa"),
        ("design.mu=-1", "design.mu"),
        ("design.kappa=-0.5", "design.kappa"),
    ],
)
def test_nonpositive_kappa_mu(override, key):
    with pytest.raises(ConfigError, match=key):
        validate_config(compose(["experiment=smoke", override]))


def test_dictionary_missing_a_true_term_is_caught():
    """Without cos(x1*x2) and with T well above z_i, the Lemma-1 residuals flag the mismatch."""
    terms = [t for t in Dictionary.paper_extended().nonlinear_terms if "cos" not in t]
    b = _design(_dataset(S=4, T=30), Dictionary(2, terms))
    assert set(b.status) == {int(Status.MODEL_MISMATCH)}
    assert "dictionary probably misses a term" in b.messages[0]
    # the complete dictionary passes on the same data
    assert _design(_dataset(S=4, T=30)).ok.all()


@pytest.mark.parametrize(
    "expr", ["__import__('os').system('true')", "x1.real", "open('f')", "x3 + 1", "x1 +"]
)
def test_unsafe_plant_expression_refused(expr):
    cfg = compose(["experiment=smoke"])
    plant = dict(validate_config(cfg).plant)
    plant["f"] = [expr, plant["f"][1]]
    with pytest.raises(ExpressionError, match=r"plant\.f\[0\]"):
        build_network(plant, {"kind": "paper_extended"}, validate_config(cfg).topology)


def test_infeasible_subsystem_reported_not_raised():
    """kappa_i huge: cond(Phi) <= cond_cap cannot hold; only that subsystem fails, with reason."""
    ds = _dataset(S=3)
    S = 3
    b = design_dataset(
        ds,
        Dictionary.paper_extended(),
        np.array([1.0, 1e9, 1.0]),
        np.ones(S),
        DesignSettings(),
    )
    assert b.ok[0] and b.ok[2]
    assert b.status[1] in (int(Status.SDP_INFEASIBLE), int(Status.SDP_FAILED))
    assert "solver status" in b.messages[1] or "solver error" in b.messages[1]


# ------------------------------------------------------------------ Algorithm 1
def test_algorithm1_collects_again_with_longer_T():
    """Round 0 with T = z_i (T_min lowered on purpose) fails everywhere; round 1 doubles T."""
    res = run(compose(["experiment=smoke", "data.T=9", "design.T_min=2", "sim.enabled=false"]))
    rounds = res.metrics["rounds"]
    assert rounds[0]["T"] == 9 and rounds[0]["n_ok"] == 0
    assert rounds[0]["failures"] == {"data_not_rich": res.metrics["N"]}
    assert rounds[0]["plan"]["T"] == [18]
    assert rounds[1]["T"] == 18 and rounds[1]["n_ok"] == res.metrics["N"]
    assert res.metrics["certified"]
    assert set(res.block.round) == {1}


RIGID_BODY = [
    "plant.name=rigid_body",
    "plant.f=['-0.5*x2*x3','1.0*x1*x3','-0.4*x1*x2']",
    "plant.B=[[1.0,0.0,0.0],[0.0,0.5,0.0],[0.0,0.0,0.8]]",
    "plant.gamma=['0.5*sin(10*t)','0.5*cos(10*t)','0']",
    "plant.gamma_bound=0.71",
    "dictionary=polynomial",
    "dictionary.degree=2",
    "data.internal_input=zero",
    "data.T=12",  # = z + m: one experiment pair in round 0
]
SMALL = [
    "experiment=smoke",
    "topology.n_subsystems=3",
    "topology.pattern=null",
    "parallel=sequential",
    "sim.enabled=false",
]


def test_invariant_set_collects_several_pairs_not_longer_T():
    """Torque-free rigid body: the zero-input data keep an invariant (bar Delta rank 6 < 9 for
    any T); Algorithm 1 stacks two experiment pairs at the same T and certifies."""
    res = run(compose([*SMALL, *RIGID_BODY]))
    r0, r1 = res.metrics["rounds"][:2]
    assert r0["failures"] == {"data_not_rich": 3}
    assert "Delta_bar has rank" in r0["first"]["data_not_rich"]["message"]
    assert r0["plan"] == {"T": [r0["T"]], "experiments": [2], "excitation_scale": [1.0]}
    assert r1["T"] == r0["T"] == 9 + 3  # T_min = z + m, unchanged
    assert res.certificate.certified
    np.testing.assert_array_equal(res.block.scalars["rank_delta_bar"], 9)
    # the summary keeps round 0's cause although the network ends certified
    summary = res.metrics["design"]
    assert summary["failures_by_round"][0] == {"data_not_rich": 3}
    assert summary["first_cause"]["status"] == "data_not_rich"


def test_data_that_blow_up_get_a_smaller_excitation_and_shorter_experiments():
    """x2' = x2**3 + ... escapes within the horizon from x0 = 3: data_invalid, then half the
    excitation and twice the experiment pairs at the same T (not a longer T)."""
    res = run(
        compose(
            [
                *SMALL,
                "plant.f=['x2','x2**3 + x1**2']",
                "plant.B=[[0.0],[1.0]]",
                "plant.gamma=['0']",
                "plant.gamma_bound=0",
                "dictionary=polynomial",
                "dictionary.degree=3",
            ]
        )
    )
    r0 = res.metrics["rounds"][0]
    bad = set(r0["failures"])
    assert bad and bad <= {"data_invalid", "data_unbounded"}
    assert r0["plan"]["experiments"] == [2] and r0["plan"]["excitation_scale"] == [0.5]
    assert res.metrics["rounds"][1]["T"] == r0["T"]
    assert res.certificate.certified


def test_first_cause_named_when_not_certified():
    """A network that fails: metrics name round 0's first cause with its hint."""
    res = run(compose([*SMALL, "design.kappa=1e4", "design.max_rounds=2"]))
    assert not res.certificate.certified
    m = res.metrics
    assert m["design"]["failures_by_round"] == [r["failures"] for r in m["rounds"]]
    cause = m["design"]["first_cause"]
    assert cause["round"] == 0 and cause["status"] in m["rounds"][0]["failures"]
    assert cause["hint"] and cause["status"] in m["first_failure"]


def test_T_starts_at_z_plus_m():
    """data.T below z_i + m_i: Algorithm 1 starts at T_min = z_i + m_i (Lemma 1's rank)."""
    res = run(compose(["experiment=smoke", "data.T=6", "sim.enabled=false"]))
    assert res.metrics["rounds"][0]["T"] == 9 + 1
    assert res.metrics["certified"]


def test_failed_run_exits_nonzero_with_reason(tmp_path):
    env_root = tmp_path / "root"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ddism_lab",
            "experiment=smoke",
            "topology.weight=50",
            "design.max_rounds=1",
        ],
        capture_output=True,
        text=True,
        env={"DDISM_ROOT": str(env_root), "PATH": ""},
    )
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("ddism-lab: not certified:") and "small-gain condition fails" in last
    # artefacts are still written
    assert list(env_root.glob("outputs/runs/smoke/*/metrics.json"))


# ------------------------------------------------------------------ the one rule
DESIGN_DIR = Path(__file__).resolve().parent.parent / "ddism_lab" / "design"
FORBIDDEN = ("ddism_lab.plant", "ddism_lab.data", "ddism_lab.simulate")


def test_design_package_never_imports_the_plant():
    for path in DESIGN_DIR.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert not name.startswith(FORBIDDEN), f"{path.name} imports {name}"
    code = (
        "import sys, ddism_lab.design.algorithm, ddism_lab.design.iss, ddism_lab.design.ism, "
        "ddism_lab.design.verify, ddism_lab.design.compose, ddism_lab.design.direct; "
        "print([m for m in sys.modules if m in ('ddism_lab.plant', 'ddism_lab.data')])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_robust_variant_certifies_noisy_ring():
    """Beyond the paper: with noise 1e-8 on the measured states and derivatives the plain design
    uses noise as fake actuation (thm3 fails); the robust variant (m dominant input directions of
    E N, joint least-squares B) certifies, and the cancellation error stays small."""
    common = [
        "experiment=paper_ring",
        "topology.n_subsystems=300",
        "data.noise_std=1e-8",
        "data.T=40",
        "data.x0_amplitude=1",
        "design.eq_tol=1e-6",
        "ism.region=0",  # the precision screen models rounding, not measurement noise
        "sim.enabled=false",
        "parallel.progress=false",
    ]
    plain = run(compose([*common, "design.max_rounds=1"]))
    assert plain.block.ok.mean() < 0.5 and not plain.metrics["certified"]
    robust = run(compose([*common, "design.robust=true", "ism.b_estimator=joint"]))
    assert robust.metrics["certified"] and robust.block.ok.all()
    K2 = robust.block.K[:, 0, 2:]
    assert np.abs(K2 - [-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0]).max() < 1e-2
    np.testing.assert_allclose(
        robust.block.B_hat[:, :, 0], np.broadcast_to([0, 1.0], (300, 2)), atol=1e-6
    )


def test_robust_theta_carries_the_noise_mismatch_into_the_ism_gain():
    """Beyond the paper (ism.theta_rule=robust): at noise 1e-4 the predicted sliding mismatch
    over |x| <= 1 exceeds the paper's margin eta = 0.1, so the paper's Theta (with the screen)
    cannot certify every subsystem; carried into Theta_i it is covered and the band holds."""
    from ddism_lab.simulate import simulate

    common = [
        "experiment=paper_ring",
        "topology.n_subsystems=100",
        "data.noise_std=1e-4",
        "data.T=40",
        "data.x0_amplitude=1",
        "design.eq_tol=1e-2",
        "design.residual_tol=1e-2",
        "design.robust=true",
        "ism.b_estimator=joint",
        "ism.region=1.0",
        "sim.enabled=false",
        "parallel.progress=false",
    ]
    paper = run(compose([*common, "design.max_rounds=1"]))
    limited = paper.block.status == int(Status.PRECISION_LIMITED)
    assert limited.any() and not paper.metrics["certified"]
    robust = run(compose([*common, "ism.theta_rule=robust"]))
    sc = robust.block.scalars
    assert robust.metrics["certified"] and robust.block.ok.all()
    assert sc["Theta"].max() > 1.05 * 20.1 and np.all(sc["Theta"] >= 20.1 - 1e-9)
    assert np.all(sc["ism_margin"] >= 5 * sc["mismatch_pred"])  # region_safety
    r = simulate(
        robust.network, robust.block, scenario="ism", x0=1.0, horizon=1.0,
        kappa=robust.certificate.kappa, decimate=100,
    )  # fmt: skip
    m = r.metrics
    assert m["transient_mismatch_x0"] > 0.1  # beyond what Theta = 20.1 could absorb
    assert m["max_abs_sigma_after_first_step"] <= 1.01 * m["sigma_band"]
    assert m["clf_bound_ok"]


def test_pinv_from_svd_is_numpys_pinv_bit_for_bit():
    """The design reuses one SVD for a check and a least squares: the same pseudo-inverse."""
    from ddism_lab.design.iss_data import pinv_from_svd

    rng = np.random.default_rng(4)
    A = rng.standard_normal((6, 7, 10)) * np.logspace(0, 6, 7)[None, :, None]
    A[1, 3] = A[1, 2]  # rank-deficient: a singular value below the cutoff
    A[2] = 0.0  # all zero
    for rcond in (1e-15, 1e-12):
        ref = np.linalg.pinv(A, rcond=rcond)
        np.testing.assert_array_equal(
            pinv_from_svd(*np.linalg.svd(A, full_matrices=False), rcond=rcond), ref
        )


def test_data_checks_with_their_factorisations_kept_decide_alike():
    """check_data_batch(factors=...) keeps the SVDs the design reuses and decides the same."""
    from ddism_lab.design.iss import ISSSettings, check_data_batch

    ds = _dataset(S=8)
    dic = Dictionary.paper_extended()
    Delta, E = data_matrices(dic, ds.X, ds.Xdot, ds.DW())
    Dbar, Ebar = data_matrices(dic, ds.Xbar, ds.Xdotbar, ds.DWbar())
    Delta[3, :, 4:] = Delta[3, :, :1]  # not rich: rank deficient
    fac: dict = {}
    a = check_data_batch(Delta, Dbar, ds.U, E, Ebar, ISSSettings(), fac)
    b = check_data_batch(Delta, Dbar, ds.U, E, Ebar, ISSSettings())
    np.testing.assert_array_equal(a[0], b[0])
    assert a[0][3] == int(Status.DATA_NOT_RICH) and a[1] == b[1]
    for k in ("res_data", "res_data_bar", "rank_delta", "rank_delta_bar"):
        np.testing.assert_array_equal(a[2][k], b[2][k])
    for k in ("cond_delta", "cond_delta_bar"):  # values-only vs vector SVD: LAPACK's last bits
        np.testing.assert_allclose(a[2][k], b[2][k], rtol=1e-13)
    assert set(fac) == {"Delta", "Dbar", "DU"}
    u, s, vt = fac["Delta"]
    assert vt.shape == (8, 10, 10) and u.shape == (8, 9, 9)  # full: the null space of Delta
    z = Delta.shape[1]
    rebuilt = (u * s[:, None, :]) @ vt[:, :z]
    np.testing.assert_allclose(rebuilt, Delta, atol=1e-9 * np.abs(Delta).max())


def test_batched_closed_loop_modes_are_the_row_by_row_ones():
    """_usable_passes' modes of F_1 in one batch: the same eigenvalues, singular Phi included."""
    from types import SimpleNamespace

    from ddism_lab.design.iss_region import _closed_loop_modes, _closed_loop_modes_batch

    rng = np.random.default_rng(9)
    S, n, r = 7, 2, 3
    Phi = rng.standard_normal((S, n, n))
    Phi = Phi @ np.swapaxes(Phi, 1, 2) + np.eye(n)
    out = SimpleNamespace(Phi=Phi)
    Gam, M2 = rng.standard_normal((S, r, n)), rng.standard_normal((S, n, r))
    M1, M1_re = rng.standard_normal((S, n, n)), rng.standard_normal((S, n, n))
    resolved = np.array([0, 1, 0, 1, 1, 0, 0], bool)
    rows = np.array([0, 1, 2, 4, 5])
    lam = _closed_loop_modes_batch(out, Gam, M1, M1_re, M2, resolved, rows)
    for j, k in enumerate(rows):
        ref = _closed_loop_modes(out, Gam, M1_re if resolved[k] else M1, M2, k)
        np.testing.assert_array_equal(lam[j], ref)
    out.Phi[2] = 0.0  # singular: the batch falls back to the row-by-row path (inf modes)
    lam = _closed_loop_modes_batch(out, Gam, M1, M1_re, M2, resolved, rows)
    assert np.isinf(lam[2]).all() and np.isfinite(lam[[0, 1, 3, 4]]).all()
    np.testing.assert_array_equal(lam[0], _closed_loop_modes(out, Gam, M1, M2, 0))


def test_verification_names_each_failed_check_and_passes_the_rest():
    from ddism_lab.design.verify import VerifySettings, verify_batch

    ds = _dataset(S=6)
    b = _design(ds)
    rows = np.flatnonzero(b.ok)[:3]
    assert rows.size == 3
    dic = Dictionary.paper_extended()
    Delta, E = data_matrices(dic, ds.X, ds.Xdot, ds.DW())
    # Theorem 2's own numbers for these rows (Phi, Y, G), one of them then spoiled
    certs = [
        design_iss_certificate(
            Delta[r], E[r], ds.U[r], n=2, kappa=1.0, mu=1.0, D_norm=0.01, settings=ISSSettings()
        )
        for r in rows
    ]
    Phi = np.stack([c.Phi for c in certs])
    Y = np.stack([c.Y for c in certs])
    G = np.stack([c.G for c in certs])
    Phi[1] = -Phi[1]  # not positive definite, and the LMI flips
    ok, msgs, checks = verify_batch(
        Delta[rows], E[rows], Phi, Y, G, np.ones(3), np.ones(3), None, VerifySettings()
    )
    assert ok.tolist() == [True, False, True]
    assert msgs[0] == msgs[2] == ""
    assert "Phi not positive definite" in msgs[1]
    assert checks["phi_min_eig"][1] < 0
