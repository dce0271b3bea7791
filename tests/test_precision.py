"""Extended-precision data (data.precision) and the ISM precision screen (ism.region).

From the paper's x(0) in [-5e5, 5e5] the dictionary reaches x1**2 = 2.5e11, and the sliding
variable's mismatch C [(E_true - E) G + A (I - Delta G)] Z(x) multiplies the data's rounding.
These tests pin what the user relies on: the data equations hold to longdouble rounding, the
refined gains reach it, the data-based closed loop then matches the true one at 5e5, and the
designer-side prediction of that mismatch flags the subsystems whose data cannot deliver it.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose

from ddism_lab.config import ConfigError, validate_config
from ddism_lab.data import HAS_EXTENDED, CollectionSettings, DataError, collect_trajectories
from ddism_lab.design.algorithm import DesignSettings, design_dataset
from ddism_lab.design.ism import ISMSettings, ISMSettingsError, data_gains, region_samples
from ddism_lab.design.iss import ISSSettings, data_matrices, refine_gains, solve_iss_batch
from ddism_lab.design.status import Status
from ddism_lab.dictionary import Dictionary
from ddism_lab.pipeline import run
from ddism_lab.plant import Plant, paper_plant_spec

pytestmark = pytest.mark.skipif(not HAS_EXTENDED, reason="np.longdouble is float64 here")

PLANT = Plant(paper_plant_spec())
DICT = Dictionary.paper_extended()
PATTERN = np.array([[0.0, 1.0], [1.0, 0.0]])


def _data(precision: str, S: int = 60, seed: int = 0):
    D = np.tile(0.01 * PATTERN, (S, 1, 1))
    s = CollectionSettings(precision=precision)
    return collect_trajectories(PLANT, s, np.arange(S), D, np.full(S, 0.01), seed=seed)


def _true_AB():
    """The paper's plant over the 9-term dictionary (tests may look at the plant)."""
    A = np.zeros((2, DICT.n_features))
    A[0, 0] = A[0, 1] = 1.0
    for t in ("x1**2", "x1*x2", "log(1 + x2**2)", "cos(x1*x2)"):
        A[1, DICT.index(t)] = 1.0
    return A, np.array([[0.0], [1.0]])


def _mismatch(block, X):
    """|C (f + B K Z - F Z)| at states X (S, n), per subsystem, in float64 like the simulator."""
    Z = DICT.transform(X)
    true = PLANT.f(X) + np.einsum("smz,sz->sm", block.K, Z) @ PLANT.B.T
    d = np.einsum("smn,sn->sm", block.C, true - np.einsum("snz,sz->sn", block.F, Z))
    return np.linalg.norm(d, axis=1)


def test_extended_data_hold_the_data_equations_to_longdouble_rounding():
    ext, f64 = _data("extended"), _data("float64")
    assert ext.Xdot.dtype == np.longdouble and f64.Xdot.dtype == np.float64
    # the same trajectories: only the arithmetic of the derivative samples differs
    assert np.array_equal(ext.X, f64.X) and np.array_equal(ext.U, f64.U)
    assert np.allclose(np.asarray(ext.Xdot, float), f64.Xdot, rtol=1e-13, atol=1e-12)
    A, B = _true_AB()
    res = {}
    for name, ds in (("ext", ext), ("f64", f64)):
        Dx, Ex = data_matrices(DICT, ds.X, ds.Xdot, ds.DW(), keep_precision=True)
        ld = np.longdouble
        R = Ex.astype(ld) - (A.astype(ld) @ Dx.astype(ld) + B.astype(ld) @ ds.U.astype(ld))
        res[name] = float(np.abs(R).max() / np.abs(Ex).max())
    assert res["ext"] < 1e-18 < 1e-17 < res["f64"]


def test_auto_precision_follows_the_data_kind():
    assert CollectionSettings().extended  # exact, noise-free: the paper's case
    assert not CollectionSettings(noise_std=1e-6).extended
    assert not CollectionSettings(derivative="forward").extended
    assert not CollectionSettings(precision="float64").extended
    with pytest.raises(DataError, match="data.precision=extended applies to exact"):
        CollectionSettings(precision="extended", derivative="central")
    with pytest.raises(DataError, match="data.precision='quad'"):
        CollectionSettings(precision="quad")


