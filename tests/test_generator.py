"""Random plants written as config strings, through the CLI's path with the defaults (issue 11).

Every plant of :mod:`ddism_lab.generator` (n = 2-5, m = 1..n, open-loop unstable ones,
extraneous polynomial / trigonometric / log dictionary terms, full and under-actuated B, with
and without perturbation) is composed from Hydra overrides exactly as ``ddism-lab`` would and
run by ``pipeline.run``: certified, cancelling the true nonlinearity (checked here against the
plant, outside the designer), with gains the simulation step can take, and simulated without
divergence and inside the sliding band.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose

from ddism_lab.design.iss import in_region
from ddism_lab.design.status import Status
from ddism_lab.generator import random_plant, random_plants, term_pool
from ddism_lab.pipeline import run

N_PLANTS = 30
#: the run's step (conf/sim/default.yaml) and the default design.step_fraction
DT, NU = 1e-4, 0.2

SIM = (
    "sim.scenarios=[{name: iss_only, controller: iss_only, x0_box: 1.0, horizon: 0.02},"
    "{name: ism, controller: ism, x0_box: 1.0, horizon: 0.02}]"
)


def _run(g, *extra):
    cfg = compose(
        [
            "experiment=smoke",
            "topology.n_subsystems=3",
            "topology.pattern=null",
            "parallel=sequential",
            "logger=none",
            "sim.engine=numpy",
            "sim.n_jobs=1",
            "sim.figures=false",
            SIM,
            *g.overrides(),
            *extra,
        ]
    )
    return run(cfg)


def test_generator_is_deterministic_and_varied():
    plants = random_plants(60)
    assert random_plant(5).plant == plants[5].plant
    ns = {p.n for p in plants}
    assert ns == {2, 3, 4, 5}
    assert any(p.open_loop_unstable for p in plants) and any(
        not p.open_loop_unstable for p in plants
    )
    assert any(p.fully_actuated for p in plants) and any(p.m < p.n for p in plants)
    assert any(p.plant["gamma_bound"] == 0 for p in plants)
    for p in plants:
        terms = p.dictionary["terms"]
        assert len(set(terms)) == len(terms) and set(p.true_terms) <= set(terms)
        assert len(terms) > len(p.true_terms)  # extraneous terms present
        assert np.linalg.matrix_rank(p.B) == p.m
        # (A, B) controllable
        ctrb = np.hstack([np.linalg.matrix_power(p.A, k) @ p.B for k in range(p.n)])
        assert np.linalg.matrix_rank(ctrb) == p.n
    fams = {
        f
        for p in plants
        for t in p.dictionary["terms"]
        for f, ts in term_pool(p.n).items()
        if t in ts
    }
    assert fams == {"polynomial", "trigonometric", "log", "product"}


@pytest.mark.parametrize("block", range(3))
def test_random_plants_certified_usable_and_simulated(block):
    """Ten plants per block, 30 in all, with the defaults."""
    for seed in range(block * N_PLANTS // 3, (block + 1) * N_PLANTS // 3):
        g = random_plant(seed)
        res = _run(g)
        b, m = res.block, res.metrics
        where = f"plant seed={seed} (n={g.n}, m={g.m})"
        assert res.certificate.certified, (where, m["failures"], b.messages)
        assert b.ok.all(), where
        n = g.n
        # exact cancellation of the true nonlinearity, from the plant: B (K_nl + H) = 0
        K_nl = b.K[:, :, n:]
        err = np.abs(np.einsum("ij,sjk->sik", g.B, K_nl - g.true_K())).max()
        assert err <= 1e-6, (where, err)
        # usable gains: the TRUE closed loop A + B K_1 inside the designer's LMI region
        for K1 in b.K[:, :, :n]:
            lam = np.linalg.eigvals(g.A + g.B @ K1)
            assert in_region(lam, NU / DT).all(), (where, lam)
            assert np.abs(1 + DT * lam).max() < 1, where
        assert np.all(b.scalars["euler_margin"] >= 0), where
        assert np.all(b.scalars["fastest_mode"] <= NU / DT * 1.001), where
        for name, sc in m["sim"]["scenarios"].items():
            assert sc["status"] == "ok" and not sc["diverged"], (where, name, sc["message"])
            assert np.isfinite(sc["final_norm_inf"]), (where, name)
        ism = m["sim"]["scenarios"]["ism"]
        # inside the band (to the rounding of sigma itself: 1e-9 relative)
        band = ism["sigma_band"] * (1 + 1e-9) + 1e-15
        assert ism["max_abs_sigma_after_first_step"] <= band, (where, ism)


def test_no_perturbation_runs_iss_and_ism():
    """gamma_bound = 0 is a valid plant: Theta_i > 0 only, both scenarios run."""
    g = next(p for p in random_plants(40) if p.plant["gamma_bound"] == 0)
    res = _run(g)
    assert res.certificate.certified
    theta = res.block.scalars["Theta"]
    assert np.all(theta > 0) and np.all(res.block.scalars["theta_bound"] == 0)
    assert set(res.metrics["sim"]["scenarios"]) == {"iss_only", "ism"}
    assert all(sc["status"] == "ok" for sc in res.metrics["sim"]["scenarios"].values())


def test_gain_excessive_is_a_status_of_its_own():
    """A step too coarse for any certificate: gain_excessive, reported, never a crash."""
    g = random_plant(0)  # fully actuated, open-loop unstable
    res = _run(g, "design.step=10.0", "design.max_rounds=2", "sim.enabled=false")
    assert not res.certificate.certified
    st = set(res.block.status)
    # where the paper's SDP itself stalled first, the row keeps sdp_failed (the region's
    # outcome appended to its message)
    assert int(Status.GAIN_EXCESSIVE) in st and st <= {
        int(Status.GAIN_EXCESSIVE),
        int(Status.SDP_FAILED),
    }
    assert all("design.step_fraction" in msg or "LMI region" in msg for msg in res.block.messages)
    for r in res.metrics["rounds"]:
        assert sum(r["failures"].values()) == 3 and "gain_excessive" in r["failures"]
