"""The guarantees checked, not only simulated: the sampled network-CLF check (designer side) and
Theorem Filippov's equivalent control along an ISM simulation."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from ddism_lab.checks import CheckSettings, clf_check
from ddism_lab.config import ConfigError, compose, validate_config
from ddism_lab.design.guarantees import check_network_clf, local_rates, sample_box_states
from ddism_lab.equivalent import EquivalentSettings, equivalent_control_run
from ddism_lab.pipeline import run

# a plant written as config strings (not the paper's): a damped oscillator with dictionary terms,
# a matched sine perturbation of its own, on a ring
USER_PLANT = [
    "plant.f=['x2','-2*x1 - 0.5*x2 + 0.3*x1*x2 + 0.2*sin(x1*x2)']",
    "plant.B=[[0.0],[1.0]]",
    "plant.gamma=['5*sin(40*t)']",
    "plant.gamma_bound=5.0",
    "plant.name=user_oscillator",
]


@pytest.fixture(scope="module")
def designed():
    """The smoke ring (paper plant, N = 8), design only."""
    return run(compose(["experiment=smoke", "sim.enabled=false"]))


def _coupling(r):
    D, _ = r.network.coupling_for(r.block.index)
    return np.einsum("sap,sbp->sab", D, D)


def _check(r, block, box, **kw):
    sc = block.scalars
    return check_network_clf(
        block.index, block.F, block.P, _coupling(r), sc["rho"], sc["kappa"], r.certificate.Xi,
        block.ok, r.network.dictionary, kappa=r.certificate.kappa, box=box, **kw,
    )  # fmt: skip


def test_clf_check_passes_on_a_certified_design(designed):
    r = designed
    assert r.certificate.certified
    for box in (1.0, 5e3):
        c = _check(r, r.block, box, n_samples=128)
        assert c.ok, c.to_dict()
        d = c.to_dict()
        assert d["n_checked"] == 8 and d["n_violations"] == 0
        assert 0 <= d["worst_margin"] < 1.0  # tight: the binding subsystem sits near -kappa
        assert d["worst_iss_margin"] >= 0
        assert np.all(c.max_rate <= -r.block.scalars["kappa"])  # eq. ISS-con2 at every sample


def test_local_rates_match_a_finite_difference_of_v(designed):
    """a_j is the Lie derivative of V_j along the data-based loop (worst-case w) over V_j."""
    r, b = designed, designed.block
    X = sample_box_states(b.index[:2], 2, 2.0, n_samples=4)
    Z = r.network.dictionary.transform(X)
    rho = b.scalars["rho"][:2]
    DDt = _coupling(r)[:2]
    a = local_rates(b.F[:2], b.P[:2], DDt, rho, Z, X)
    # worst-case w for the coupling: D w = DD' P x / rho; then dV/dt by a small Euler step
    for s in range(2):
        for q in range(X.shape[1]):
            x = X[s, q]
            px = b.P[s] @ x
            xdot = b.F[s] @ Z[s, q] + DDt[s] @ px / rho[s]
            h = 1e-7
            v = lambda y, P=b.P[s]: y @ P @ y  # noqa: E731
            # V' - rho |w|^2 with |w|^2 = |D' P x|^2 / rho^2 (w = D' P x / rho)
            w2 = px @ DDt[s] @ px / rho[s] ** 2
            lie2 = (v(x + h * xdot) - v(x - h * xdot)) / (2 * h) - rho[s] * w2
            assert a[s, q] == pytest.approx(lie2 / v(x), rel=1e-5, abs=1e-6)


def test_clf_check_flags_a_broken_design(designed):
    r = designed
    broken = copy.deepcopy(r.block)
    # a cancellation residual on x1^2 in subsystem 3: invisible to the LMI, it grows with |x|
    broken.F[3, 1, 2] += 1e-3
    small = _check(r, broken, 1.0, n_samples=64)
    big = _check(r, broken, 5e5, n_samples=64)  # the paper's largest box
    assert small.ok  # near the origin the linear part dominates
    d = big.to_dict()
    assert not big.ok and d["worst_subsystem"] == 3 and d["n_violations"] == 1
    assert d["worst_margin"] < 0 and np.abs(d["worst_state"]).max() > 1.0
    # an unstable linear part is flagged anywhere
    broken = copy.deepcopy(r.block)
    broken.F[5, :, :2] = np.eye(2)
    c = _check(r, broken, 1e-3, n_samples=16)
    assert not c.ok and c.to_dict()["worst_subsystem"] == 5


def test_clf_check_chunks_and_seeds_are_reproducible(designed):
    r = designed
    a = clf_check(r.design, 10.0, n_samples=32, seed=3, chunk=3)
    b = clf_check(r.design, 10.0, n_samples=32, seed=3, chunk=512)
    assert a == b


def test_equivalent_control_matches_minus_gamma(designed, tmp_path):
    r = designed
    sim = {
        "enabled": True, "dt": 1e-4, "representatives": 3, "figure_formats": ["png"],
        "scenarios": [{"name": "ism", "controller": "ism", "x0_box": 1.0, "horizon": 0.4}],
    }  # fmt: skip
    out = equivalent_control_run(
        r.network, r.block, sim, EquivalentSettings(horizon=0.4), seed=0, out_dir=tmp_path,
        formats=("png",),
    )  # fmt: skip
    assert out["sim_status"] == "ok" and out["max_abs_sigma_over_band"] <= 1.0
    assert out["rel_l2_error"] < 0.03, out
    assert out["rel_linf_error"] < 0.06, out
    assert (tmp_path / "figures" / "equivalent_control.png").stat().st_size > 10_000
    # a sine perturbation with per-subsystem phases: the re-evaluated gamma must be the applied one
    sim["scenarios"][0]["perturbation"] = {"kind": "sine", "phase_spread": 3.0, "frequency": 60.0}
    out = equivalent_control_run(r.network, r.block, sim, EquivalentSettings(), seed=5)
    assert out["rel_l2_error"] < 0.03, out
    # no ISM: nothing to check, said so
    sim["scenarios"][0]["controller"] = "iss_only"
    assert "skipped" in equivalent_control_run(
        r.network, r.block, sim, EquivalentSettings(), seed=0
    )


def test_metrics_json_reports_the_guarantees_for_a_user_plant(tmp_path):
    cfg = compose(
        [
            "experiment=smoke",
            *USER_PLANT,
            "sim.representatives=2",
            "sim.engine=numpy",  # no kernel to compile for this plant
            "sim.figures=false",
            "sim.scenarios=[{name: ism, controller: ism, x0_box: 1.0, horizon: 0.3}]",
            "checks.clf_samples=16",
            "checks.equivalent=true",  # off in experiment=smoke
        ]
    )
    res = run(cfg, out_dir=tmp_path)
    g = json.loads((tmp_path / "metrics.json").read_text())["guarantees"]
    assert res.certificate.certified
    assert g["clf"]["ok"] is True and g["clf"]["box"] == 1.0  # the ISM scenario's box
    assert g["clf"]["worst_subsystem"] in range(8)
    assert g["equivalent"]["rel_l2_error"] < 0.05, g["equivalent"]
    assert g["equivalent"]["figure"] == []


def test_check_settings_are_validated_with_the_key_named():
    assert CheckSettings.from_config(None).clf_samples == 64
    with pytest.raises(ValueError, match="checks.clf_samples"):
        CheckSettings.from_config({"clf_samples": 2.5})
    with pytest.raises(ValueError, match="checks.nope is not a known key"):
        CheckSettings.from_config({"nope": 1})
    with pytest.raises(ConfigError, match="checks.equivalent_horizon"):
        validate_config(compose(["experiment=smoke", "checks.equivalent_horizon=-1"]))


def test_clf_check_on_a_heterogeneous_network():
    """Two classes (n = 2 and n = 3): each class's rates with its own dictionary and D_i."""
    res = run(compose(["experiment=mixed_ring", "sim.enabled=false", "checks.clf_box=2.0"]))
    g = res.metrics["guarantees"]
    assert res.certificate.certified
    c = g["clf"]
    assert c["ok"] is True and c["n_checked"] == 40 and c["n_violations"] == 0
    assert len(c["per_class"]) == 2 and c["states_per_subsystem"] == [68, 72]
    assert c["worst_margin"] == min(d["worst_margin"] for d in c["per_class"])
    assert g["equivalent"] == {"skipped": "sim.enabled is false"}