def test_refinement_reaches_the_data_precision():
    ds = _data("extended")
    Dx, Ex = data_matrices(DICT, ds.X, ds.Xdot, ds.DW(), keep_precision=True)
    S = ds.n_subsystems
    iss = solve_iss_batch(
        Dx.astype(float), Ex.astype(float), ds.U, n=2, kappa=np.ones(S), mu=np.ones(S),
        D_norm=ds.D_norm, settings=ISSSettings(),
    )  # fmt: skip
    ok = iss.status == int(Status.CERTIFIED)
    assert ok.mean() > 0.9
    G0 = iss.G[ok].astype(np.longdouble)
    G1 = refine_gains(Dx[ok], Ex[ok], iss.G[ok], 2)
    assert G1.dtype == np.longdouble

    def thm1(G):  # |E G_2|: the cancellation error of K_i
        return np.abs(Ex[ok] @ G[:, :, 2:]).reshape(ok.sum(), -1).max(axis=1)

    assert np.median(thm1(G1)) < np.median(thm1(G0)) / 50
    # Delta G_1 = [I; 0] (eq. thm3 with G_1 = Y P) as well
    J1 = np.zeros((9, 2))
    J1[:2] = np.eye(2)
    r1 = np.abs(Dx[ok] @ G1[:, :, :2] - J1).max()
    assert r1 < 1e-12


def test_extended_design_matches_the_true_closed_loop_at_5e5():
    X = np.random.default_rng(3).uniform(-5e5, 5e5, (60, 2))
    out = {}
    for prec in ("extended", "float64"):
        ds = _data(prec)
        block = design_dataset(ds, DICT, np.ones(60), np.ones(60), DesignSettings())
        ok = block.verified
        assert ok.mean() > 0.9
        out[prec] = np.median(_mismatch(block, X)[ok])
    # Lemma 3's margin is eta = 0.1 for the paper's Theta = 20.1, Gamma = 20
    assert out["extended"] < 1e-3 and out["float64"] > 0.03
    assert out["float64"] > 100 * out["extended"]


def test_screen_predicts_the_mismatch_and_flags_what_it_cannot_hold():
    S = 120
    ds = _data("extended", S=S, seed=1)
    settings = DesignSettings(ism=ISMSettings(region=5e5))
    block = design_dataset(ds, DICT, np.ones(S), np.ones(S), settings)
    sc = block.scalars
    flagged = block.status == int(Status.PRECISION_LIMITED)
    assert 0 < flagged.sum() < S / 2
    assert all("ism.region=500000" in block.messages[i] for i in np.flatnonzero(flagged))
    assert not block.verified[flagged].any()
    assert np.all(sc["ism_margin"][block.verified] == pytest.approx(0.1, rel=1e-4))
    assert np.all(sc["mismatch_pred"][block.verified] <= sc["ism_margin"][block.verified] / 5)
    # the prediction is a root-sum-square estimate: the true mismatch over the box stays below
    # region_safety times it, and is below eta wherever the screen passed
    grid = region_samples(2, 5e5)
    true = np.stack([_mismatch(block, np.broadcast_to(x, (S, 2))) for x in grid]).max(axis=0)
    designed = np.isfinite(block.K).all(axis=(1, 2))
    has = np.isfinite(sc["mismatch_pred"]) & designed
    assert np.all(true[has] <= 5 * sc["mismatch_pred"][has])
    assert np.all(true[block.verified] < sc["ism_margin"][block.verified])
    # the screen predicted from the data alone (ism.prescreen, before the SDP) rejects the
    # same subsystems as the screen with the returned numbers, and solves no SDP for them
    pre = np.array(["already from the data" in m for m in block.messages])
    assert pre.any() and not designed[pre].any() and not np.isnan(block.P[~pre & flagged]).any()
    late = ISMSettings(region=5e5, prescreen=False)
    full = design_dataset(ds, DICT, np.ones(S), np.ones(S), DesignSettings(ism=late))
    late_flagged = full.status == int(Status.PRECISION_LIMITED)
    assert np.all(flagged[late_flagged]) and not full.verified[flagged].any()
    keep = block.verified
    assert np.array_equal(full.verified, keep)
    assert np.array_equal(full.K[keep], block.K[keep]) and np.array_equal(
        full.P[keep], block.P[keep]
    )
    # without extended precision the same screen rejects most subsystems
    f64 = design_dataset(_data("float64", S=S, seed=1), DICT, np.ones(S), np.ones(S), settings)
    assert (f64.status == int(Status.PRECISION_LIMITED)).sum() > 2 * flagged.sum()


