"""Total-variation regularised differentiation (Remark 2, ``data.derivative=tv``)."""

from __future__ import annotations

import numpy as np
import pytest

from ddism_lab.data import CollectionSettings, DataError, collect_trajectories
from ddism_lab.derivatives import estimate_noise, tv_denoise, tv_derivative

TAU = 0.01


def _signal(K: int = 101, smooth: float = 0.0):
    """A signal with a known derivative: kinks (TV's prior) plus an optional smooth part."""
    t = np.arange(K) * TAU
    x = np.abs(t - 0.3) + smooth * np.sin(2 * np.pi * t) - 2 * np.maximum(t - 0.7, 0)
    # the exact average derivative over each sampling interval (what a forward difference targets)
    v = np.diff(x) / TAU
    return t, x, v


def test_noise_free_gives_forward_differences():
    _, x, v = _signal()
    d = tv_derivative(x[None], TAU, noise=0.0)
    np.testing.assert_allclose(d[0, :-1], v, atol=1e-12)
    assert np.isnan(d[0, -1])
    d = tv_derivative(x[None], TAU, weight=0.0)
    np.testing.assert_allclose(d[0, :-1], v, atol=1e-12)


@pytest.mark.parametrize(
    ("smooth", "sigma", "factor"),
    [(0.0, 3e-4, 0.35), (0.0, 1e-3, 0.35), (0.0, 3e-3, 0.35), (0.5, 1e-3, 0.95), (0.5, 3e-3, 0.6)],
)
def test_tv_beats_forward_differences_at_moderate_noise(smooth, sigma, factor):
    """Piecewise-constant derivative (TV's prior): several times better; with a smooth part
    TV staircases it, so the gain appears only once the noise dominates that bias."""
    _, x, v = _signal(smooth=smooth)
    rng = np.random.default_rng(42)
    Y = x[None, :] + sigma * rng.standard_normal((20, x.size))  # 20 noisy records
    rms = lambda d: float(np.sqrt(np.mean((d[:, :-1] - v) ** 2)))  # noqa: E731
    fw = np.full_like(Y, np.nan)
    fw[:, :-1] = np.diff(Y, axis=1) / TAU
    e_fw = rms(fw)
    e_known = rms(tv_derivative(Y, TAU, noise=sigma))
    assert e_known < factor * e_fw, (e_known, e_fw)
    if smooth == 0.0:
        e_est = rms(tv_derivative(Y, TAU))  # noise level estimated from the samples
        assert e_est < factor * e_fw, (e_est, e_fw)


def test_discrepancy_principle_holds_the_residual_at_the_noise_level():
    _, x, _ = _signal()
    rng = np.random.default_rng(0)
    sigma = 1e-3
    Y = x[None, :] + sigma * rng.standard_normal((5, x.size))
    Xh = tv_denoise(Y, TAU, noise=sigma)
    res = np.linalg.norm(Xh - Y, axis=1)
    np.testing.assert_allclose(res, np.sqrt(x.size) * sigma, rtol=1e-4)


def test_estimate_noise_on_a_kinked_signal():
    _, x, _ = _signal(2001)
    rng = np.random.default_rng(3)
    for sigma in (1e-3, 1e-2):
        s = estimate_noise(x[None, :] + sigma * rng.standard_normal((1, x.size)))
        assert abs(s[0] / sigma - 1) < 0.1
    # pooled over an axis: one estimate broadcast along it
    Y = rng.standard_normal((3, 2, 500)) * np.array([1.0, 2.0, 3.0])[:, None, None]
    s = estimate_noise(Y, pool_axis=1)
    assert s.shape == (3, 2) and np.all(s[:, 0] == s[:, 1])
    np.testing.assert_allclose(s[:, 0], [1, 2, 3], rtol=0.15)


def test_weight_form_large_weight_gives_a_line():
    _, x, _ = _signal()
    d = tv_derivative(x[None], TAU, weight=1e6)
    np.testing.assert_allclose(d[0, :-1], np.full(x.size - 1, d[0, 0]), atol=1e-5)
    with pytest.raises(ValueError, match="tv_weight"):
        tv_denoise(x[None], TAU, weight=-1.0)


