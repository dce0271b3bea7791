"""Two-trajectory data collection: shapes, reproducibility, estimators, noise, bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from ddism_lab.data import (
    CollectionSettings,
    DataError,
    collect_trajectories,
    estimate_derivative,
    subsystem_rng,
    subsystem_rngs,
)
from ddism_lab.plant import Plant, paper_plant_spec

PATTERN = np.array([[0.0, 1.0], [1.0, 0.0]])


def _collect(S=4, idx=None, **kw):
    plant = Plant(paper_plant_spec())
    idx = np.arange(S) if idx is None else np.asarray(idx)
    D = np.tile(0.01 * PATTERN, (idx.size, 1, 1))
    return collect_trajectories(
        plant, CollectionSettings(**kw), idx, D, np.full(idx.size, 0.01), seed=5
    )


def test_shapes_same_x0_and_zero_input():
    ds = _collect(T=12)
    assert ds.X.shape == (4, 2, 12) and ds.U.shape == (4, 1, 12) and ds.W.shape == (4, 2, 12)
    np.testing.assert_array_equal(ds.X[:, :, 0], ds.Xbar[:, :, 0])  # same initial state
    assert np.abs(ds.U).max() <= 100.0 and np.abs(ds.U).max() > 10.0


def test_exact_derivatives_are_the_true_vector_field():
    ds = _collect()
    plant = Plant(paper_plant_spec())
    x = ds.X[1, :, 3]
    expect = plant.f(x) + plant.B @ ds.U[1, :, 3] + ds.D[1] @ ds.W[1, :, 3]
    np.testing.assert_allclose(ds.Xdot[1, :, 3], expect)


def test_per_subsystem_data_do_not_depend_on_the_shard():
    a = _collect(idx=[3, 7, 9])
    b = _collect(idx=[7])
    np.testing.assert_array_equal(a.X[1], b.X[0])
    np.testing.assert_array_equal(a.U[1], b.U[0])
    assert subsystem_rng(1, 2, 0).uniform() != subsystem_rng(1, 2, 1).uniform()


@pytest.mark.parametrize("seed", [0, 5, 2**32 - 1, 2**32 + 7, 2**70 + 3])
@pytest.mark.parametrize("round_", [0, 3, 2**33])
@pytest.mark.parametrize(
    "idx", [[0, 1, 2, 17, 4094, 123456, 2**32 - 1], [5, 2**32, 2**40]], ids=["hashed", "big"]
)
def test_reseeded_generators_are_numpys_per_subsystem_streams(seed, round_, idx):
    """subsystem_rngs (the collection's vectorised seeding) draws what subsystem_rng draws."""
    idx = np.array(idx)
    for i, g in zip(idx, subsystem_rngs(seed, idx, round_), strict=True):
        r = subsystem_rng(seed, int(i), round_)
        np.testing.assert_array_equal(g.uniform(-3, 3, size=4), r.uniform(-3, 3, size=4))
        np.testing.assert_array_equal(g.standard_normal(5), r.standard_normal(5))
        assert g.integers(0, 2**40) == r.integers(0, 2**40)
        assert g.random(dtype=np.float32) == r.random(dtype=np.float32)


@pytest.mark.parametrize("noise_std", [0.0, 1e-3])
def test_batched_draws_are_the_per_subsystem_uniform_draws(noise_std):
    """The collection's one draw per experiment gives x0, U, W, bar W of the paper's order."""
    plant = Plant(paper_plant_spec())
    idx = np.array([4, 9, 2, 31])
    D = np.zeros((4, 2, 6))
    D[0, :, :2], D[1, :, :6], D[3, :, 2:4] = PATTERN, 0.5, PATTERN  # widths 2, 6, 0, 4
    s = CollectionSettings(T=7, amplitude=3.5, x0_amplitude=0.25, noise_std=noise_std)
    ds = collect_trajectories(plant, s, idx, D, np.ones(4), seed=11, round_=2)
    for r, (i, pr) in enumerate(zip(idx, [2, 6, 0, 4], strict=True)):
        rng = subsystem_rng(11, int(i), 2)
        x0 = rng.uniform(-0.25, 0.25, size=2)
        np.testing.assert_array_equal(ds.U[r], rng.uniform(-3.5, 3.5, size=(1, 7)))
        W = np.zeros((6, 7))
        Wbar = np.zeros((6, 7))
        if pr:
            W[:pr] = rng.uniform(-1.0, 1.0, size=(pr, 7))
            Wbar[:pr] = rng.uniform(-1.0, 1.0, size=(pr, 7))
        np.testing.assert_array_equal(ds.W[r], W)
        np.testing.assert_array_equal(ds.Wbar[r], Wbar)
        if noise_std == 0:
            np.testing.assert_array_equal(ds.X[r, :, 0], x0)
            np.testing.assert_array_equal(ds.Xbar[r, :, 0], x0)


@pytest.mark.parametrize("dtype", [np.float64, np.longdouble])
def test_collection_drift_is_the_plants_f(dtype):
    """data._drift (the collection's compiled f) gives plant.f's numbers, bit for bit."""
    from ddism_lab.data import _drift
    from ddism_lab.plant import PlantSpec

    spec = PlantSpec(
        f=(
            "2",
            "sat(x1) - x3**3/7 + heaviside(x2)*clip(x1, -1, 2) + atan2(x1, x2) - exp(-x3) + pi",
            "-x1 + sqrt(abs(x2)) + max(x1, x3) + log(1 + x2**2) + cos(x1*x2)",
        ),
        B=((0.0,), (1.0,), (0.0,)),
        gamma=("0",),
        gamma_bound=0.0,
        name="drift_check",
    )
    rng = np.random.default_rng(3)
    for plant in (Plant(spec), Plant(paper_plant_spec())):
        n = plant.n_states
        for shape in [(n,), (40, n), (3, 5, n)]:
            X = rng.uniform(-5, 5, shape).astype(dtype)
            a, b = plant.f(X), _drift(plant, X)
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("estimator", ["forward", "central", "savgol"])
def test_derivative_estimators_track_the_exact_samples(estimator):
    est = _collect(
        T=20, excitation="multisine", amplitude=1.0, x0_amplitude=1.0, derivative=estimator
    )
    plant = Plant(paper_plant_spec())
    X = np.moveaxis(est.X, 1, 2)
    exact = plant.f(X) + np.moveaxis(est.U, 1, 2) @ plant.B.T + np.moveaxis(est.DW(), 1, 2)
    rel = np.abs(np.moveaxis(est.Xdot, 1, 2) - exact).max() / np.abs(exact).max()
    # forward differences match the held input over each interval: O(tau) error; the others
    # straddle the input's switches
    assert rel < (0.05 if estimator == "forward" else 0.5)


def test_savgol_recovers_a_smooth_derivative():
    s = CollectionSettings(derivative="savgol", tau=0.01)
    t = np.arange(50) * 0.01
    X = np.sin(3 * t)[None, None, :]
    d = estimate_derivative(X, s)[0, 0, 5:-5]
    np.testing.assert_allclose(d, 3 * np.cos(3 * t[5:-5]), atol=1e-4)


def test_noise_is_added_and_noise_free_data_are_unchanged():
    clean = _collect()
    noisy = _collect(noise_std=1e-3)
    diff = noisy.X - clean.X
    assert 2e-4 < diff.std() < 5e-3
    np.testing.assert_array_equal(noisy.U, clean.U)


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"T": 1}, "data.T"),
        ({"tau": 0}, "data.tau"),
        ({"excitation": "chirp"}, "data.excitation"),
        ({"derivative": "spline"}, "data.derivative"),
        ({"noise_std": -1}, "data.noise_std"),
        ({"savgol_window": 4}, "data.savgol_window"),
    ],
)
def test_bad_settings(kw, key):
    with pytest.raises(DataError, match=key):
        CollectionSettings(**kw)