@pytest.mark.parametrize("T", [10, 20])
def test_data_gains_are_the_data_only_part_of_G(T):
    """data_gains: Delta G_1 = [I; 0], Delta G_2 = [0; I], E G_2 = 0 (eqs. thm1-thm3), no SDP."""
    S = 40
    D = np.tile(0.01 * PATTERN, (S, 1, 1))
    ds = collect_trajectories(
        PLANT, CollectionSettings(T=T), np.arange(S), D, np.full(S, 0.01), seed=2
    )
    Dx, Ex = data_matrices(DICT, ds.X, ds.Xdot, ds.DW())
    G = data_gains(Dx, Ex, 2)
    assert G.shape == (S, T, 9)
    rel = np.abs(Dx @ G - np.eye(9)).max(axis=(1, 2))
    assert np.median(rel) < 1e-8
    g2 = np.abs(Ex @ G[:, :, 2:]).max(axis=(1, 2)) / np.abs(Ex).max(axis=(1, 2))
    assert np.median(g2 / np.abs(G[:, :, 2:]).max(axis=(1, 2))) < 1e-8
    # the minimum-norm G_2, as the SDP path's least squares (solve_g2) gives it
    from ddism_lab.design.iss import solve_g2

    ref, _ = solve_g2(Dx, Ex, 2)
    close = np.abs(G[:, :, 2:] - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
    assert np.median(close) < 1e-6


def test_algorithm1_collects_again_until_the_region_is_held():
    cfg = compose(
        [
            "experiment=paper_ring",
            "topology.n_subsystems=200",
            "parallel.n_jobs=1",
            "parallel.progress=false",
            "sim=none",
            "logger=none",
        ]
    )
    res = run(cfg)
    assert res.certificate.certified and res.block.verified.all()
    assert len(res.rounds) >= 2 and res.rounds[0].n_ok < 200  # the screen sent some back
    sc = res.block.scalars
    assert np.all(sc["mismatch_pred"] <= sc["ism_margin"] / 5)
    assert res.block.T.max() > 10  # precision-limited data are collected again for longer


def test_auto_precision_without_longdouble_drops_the_screen(monkeypatch, caplog):
    """Portability: where np.longdouble is float64, auto does not reject subsystems forever."""
    import ddism_lab.data as data_mod

    cfg = compose(["experiment=paper_ring"])
    assert validate_config(cfg).design.ism.region == 5e5
    monkeypatch.setattr(data_mod, "HAS_EXTENDED", False)
    with caplog.at_level("WARNING"):
        s = validate_config(cfg)
    assert s.design.ism.region == 0.0 and "np.longdouble is float64" in caplog.text
    explicit = validate_config(compose(["experiment=paper_ring", "data.precision=float64"]))
    assert explicit.design.ism.region == 5e5  # an explicit choice is kept


@pytest.mark.parametrize(
    ("override", "needle"),
    [
        ("ism.region=-1", "ism.region"),
        ("ism.region_safety=0.5", "ism.region_safety"),
        ("data.precision=quad", "data.precision"),
        ("data.precision=extended data.derivative=forward", "data.precision=extended"),
    ],
)
def test_bad_precision_settings_name_the_key(override, needle):
    with pytest.raises((ConfigError, ISMSettingsError), match=needle):
        validate_config(compose(["experiment=smoke", *override.split()]))