def test_nonfinite_series_stay_nan_and_the_rest_is_estimated():
    _, x, v = _signal()
    Y = np.vstack([x, x + 1e-3, x])
    Y[1, 50] = np.nan
    d = tv_derivative(Y, TAU, noise=1e-4)
    assert np.isnan(d[1]).all()
    assert np.isfinite(d[[0, 2], :-1]).all()
    np.testing.assert_allclose(d[0], d[2])


def test_settings_accept_tv_and_reject_bad_weights():
    s = CollectionSettings(derivative="tv", tv_weight=0.5, tv_noise=1e-3)
    assert s.margins == (0, 1) and not s.extended
    with pytest.raises(DataError, match="data.tv_weight"):
        CollectionSettings(derivative="tv", tv_weight=-1.0)
    with pytest.raises(DataError, match="data.tv_noise"):
        CollectionSettings(derivative="tv", tv_noise=float("nan"))


def test_config_accepts_data_derivative_tv():
    from ddism_lab.config import ConfigError, compose, validate_config

    base = ["experiment=smoke", "data.derivative=tv", "data.noise_std=1e-4"]
    s = validate_config(compose([*base, "data.tv_noise=1e-4"]))
    assert s.data.derivative == "tv" and s.data.tv_noise == 1e-4 and s.data.tv_weight is None
    with pytest.raises(ConfigError, match="data.tv_weight"):
        validate_config(compose([*base, "data.tv_weight=-2"]))


def test_collection_with_tv_is_close_to_exact_derivatives():
    """A plant written as a config string (a damped oscillator), held PRBS excitation."""
    from ddism_lab.plant import Plant, PlantSpec

    spec = PlantSpec.from_config(
        {"f": ["x2", "-4*x1 - 0.5*x2 + 0.1*x1**3"], "B": [[0.0], [1.0]], "gamma": ["0"],
         "gamma_bound": 0.0}
    )  # fmt: skip
    plant = Plant(spec)
    kw = dict(T=60, tau=1e-3, excitation="prbs", prbs_hold=6, amplitude=10.0, x0_amplitude=1.0,
              internal_input="zero", noise_std=1e-4, precision="float64")  # fmt: skip
    D = np.zeros((4, 2, 1))
    exact = collect_trajectories(plant, CollectionSettings(derivative="exact", **{
        **kw, "noise_std": 0.0}), np.arange(4), D, np.zeros(4), seed=1)  # fmt: skip
    err = {}
    for est in ("forward", "tv"):
        ds = collect_trajectories(
            plant, CollectionSettings(derivative=est, **kw), np.arange(4), D, np.zeros(4), seed=1
        )
        err[est] = float(np.sqrt(np.mean((ds.Xdot - exact.Xdot) ** 2)))
    assert err["tv"] < 0.7 * err["forward"], err


def test_each_series_is_independent_of_its_batch():
    """Same numbers whatever the shard: a series alone and among others, bitwise."""
    _, x, _ = _signal()
    rng = np.random.default_rng(7)
    Y = x[None, :] + 1e-3 * rng.standard_normal((6, x.size))
    both = tv_derivative(Y, TAU)
    alone = np.vstack([tv_derivative(Y[k : k + 1], TAU) for k in range(6)])
    assert np.array_equal(both, alone, equal_nan=True)
    w = tv_derivative(Y, TAU, weight=1e-3)
    assert np.array_equal(w[2:3], tv_derivative(Y[2:3], TAU, weight=1e-3), equal_nan=True)


def test_pipeline_with_tv_derivatives():
    """Through a run: tv with a zero noise level is exactly forward differences; with the noise
    level estimated the run completes and every subsystem has a status."""
    from ddism_lab.config import compose
    from ddism_lab.pipeline import run

    base = ["experiment=smoke", "sim.enabled=false", "design.residual_tol=1.0", "ism.region=0"]
    fw = run(compose([*base, "data.derivative=forward"]))
    tv0 = run(compose([*base, "data.derivative=tv", "data.tv_noise=0"]))
    np.testing.assert_array_equal(fw.block.K, tv0.block.K)
    np.testing.assert_array_equal(fw.block.status, tv0.block.status)
    est = run(compose([*base, "data.derivative=tv", "data.noise_std=1e-4"]))
    assert len(est.block.status) == 8 and est.metrics["N"] == 8
