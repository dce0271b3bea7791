"""Automatic kappa_i tuning: margins at least the paper's hand-picked ones (issue: beyond)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER_EXPERIMENTS, designed

from ddism_lab.design.tuning import KappaCurve, choose_kappa


@pytest.mark.parametrize("experiment", PAPER_EXPERIMENTS)
def test_tuned_margin_beats_the_paper(experiment):
    res = designed(experiment, "design.tune_kappa=true")
    m = res.metrics
    assert m["certified"] and m["n_failed"] == 0
    assert m["kappa"] >= m["paper"]["kappa"]
    assert m["tuning"]["kappa_min"] > 0
    # every subsystem's own margin reaches the network's
    assert np.all(-res.certificate.Xi >= m["kappa"] - 1e-12)


def test_choose_kappa_is_max_min_with_mildest_gains():
    curve = KappaCurve(np.array([0.5, 1.0, 2.0, 4.0]), np.array([0.4, 0.3, 0.2, 0.05]))
    inflow = np.array([0.0, 0.06, 0.06, 0.0])
    k = choose_kappa(curve, inflow)
    margins = k - inflow / np.interp(k, curve.kappa, curve.alpha1)
    # the network margin is the best achievable for the bottleneck subsystems
    best = max(kk - 0.06 / a for kk, a in zip(curve.kappa, curve.alpha1, strict=True))
    assert margins.min() == pytest.approx(best)
    assert k[0] == k[3] == min(kk for kk in curve.kappa if kk >= best)


def test_choose_kappa_refuses_an_infeasible_curve():
    with pytest.raises(ValueError, match="no kappa"):
        choose_kappa(KappaCurve(np.array([1.0]), np.array([np.nan])), np.zeros(3))


def test_tuning_with_a_dictionary_longer_than_data_T():
    """z_i + m_i > data.T (4 states, 14 terms): the tuner samples round 0's T_min samples."""
    from conftest import compose

    from ddism_lab.pipeline import run

    cfg = compose(
        [
            "experiment=smoke",
            "topology.n_subsystems=4",
            "topology.pattern=null",
            "parallel=sequential",
            "logger=none",
            "sim.enabled=false",
            "plant.f=['x2','x3','x4 + x1*x2','-x3 + x1**2 + x4**2']",
            "plant.B=[[0.0,0.0],[0.0,0.0],[1.0,0.0],[0.0,1.0]]",
            "plant.gamma=['0.5*sin(10*t)','0']",
            "plant.gamma_bound=0.5",
            "dictionary=polynomial",
            "dictionary.degree=2",
            "design.tune_kappa=true",
            "design.tune_samples=2",
        ]
    )
    res = run(cfg)
    m = res.metrics
    assert m["z"] == 14 and m["certified"]
    assert m["tuning"]["kappa_min"] > 0


def _strongly_coupled(*extra: str):
    """8 paper subsystems on a ring coupled 70x the paper's weight: Theorem 3 fails at kappa=1."""
    from conftest import compose

    from ddism_lab.pipeline import run

    cfg = compose(
        ["experiment=smoke", "parallel=sequential", "logger=none", "sim.enabled=false",
         "topology.weight=0.7", *extra]
    )
    return run(cfg)


def test_kappa_fallback_certifies_what_kappa_1_cannot():
    """Every subsystem certified, the small gain fails at kappa=1: the default predicts it from
    a few subsystems and designs once with tuned kappa_i (no useless re-collection rounds of
    exact data, no wasted design at kappa=1); design.kappa_fallback=false keeps kappa."""
    kept = _strongly_coupled("design.kappa_fallback=false")
    assert not kept.metrics["certified"] and kept.metrics["n_failed"] == 0
    assert len(kept.metrics["rounds"]) == 5  # the paper's rounds: more data cannot mend it
    res = _strongly_coupled()
    m = res.metrics
    assert m["certified"] and m["n_failed"] == 0
    fb = m["tuning"]["fallback"]
    assert fb["kappa"] == 1.0 and fb["certified"] and fb["predicted"]
    assert "small-gain condition would fail" in fb["reason"]
    assert any("designing with kappa_i tuned" in line for line in res.log)
    assert len(m["rounds"]) == 1  # one design, at the tuned kappa_i
    # the certificate is Theorem 3 with the tuned kappa_i, re-checked on the returned numbers
    assert np.all(res.certificate.Xi < 0)
    # the searched curve picks what the exhaustive one (design.tune_kappa) picks
    full = _strongly_coupled("design.tune_kappa=true")
    assert m["tuning"]["kappa_min"] == full.metrics["tuning"]["kappa_min"]
    assert len(m["tuning"]["curve"]["kappa"]) < len(full.metrics["tuning"]["curve"]["kappa"]) / 2


def test_kappa_fallback_after_a_design_the_probe_did_not_foresee(monkeypatch):
    """Where the prediction passes but the design fails Theorem 3, the network is designed
    again with tuned kappa_i (the first attempt's time counted)."""
    from ddism_lab import network_design

    real = network_design.probe_small_gain

    def optimistic(*a, **k):
        probe = real(*a, **k)
        probe.fails = False
        return probe

    monkeypatch.setattr(network_design, "probe_small_gain", optimistic)
    res = _strongly_coupled()
    m = res.metrics
    assert m["certified"] and not m["tuning"]["fallback"]["predicted"]
    assert "small-gain" in m["tuning"]["fallback"]["reason"]
    assert any("designing again with kappa_i tuned" in line for line in res.log)
    assert m["design_wall_s"] >= m["tuning"]["fallback"]["first_wall_s"]


def test_kappa_fallback_says_when_no_kappa_can_compose():
    """Coupled so strongly that no kappa_i on the grid composes the samples: the design is the
    configured kappa's, once, and metrics say why tuning could not help."""
    res = _strongly_coupled("topology.weight=20")
    m = res.metrics
    assert not m["certified"] and len(m["rounds"]) == 1
    fb = m["tuning"]["fallback"]
    assert fb["predicted"] and not fb["certified"]
    assert "no kappa on the grid composes" in fb["untunable"]
    assert sum("kappa_i cannot be tuned" in line for line in res.log) == 1