@pytest.mark.parametrize("estimator", ["savgol", "forward", "central", "tv"])
def test_blown_up_states_give_nan_derivatives_and_data_invalid(estimator):
    """A PRBS held 5 samples at amplitude 100 drives some paper subsystems to overflow: those
    subsystems get NaN derivatives (and the design's data check ``data_invalid``) instead of the
    estimator raising and the whole shard being lost; the others are estimated as usual."""
    from ddism_lab.design.iss import ISSSettings, check_data_batch, data_matrices
    from ddism_lab.design.status import Status
    from ddism_lab.dictionary import Dictionary

    kw = dict(T=60, excitation="prbs", prbs_hold=5, amplitude=100.0, derivative=estimator)
    with np.errstate(all="ignore"):
        ds = _collect(S=8, **kw)
    bad = ~np.isfinite(ds.X).reshape(8, -1).all(axis=1)
    assert 0 < bad.sum() < 8  # the setting blows some subsystems up, not all
    dots = np.isfinite(ds.Xdot).reshape(8, -1).all(axis=1)
    assert not dots[bad].any()  # blown up: non-finite derivatives
    assert dots[~bad].all()  # the others untouched by their neighbours' overflow
    # a healthy subsystem's estimate does not depend on sharing a shard with blown-up ones
    good = int(np.flatnonzero(~bad)[0])
    with np.errstate(all="ignore"):
        alone = _collect(idx=[good], **kw)
    np.testing.assert_array_equal(alone.Xdot[0], ds.Xdot[good])
    # the design's data check turns them into a status, not a crash
    dic = Dictionary.paper_extended()
    with np.errstate(all="ignore"):
        Delta, E = data_matrices(dic, ds.X, ds.Xdot, ds.DW())
        Deltabar, Ebar = data_matrices(dic, ds.Xbar, ds.Xdotbar, ds.DWbar())
        status, msgs, _ = check_data_batch(Delta, Deltabar, ds.U, E, Ebar, ISSSettings())
    assert (status[bad] == int(Status.DATA_INVALID)).all()
    assert all("NaN or inf" in msgs[r] for r in np.flatnonzero(bad))
    assert not (status[~bad] == int(Status.DATA_INVALID)).any()
