"""Closed-loop simulation of the designed networks (Section V): what a user relies on.

The five paper networks are designed once per session (about 5-15 s each). Long runs are
marked ``slow`` but run by default.
"""

from __future__ import annotations

import copy
import functools
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.dictionary import Dictionary
from ddism_lab.network import Network
from ddism_lab.plant import PlantSpec
from ddism_lab.recorders.base import SimChunk
from ddism_lab.simulate import (
    SimConfigError,
    SimSettings,
    SimulationError,
    _generate_module_source,
    _KernelSpec,
    _load_kernel_module,
    _stream_key,
    _uniform_np,
    clf_floor,
    draw_initial_states,
    ism_margin,
    sigma_band,
    simulate,
    simulate_from_config,
    transient_mismatch,
)
from ddism_lab.topology import fully_connected, ring

CONF = "/work/main/conf"
PAPER = ("fully_connected", "ring", "binary_tree", "star", "line")


@functools.cache
def _design(experiment: str, *extra: str):
    from hydra import compose, initialize_config_dir

    from ddism_lab.pipeline import run

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                f"experiment={experiment}",
                "parallel.n_jobs=2",
                "parallel.progress=false",
                "sim=none",
                *extra,
            ],
        )
    res = run(cfg)
    assert res.certificate.certified, res.certificate.message
    return res


@pytest.fixture(scope="session")
def design():
    """``design("ring")`` -> RunResult of ``experiment=paper_ring`` (designed once)."""
    return lambda name, *extra: _design(f"paper_{name}", *extra)


def _collect(chunks: list[SimChunk]) -> dict[str, np.ndarray]:
    out = {k: np.concatenate([getattr(c, k) for c in chunks]) for k in ("t", "step", "x")}
    out["sigma"] = np.concatenate([c.sigma for c in chunks])
    out["u"] = np.concatenate([c.u for c in chunks])
    for name in chunks[0].aggregates:
        out[name] = np.concatenate([c.aggregates[name] for c in chunks])
    return out


# ------------------------------------------------------------------ settings and errors
@pytest.mark.parametrize(
    ("cfg", "needle"),
    [
        ({"dt": -1e-4}, "sim.dt must be > 0"),
        ({"dt": "fast"}, "sim.dt must be a number"),
        ({"dt": 1e-4, "control_period": 1.5e-4}, "sim.control_period=0.00015 must be an integer"),
        ({"dt": 1e-4, "control_period": 5e-5}, "sim.control_period=5e-05 must be >= sim.dt"),
        ({"integrator": "rk45"}, "sim.integrator='rk45'; choose one of euler, rk4"),
        ({"engine": "jax"}, "sim.engine='jax'"),
        ({"decimate": 0}, "sim.decimate must be >= 1"),
        ({"x0_box": [1.0, -1.0]}, "sim.x0_box must be [lo, hi] with lo < hi"),
        ({"x0_box": "big"}, "sim.x0_box must be a half-width"),
        ({"representatives": []}, "sim.representatives must be a count"),
        ({"perturbation": {"kind": "chirp"}}, "sim.perturbation.kind='chirp'"),
        ({"perturbation": {"hold": 0}}, "sim.perturbation.hold must be > 0"),
        ({"perturbation": {"amplitude": -1}}, "sim.perturbation.amplitude must be >= 0"),
        ({"perturbation": {"frequncy": 3}}, "sim.perturbation.frequncy is not a simulation"),
        ({"horizn": 3}, "sim.horizn is not a simulation setting"),
        ({"n_jobs": 0}, "sim.n_jobs must be a positive integer or -1"),
        ({"scenarios": []}, "sim.scenarios is empty"),
        ({"scenarios": [{"name": "a", "controller": "smc"}]}, "sim.scenarios[0].controller='smc'"),
        ({"scenarios": [{"name": "a", "controller": "ism", "horizon": 0}]}, "[0].horizon must be"),
        (
            {"scenarios": [{"name": "a", "controller": "ism"}, {"name": "a", "controller": "ism"}]},
            "sim.scenarios[1].name='a' is used twice",
        ),
        ({"enabled": "yes"}, "sim.enabled must be true or false"),
    ],
)
def test_bad_sim_config_names_the_key(cfg, needle):
    with pytest.raises(SimConfigError) as err:
        SimSettings.from_config(cfg)
    assert needle in str(err.value)


def test_bad_simulate_arguments_name_the_key(design):
    res = design("ring")
    net, block = res.network, res.block
    with pytest.raises(SimConfigError, match="sim.perturbation.amplitude=30 exceeds"):
        simulate(net, block, x0=1.0, horizon=0.01, perturbation={"kind": "sine", "amplitude": 30})
    with pytest.warns(UserWarning, match="exceeds the design bound"):
        simulate(
            net,
            block,
            x0=1.0,
            horizon=1e-3,
            perturbation={"kind": "sine", "amplitude": 30, "allow_exceed": True},
        )
    with pytest.raises(SimConfigError, match="sim.perturbation.hold=0.00015 must be an integer"):
        simulate(net, block, x0=1.0, horizon=0.01, perturbation={"kind": "random", "hold": 1.5e-4})
    with pytest.raises(SimConfigError, match="sim.representatives contains 5000"):
        simulate(net, block, x0=1.0, horizon=0.01, representatives=[1, 5000])
    with pytest.raises(SimConfigError, match=r"x0 has shape \(3, 2\)"):
        simulate(net, block, x0=np.zeros((3, 2)), horizon=0.01)
    with pytest.raises(SimConfigError, match="controller is required"):
        simulate(net, block, scenario="custom", x0=1.0, horizon=0.01)
    broken = copy.deepcopy(block)
    broken.K[7] = np.nan
    with pytest.raises(SimulationError, match="1 of 2000 subsystem"):
        simulate(net, broken, x0=1.0, horizon=0.01)


def test_network_dependent_checks_fail_before_the_design():
    s = SimSettings.from_config(
        {"scenarios": [{"name": "a", "controller": "ism", "perturbation": {"kind": "random"}}],
         "representatives": [0, 12], "dt": 3e-3}
    )  # fmt: skip
    with pytest.raises(SimConfigError, match=r"sim.scenarios\[0\].perturbation.hold=0.01 must"):
        s.check(n_subsystems=20, gamma_bound=20.0)
    s = SimSettings.from_config({"representatives": [0, 12]})
    with pytest.raises(SimConfigError, match="sim.representatives contains 12 but the network"):
        s.check(n_subsystems=10, gamma_bound=20.0)
    s.check(n_subsystems=13, gamma_bound=20.0)


def test_conf_groups_compose_and_validate():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        default = SimSettings.from_config(compose("config").sim)
        paper = SimSettings.from_config(compose("config", overrides=["sim=paper"]).sim)
        none = SimSettings.from_config(compose("config", overrides=["sim=none"]).sim)
        off = SimSettings.from_config(compose("config", overrides=["sim.enabled=false"]).sim)
    assert default.enabled and not none.enabled and not off.enabled
    assert [(s.controller, s.x0_box) for s in default.scenarios] == [
        ("iss_only", (-1.0, 1.0)),
        ("ism", (-5000.0, 5000.0)),
    ]
    assert {s.x0_box[1] for s in paper.scenarios} == {1.0, 5000.0, 5e5}


# ------------------------------------------------------------------ reproducibility
def test_counter_based_streams_match_the_kernel_and_ignore_chunking():
    spec = _KernelSpec.build(
        PlantSpec(("x2", "-x1"), ((0.0,), (1.0,)), ("0",), 1.0), Dictionary(2, []), np.eye(2)
    )
    kernel = _load_kernel_module(spec)
    key = _stream_key(3, "random", 1)
    ref = _uniform_np(key, np.arange(50), 1, 7)
    assert np.array_equal(ref, [kernel._uniform(key, i, 1, 7) for i in range(50)])
    assert 0.0 <= ref.min() and ref.max() < 1.0
    big = draw_initial_states(1000, 2, 5e5, seed=4)
    assert np.array_equal(big[:10], draw_initial_states(10, 2, 5e5, seed=4))
    assert not np.array_equal(big, draw_initial_states(1000, 2, 5e5, seed=4, draw=1))
    assert np.abs(big).max() <= 5e5 and abs(big.mean()) < 2e4


def test_inline_trig_of_the_kernel_is_within_an_ulp_of_libm():
    """The generated kernels evaluate sin/cos of |x| <= pi/4 inline (fdlibm's kernels)."""
    spec = _KernelSpec.build(
        PlantSpec(("x2", "-sin(x1)"), ((0.0,), (1.0,)), ("0",), 1.0), Dictionary(2, []), np.eye(2)
    )
    kernel = _load_kernel_module(spec)
    rng = np.random.default_rng(0)
    xs = np.concatenate(
        [
            rng.uniform(-0.8, 0.8, 4000),
            rng.choice([-1.0, 1.0], 2000) * 10.0 ** rng.uniform(-320, 0, 2000),
            [0.0, -0.0, math.pi / 4, -math.pi / 4, 0.7853981633974484, 1e300, math.inf, math.nan],
        ]
    )
    for fast, ref in ((kernel._fast_sin, math.sin), (kernel._fast_cos, math.cos)):
        got = np.array([fast(v) for v in xs])
        want = np.array([ref(v) if math.isfinite(v) else math.nan for v in xs])
        assert np.array_equal(np.isnan(got), np.isnan(want))
        ok = ~np.isnan(want)
        assert np.all(np.abs(got[ok] - want[ok]) <= np.spacing(np.abs(want[ok]))), fast
        beyond = np.abs(xs) > math.pi / 4
        assert np.array_equal(got[beyond & ok], want[beyond & ok])  # libm there
    assert "_fast_sin(" in _generate_module_source(spec)


def test_same_seed_same_trajectories(design):
    res = design("ring")
    runs = []
    for seed in (5, 5, 6):
        chunks: list[SimChunk] = []
        r = simulate(
            res.network, res.block, scenario="ism", x0=1.0, horizon=0.02, seed=seed,
            perturbation={"kind": "random", "hold": 1e-3}, callbacks=[chunks.append],
        )  # fmt: skip
        runs.append((r, _collect(chunks)))
    (a, ca), (b, cb), (c, _) = runs
    assert np.array_equal(a.x_final, b.x_final)
    for k in ca:
        assert np.array_equal(ca[k], cb[k]), k
    assert not np.allclose(a.x_final, c.x_final)


def test_streaming_gives_the_same_arrays_as_one_block(design):
    res = design("ring")
    out = {}
    for steps in (37, 100_000):
        chunks: list[SimChunk] = []
        r = simulate(
            res.network, res.block, scenario="ism", x0=1.0, horizon=0.0503, decimate=3,
            block_steps=steps, representatives=[0, 3, 1999], callbacks=[chunks.append],
        )  # fmt: skip
        assert all(isinstance(c, SimChunk) and c.scenario == "ism" for c in chunks)
        out[steps] = (r, _collect(chunks), len(chunks))
    (a, ca, na), (b, cb, nb) = out[37], out[100_000]
    assert na > 10 and nb == 1
    assert np.array_equal(a.x_final, b.x_final) and np.array_equal(a.zeta_final, b.zeta_final)
    for k in ca:
        if k == "sigma_band":  # the band held up to the end of each chunk: a running quantity
            assert np.all(np.diff(ca[k]) >= 0) and ca[k][-1] == cb[k][-1] == a.metrics[k]
            continue
        assert np.array_equal(ca[k], cb[k]), k
    # every 3rd of the 503 steps and the last one; sigma(0) = 0 by construction
    assert ca["step"].tolist() == [*range(0, 503, 3), 503]
    assert ca["x"].shape == (len(ca["step"]), 3, 2) and np.all(ca["sigma"][0] == 0)
    for key in ("max_abs_sigma", "rms_last_second", "V_final", "control_effort", "steps"):
        assert a.metrics[key] == b.metrics[key], key


# ------------------------------------------------------------------ the two engines
def _compare_engines(network, block, **kw):
    got = {}
    for engine in ("numba", "numpy"):
        chunks: list[SimChunk] = []
        r = simulate(network, block, engine=engine, callbacks=[chunks.append], **kw)
        got[engine] = (r, _collect(chunks))
    (a, ca), (b, cb) = got["numba"], got["numpy"]
    scale = np.abs(a.x_final).max()
    assert np.abs(a.x_final - b.x_final).max() <= 1e-9 * scale
    assert np.abs(ca["x"] - cb["x"]).max() <= 1e-9 * np.abs(ca["x"]).max()
    assert np.allclose(ca["V"], cb["V"], rtol=1e-9, atol=0)
    assert np.abs(ca["sigma"] - cb["sigma"]).max() <= 1e-9 * max(1.0, scale)
    assert a.metrics["max_abs_sigma"] == pytest.approx(b.metrics["max_abs_sigma"], rel=1e-6)
    return a, b


@pytest.mark.parametrize(
    "kw",
    [
        {"scenario": "iss_only", "x0": 1.0, "horizon": 0.05},
        {"scenario": "ism", "x0": 5e5, "horizon": 0.01},
        {"scenario": "ism", "x0": 1.0, "horizon": 0.02, "control_period": 3e-4},
        {"scenario": "ism", "x0": 1.0, "horizon": 0.01, "integrator": "rk4"},
        {"scenario": "iss_only", "x0": 1.0, "horizon": 0.03, "perturbation": {"kind": "random"}},
        {"scenario": "ism", "x0": 1.0, "horizon": 0.01, "boundary_layer": 1e-3},
        {
            "scenario": "iss_only",
            "x0": 1.0,
            "horizon": 0.02,
            "perturbation": {"kind": "sine", "phase_spread": 6.0, "frequency": 50.0},
        },
    ],
    ids=["iss", "ism_5e5", "zoh", "rk4", "random", "boundary_layer", "sine"],
)
@pytest.mark.parametrize("net", ["ring", "fully_connected", "binary_tree"])
def test_numba_and_numpy_engines_agree(design, net, kw):
    """Sparse (ring), all-to-all and re-ordered storage (the tree, see _locality_order)."""
    if net != "ring" and kw.get("perturbation") is not None:
        pytest.skip("the perturbation paths are topology-independent")
    if net == "binary_tree" and kw["scenario"] != "ism":
        pytest.skip("one ISS-only case is enough")
    res = design(net)
    _compare_engines(res.network, res.block, **kw)


def test_generated_kernel_handles_any_config_plant_and_dictionary():
    """n = 3, m = 2 (unit-vector law), an x-dependent perturbation and several dictionaries."""
    spec = PlantSpec(
        f=("x2", "x3 - sin(x1)", "-x1 + x2**3 + exp(-x3**2) + sat(x1)"),
        B=((0.0, 0.0), (1.0, 0.0), (0.2, 1.0)),
        gamma=("2*sin(10*t)*cos(x1)", "heaviside(t - 0.003) - 0.5"),
        gamma_bound=3.0,
        name="custom",
    )
    dictionary = Dictionary(3, ["x2**3", "exp(-x3**2)", "sat(x1)", "sin(x1)", "x1*x2"])
    N, n, m, z = 40, 3, 2, dictionary.n_features
    rng = np.random.default_rng(1)
    block = DesignBlock.empty(np.arange(N), n, m, z)
    block.K[:] = 0.1 * rng.standard_normal((N, m, z))
    block.F[:] = 0.1 * rng.standard_normal((N, n, z))
    block.C[:] = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) + 0.01 * rng.standard_normal(
        (N, m, n)
    )
    block.B_hat[:] = np.asarray(spec.B)
    block.P[:] = np.eye(n)
    block.scalars["Theta"][:] = 4.0
    for topo in (ring(N, 0.05), fully_connected(N, 0.01)):
        net = Network(spec, dictionary, topo, np.eye(n))
        for controller in ("ism", "iss_only"):
            a, _ = _compare_engines(
                net, block, scenario=controller, x0=1.0, horizon=0.01, integrator="rk4"
            )
            assert a.metrics["max_abs_gamma"] <= 3.0
    source = _generate_module_source(_KernelSpec.build(spec, dictionary, np.eye(n)))
    assert "eval(" not in source and "exec(" not in source


def _quad4(N: int) -> tuple[Network, DesignBlock]:
    """n = 4, m = 3 with the degree-2 dictionary (z = 14, m z = 42) and a synthetic design."""
    spec = PlantSpec(
        f=("x2", "x3 + x1*x2", "x4 - x3**2", "-x1 + x2*x4 + x4**2"),
        B=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.3, 1.0, 0.0), (0.0, -0.5, 1.0)),
        gamma=("0.5*sin(10*t)", "0.2*x1", "0"),
        gamma_bound=1.0,
        name="quad4",
    )
    dictionary = Dictionary.polynomial(4, 2)
    n, m, z = 4, 3, dictionary.n_features
    rng = np.random.default_rng(2)
    block = DesignBlock.empty(np.arange(N), n, m, z)
    block.K[:] = 0.1 * rng.standard_normal((N, m, z))
    block.F[:] = 0.1 * rng.standard_normal((N, n, z))
    block.C[:] = np.asarray(spec.B).T + 0.01 * rng.standard_normal((N, m, n))
    block.B_hat[:] = np.asarray(spec.B)
    block.P[:] = np.eye(n) + 0.1
    block.scalars["Theta"][:] = 2.0
    return Network(spec, dictionary, ring(N, 0.05), np.eye(n)), block


def test_kernel_loops_over_large_dictionaries_give_the_unrolled_numbers(monkeypatch):
    """Above m z = 32 the row products are loops over a scratch copy (small generated code,
    short compile) that add the same terms in the same order as the unrolled code, so both
    kernels give the same bits (and agree with numpy); sampling every third step exercises
    sigma between samples."""
    from ddism_lab.simulate import codegen

    net, block = _quad4(12)
    eye = np.eye(4)
    assert codegen._ClassSpec.build(net.plant, net.dictionary, eye).loops
    kw = dict(scenario="ism", x0=1.0, horizon=0.006, control_period=3e-4)
    looped, _ = _compare_engines(net, block, **kw)
    monkeypatch.setattr(codegen, "_UNROLL_MAX", 10**6)
    assert not codegen._ClassSpec.build(net.plant, net.dictionary, eye).loops
    unrolled = simulate(net, block, **kw)
    assert np.array_equal(looped.x_final, unrolled.x_final)
    assert np.array_equal(looped.zeta_final, unrolled.zeta_final)
    for key in ("V_final", "max_abs_sigma", "control_effort", "sliding_mismatch"):
        assert looped.metrics[key] == unrolled.metrics[key], key


@pytest.mark.slow
def test_parallel_looped_kernel_is_bitwise_identical():
    """The looped kernel's scratch arrays stay private to each thread (12 chunks, 2 threads)."""
    net, block = _quad4(3000)
    kw = dict(scenario="ism", x0=1.0, horizon=0.005, control_period=3e-4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the synthetic design is stiff at this step
        a = simulate(net, block, threads=1, **kw)
        b = simulate(net, block, threads=2, **kw)
    assert np.array_equal(a.x_final, b.x_final) and np.array_equal(a.zeta_final, b.zeta_final)
    assert a.metrics["sliding_mismatch"] == b.metrics["sliding_mismatch"]


@pytest.mark.slow
def test_parallel_kernel_is_bitwise_identical(design):
    res = design("ring")
    a = simulate(res.network, res.block, scenario="ism", x0=1.0, horizon=0.02, threads=1)
    b = simulate(res.network, res.block, scenario="ism", x0=1.0, horizon=0.02, threads=2)
    assert np.array_equal(a.x_final, b.x_final) and a.metrics["V_final"] == b.metrics["V_final"]


# ------------------------------------------------------------------ the paper's claims
def test_without_ism_the_states_keep_fluctuating(design):
    """Fig. 3 vs the ISM run from [-1, 1]: the RMS over the last second drops >= 10x."""
    res = design("ring")
    kappa = res.certificate.kappa
    iss = simulate(res.network, res.block, scenario="iss_only", x0=1.0, horizon=3.0, kappa=kappa)
    ism = simulate(res.network, res.block, scenario="ism", x0=1.0, horizon=3.0, kappa=kappa)
    m_iss, m_ism = iss.metrics, ism.metrics
    assert m_iss["rms_last_second"] >= 10 * m_ism["rms_last_second"]
    # the RMS over the last second, not the final snapshot (which can cross zero)
    assert m_iss["rms_last_second"] > 0.05
    assert m_ism["converged"] and m_ism["final_norm_inf"] < 0.02
    assert m_ism["clf_bound_ok"] and m_iss["clf_bound_ok"]
    assert m_ism["max_abs_sigma_after_first_step"] <= m_ism["sigma_band"]
    assert m_ism["status"] == m_iss["status"] == "ok"
    assert m_iss["max_abs_sigma"] == 0.0  # the ISM is off: sigma is reported as zeros


@pytest.mark.slow
@pytest.mark.parametrize("box", [5000.0, 5e5], ids=["5000", "5e5"])
@pytest.mark.parametrize("net", PAPER)
def test_paper_networks_with_ism(design, net, box):
    """CLF bound and quasi-sliding band from the paper's initial boxes (first second)."""
    res = design(net)
    r = simulate(
        res.network, res.block, scenario="ism", x0=box, horizon=1.0, kappa=res.certificate.kappa
    )
    m = r.metrics
    assert not m["diverged"]
    assert m["clf_bound_ok"], (m["clf_max_ratio"], m["clf_floor"])
    band = m["sigma_band"]
    # dt |C B^| (Theta + Gamma), plus dt (Theta + Gamma) |C (B - B^)| (the data-based B^'s
    # error), plus dt max |delta| (the sliding mismatch along the run)
    assert m["sigma_band_nominal"] == pytest.approx(1e-4 * (20.1 + 20.0), rel=1e-3)
    assert 0 <= m["sigma_band_input"] < 1e-5 * m["sigma_band_nominal"]
    assert band == pytest.approx(
        m["sigma_band_nominal"] + m["sigma_band_input"] + 1e-4 * m["sliding_mismatch"]
    )
    assert m["status"] == "ok", m["message"]
    # Lemma 3 needs sigma' = C B (u_ISM + gamma): the data-based closed loop F Z(x) of eq.
    # transient_new must equal the true one to within the margin eta where x1**2 = 2.5e11;
    # the paper experiments screen their data for ism.region = 5e5 (extended precision)
    assert m["transient_mismatch_x0"] < m["ism_margin"] / 2
    assert m["max_abs_sigma_after_first_step"] <= band


@pytest.mark.slow
def test_fully_connected_from_5e5_converges_in_the_sliding_band(design):
    """Figs. 4-5 with the designed controllers: band from the first step on, convergence."""
    res = design("fully_connected")
    r = simulate(
        res.network, res.block, scenario="ism", x0=5e5, horizon=7.0, kappa=res.certificate.kappa,
        decimate=100,
    )  # fmt: skip
    m = r.metrics
    assert m["transient_mismatch_x0"] < m["ism_margin"]
    # the band the sampled loop holds: the nominal term plus dt max |delta| (with the gains of
    # the unbounded objective, 4.0113e-3 was measured against the nominal 4.0100e-3)
    assert m["sigma_band_nominal"] <= m["sigma_band"]
    assert m["max_abs_sigma_after_first_step"] <= m["sigma_band"]
    assert m["status"] == "ok", m["message"]
    assert m["clf_bound_ok"] and m["converged"] and m["final_norm_inf"] < 0.05
    assert m["V_final"] < 1e-15 * m["V0"]


@pytest.mark.slow
def test_float64_data_lose_the_band_from_5e5(design):
    """Why the paper experiments use extended-precision data and screen for ism.region."""
    res = design("ring", "data.precision=float64", "ism.region=0", "topology.n_subsystems=300")
    r = simulate(
        res.network, res.block, scenario="ism", x0=5e5, horizon=0.05, kappa=res.certificate.kappa
    )
    m = r.metrics
    assert m["transient_mismatch_x0"] > m["ism_margin"]
    assert m["max_abs_sigma_after_first_step"] > 2 * m["sigma_band"]
    assert m["status"] == "band_exceeded" and "ISM margin" in m["message"]
    assert not m["converged"]


@pytest.mark.slow
@pytest.mark.parametrize(("box", "horizon"), [(5000.0, 10.0), (5e5, 20.0)], ids=["5000", "5e5"])
def test_line_network_converges(design, box, horizon):
    """Fig. 6 (and Fig. 4's box) on the network with the smallest certified rate (0.33), with the
    designed controllers as they are."""
    res = design("line")
    r = simulate(
        res.network, res.block, scenario="ism", x0=box, horizon=horizon,
        kappa=res.certificate.kappa, decimate=100,
    )  # fmt: skip
    m = r.metrics
    assert m["clf_bound_ok"] and m["converged"], (m["final_norm_inf"], m["clf_max_ratio"])
    assert m["max_abs_sigma_after_first_step"] <= m["sigma_band"] and m["status"] == "ok"
    assert m["final_norm_inf"] < 0.01


# ------------------------------------------------------------------ floor, band, divergence
def test_floor_and_band_follow_from_the_sampling_period(design):
    res = design("ring")
    net, block = res.network, res.block
    band1 = sigma_band(net, block, control_period=1e-4)
    band2 = sigma_band(net, block, control_period=2e-4)
    assert np.allclose(band2, 2 * band1) and band1.max() == pytest.approx(4.01e-3, rel=1e-3)
    f1 = clf_floor(net, block, controller="ism", control_period=1e-4)
    f2 = clf_floor(net, block, controller="ism", control_period=2e-4)
    assert f2 == pytest.approx(4 * f1, rel=1e-9) and 0 < f1 < 1e3
    assert clf_floor(net, block, controller="iss_only", control_period=1e-4) > 100 * f1
    assert np.all(ism_margin(net, block) == pytest.approx(0.1, rel=1e-4))
    assert transient_mismatch(net, block, np.zeros((2000, 2))).max() < 1e-6


def test_divergence_stops_the_run_cleanly(design):
    res = design("ring")
    open_loop = copy.deepcopy(res.block)
    open_loop.K[:] = 0.0  # x2' = x1**2 + ...: finite escape time
    r = simulate(res.network, open_loop, scenario="iss_only", x0=3.0, horizon=5.0)
    assert r.status == "diverged" and r.metrics["diverged"] and not r.metrics["converged"]
    assert r.metrics["steps"] < 50_000 and "try a smaller sim.dt" in r.message


# ------------------------------------------------------------------ pipeline entry point
def test_simulate_from_config_runs_scenarios_streams_and_writes_figures(design, tmp_path: Path):
    res = design("ring")
    seen: list[tuple[str, int]] = []
    cfg = {
        "n_jobs": 2,
        "horizon": 0.05,
        "decimate": 5,
        "block_steps": 120,
        "figure_formats": ["png"],
        "scenarios": [
            {"name": "fig3", "controller": "iss_only", "x0_box": 1.0},
            {"name": "fig4", "controller": "ism", "x0_box": 5e5, "horizon": 0.02},
        ],
    }
    out = simulate_from_config(
        res.network,
        res.block,
        res.certificate,
        cfg,
        seed=0,
        out_dir=tmp_path,
        callbacks=[lambda c: seen.append((c.scenario, int(c.step[0])))],
    )
    assert set(out["scenarios"]) == {"fig3", "fig4"} and out["enabled"]
    m = out["scenarios"]["fig4"]
    assert m["controller"] == "ism" and m["x0_box"] == [-5e5, 5e5] and m["steps"] == 200
    assert m["kappa"] == pytest.approx(res.certificate.kappa)
    # every scenario in time order (with n_jobs=2 they stream side by side, interleaved)
    for name in ("fig3", "fig4"):
        steps = [k for s, k in seen if s == name]
        assert steps == sorted(steps) and steps[0] == 0
    names = {Path(p).name for p in out["figures"]}
    assert {"fig3_states.png", "fig4_states.png", "fig4_sliding.png", "lyapunov.png"} <= names
    assert "fig3_sliding.png" not in names
    assert all(Path(p).stat().st_size > 1000 for p in out["figures"])
    for v in m.values():
        assert v is None or isinstance(v, str | bool | int | float | list | dict)
    assert not math.isnan(m["V0"])
    off = simulate_from_config(res.network, res.block, res.certificate, {"enabled": False}, seed=0)
    assert off["scenarios"] == {} and off["figures"] == []


# ------------------------------------------------------------------ truthful statuses
def _string_plant(N: int, *, gains=(-20.0, -8.0), theta: float = 7.05):
    """A plant and dictionary written only as config strings (n=2, m=1) with a controller
    that cancels the nonlinear terms (as a design would), on a ring of N."""
    spec = PlantSpec.from_config(
        {"f": ["x2", "-2*x1 + x1**3 - sin(x2)"], "B": [[0.0], [1.0]],
         "gamma": ["5*sin(60*t) + 2*cos(37*t)"], "gamma_bound": 7.0},
        key="plant",
    )  # fmt: skip
    d = Dictionary.from_config({"kind": "custom", "terms": ["x1**3", "sin(x2)"], "n_states": 2})
    A = np.zeros((2, d.n_features))
    A[0, 1], A[1, 0] = 1.0, -2.0
    A[1, d.index("x1**3")], A[1, d.index("sin(x2)")] = 1.0, -1.0
    K = -A[1].copy()
    K[:2] += gains
    block = DesignBlock.empty(np.arange(N), 2, 1, d.n_features)
    block.K[:] = K
    block.F[:] = A + np.array([[0.0], [1.0]]) @ K[None]
    block.C[:] = [[1.0, 1.0]]
    block.B_hat[:] = [[0.0], [1.0]]
    block.P[:] = np.eye(2)
    block.scalars["Theta"][:] = theta
    return Network(spec, d, ring(N, 0.01), np.array([[0.0, 1.0], [1.0, 0.0]])), block


def test_a_scenario_that_leaves_its_guarantees_says_so(caplog):
    net, block = _string_plant(20)
    kw = dict(x0=1.0, horizon=0.2, engine="numpy")
    ok = simulate(net, block, **kw).metrics
    assert ok["status"] == "ok" and ok["max_abs_sigma_after_first_step"] <= ok["sigma_band"]
    # Theta below Gamma: the ISM cannot hold the band
    weak = simulate(*_string_plant(20, theta=1.0), **kw)
    assert weak.status == "band_exceeded" and weak.metrics["status"] == "band_exceeded"
    assert "exceeds the band" in weak.message and not weak.metrics["converged"]
    # poles near -1e5 at dt = 1e-4: the step is unstable for the closed loop
    with caplog.at_level("WARNING", logger="ddism_lab"):
        stiff = simulate(*_string_plant(20, gains=(-1e9, -1e5)), **kw)
    assert stiff.status in ("stiff", "diverged") and "unstable for the closed loop" in stiff.message
    assert any("expect status 'stiff'" in r.getMessage() for r in caplog.records)
    assert stiff.metrics["step_amplification"] >= 1 and stiff.metrics["stiff_subsystems"] == 20
    # a state that turns NaN/inf never reports max |sigma| = 0
    nan = simulate(net, block, x0=1e200, horizon=0.01, engine="numpy")
    assert nan.status == "diverged" and nan.metrics["max_abs_sigma"] == math.inf
    assert nan.metrics["max_abs_sigma_after_first_step"] == math.inf


def test_a_start_outside_the_ism_region_warns_before_it_runs(caplog):
    net, block = _string_plant(10)
    with caplog.at_level("WARNING", logger="ddism_lab"):
        simulate(net, block, x0=2.0, horizon=1e-3, engine="numpy", ism_region=1.0)
    assert any("starts outside ism.region" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level("WARNING", logger="ddism_lab"):
        simulate(net, block, x0=0.5, horizon=1e-3, engine="numpy", ism_region=1.0)
    assert not any("ism.region" in r.getMessage() for r in caplog.records)


def test_the_band_includes_the_sliding_mismatch_between_samples():
    """With h = 2 dt sigma is measured with zeta on its segment and stays in the band."""
    net, block = _string_plant(20)
    for engine in ("numpy", "numba"):
        m = simulate(
            net, block, x0=1.0, horizon=0.2, control_period=2e-4, engine=engine
        ).metrics
        assert m["status"] == "ok", m["message"]
        assert m["sliding_mismatch"] > 0 and m["sigma_band"] > m["sigma_band_nominal"]
        assert m["max_abs_sigma_after_first_step"] <= m["sigma_band"]


def test_chunks_reach_the_recorders_while_each_scenario_runs():
    """With sim.n_jobs=2 both scenarios stream: their chunks interleave, and the first chunk
    of each arrives long before simulate_from_config returns."""
    import time

    net, block = _string_plant(40)
    arrivals: list[tuple[str, float, float]] = []

    def recorder(chunk: SimChunk) -> None:
        arrivals.append((chunk.scenario, float(chunk.t[-1]), time.perf_counter()))

    cfg = {
        "engine": "numpy", "n_jobs": 2, "horizon": 0.4, "block_steps": 200, "figures": False,
        "progress": False,
        "scenarios": [{"name": "a", "controller": "ism"}, {"name": "b", "controller": "ism"}],
    }  # fmt: skip
    t0 = time.perf_counter()
    out = simulate_from_config(net, block, None, cfg, seed=0, callbacks=[recorder])
    t_end = time.perf_counter()
    assert {out["scenarios"][k]["status"] for k in "ab"} == {"ok"}
    names = [a[0] for a in arrivals]
    assert names.count("a") == names.count("b") == 20  # one chunk per block
    # interleaved: b's first chunk came before a's last (the old replay sent a, then b)
    assert names.index("b") < len(names) - 1 - names[::-1].index("a")
    for k in "ab":
        times = [a[2] for a in arrivals if a[0] == k]
        ts = [a[1] for a in arrivals if a[0] == k]
        assert ts == sorted(ts)  # each scenario in time order
        loop = out["scenarios"][k]["wall_s"]
        assert times[0] - t0 < (t_end - t0) - 0.5 * loop, (times[0] - t0, t_end - t0, loop)


def test_progress_lines_in_simulated_seconds(capsys):
    net, block = _string_plant(10)
    cfg = {"engine": "numpy", "horizon": 0.05, "block_steps": 50, "figures": False,
           "scenarios": [{"name": "ism", "controller": "ism"}]}  # fmt: skip
    simulate_from_config(net, block, None, cfg, seed=0)
    err = capsys.readouterr().err.splitlines()
    # one line per tenth of the horizon at most (a chunk every 5 ms; recorded every 1 ms)
    assert err[0] == "sim ism: 0.009/0.05 s simulated (18%)"
    assert err[1] == "sim ism: 0.014/0.05 s simulated (28%)" and len(err) == 9
    assert err[-1] == "sim ism: done (0.05 s simulated, status ok)"


# ------------------------------------------------------------------ networks of classes
class _Class:
    def __init__(self, name, plant, dictionary, members):
        self.name, self.plant, self.dictionary = name, plant, dictionary
        self.members = np.asarray(members, np.int64)


class _ClassRing:
    """A network described by classes (the interface simulate() takes): a ring whose
    coupling block from a sender of class b to a receiver of class a is 0.01 Pi_ab (the
    rectangular identity)."""

    def __init__(self, classes, N):
        self.classes, self.n_subsystems = classes, N

    def coupling_matrix(self):
        import scipy.sparse as sps

        cls_of = np.empty(self.n_subsystems, np.int64)
        pos = np.empty(self.n_subsystems, np.int64)
        sizes = [c.members.size * c.plant.n_states for c in self.classes]
        off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        start = np.empty(self.n_subsystems, np.int64)
        for k, c in enumerate(self.classes):
            cls_of[c.members], pos[c.members] = k, np.arange(c.members.size)
            start[c.members] = off[k] + np.arange(c.members.size) * c.plant.n_states
        rr, cc, vv = [], [], []
        N = self.n_subsystems
        for i in range(N):
            for j in ((i - 1) % N, (i + 1) % N):
                na = self.classes[cls_of[i]].plant.n_states
                nb = self.classes[cls_of[j]].plant.n_states
                for a in range(min(na, nb)):
                    rr.append(start[i] + a)
                    cc.append(start[j] + a)
                    vv.append(0.01)
        return sps.csr_matrix((vv, (rr, cc)), shape=(off[-1], off[-1])), off


def _three_state_class(S: int):
    """A 3-state, 2-input class from config strings with a cancelling controller."""
    spec = PlantSpec.from_config(
        {"f": ["x2 - x1", "x1*x3 + sin(x1)", "-x3 + x2**2"], "B": [[0, 0], [1, 0], [0, 1]],
         "gamma": ["3*sin(40*t)", "3*cos(20*t)"], "gamma_bound": 4.25},
        key="plant",
    )  # fmt: skip
    d = Dictionary.from_config(
        {"kind": "custom", "terms": ["x1*x3", "sin(x1)", "x2**2"], "n_states": 3}
    )
    A = np.zeros((3, d.n_features))
    A[0, 0], A[0, 1], A[2, 2] = -1.0, 1.0, -1.0
    A[1, d.index("x1*x3")] = A[1, d.index("sin(x1)")] = A[2, d.index("x2**2")] = 1.0
    K = np.zeros((2, d.n_features))
    K[0, :3] = [-2.0, -5.0, 0.0]
    K[0, d.index("x1*x3")] = K[0, d.index("sin(x1)")] = -1.0
    K[1, 2], K[1, d.index("x2**2")] = -3.0, -1.0
    B = np.asarray(spec.B, float)
    block = DesignBlock.empty(np.arange(S), 3, 2, d.n_features)
    block.K[:], block.F[:] = K, A + B @ K
    block.C[:] = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    block.B_hat[:] = B
    block.P[:] = np.eye(3)
    block.scalars["Theta"][:] = 4.3
    return spec, d, block


def _mixed_ring(N: int):
    half = N // 2
    net2, block2 = _string_plant(half)
    spec3, d3, block3 = _three_state_class(N - half)
    classes = [
        _Class("two", net2.plant, net2.dictionary, np.arange(0, N, 2)),
        _Class("three", spec3, d3, np.arange(1, N, 2)),
    ]
    return _ClassRing(classes, N), [block2, block3]


@pytest.mark.parametrize(
    "integrator", ["euler", pytest.param("rk4", marks=pytest.mark.slow)]
)
def test_networks_of_classes_run_in_the_fused_kernel_and_agree_with_numpy(integrator):
    net, blocks = _mixed_ring(24)
    kw = dict(x0=1.0, horizon=0.05, representatives=[0, 1, 5], integrator=integrator,
              perturbation={"kind": "random", "hold": 2e-3}, control_period=2e-4)  # fmt: skip
    got = {}
    for engine in ("numpy", "numba"):
        chunks: list[SimChunk] = []
        got[engine] = (simulate(net, blocks, engine=engine, callbacks=[chunks.append], **kw), chunks)
    (a, ca), (b, cb) = got["numpy"], got["numba"]
    assert a.status == b.status == "ok", (a.message, b.message)
    per_class = a.metrics["final_norm_inf_per_class"]
    assert set(per_class) == {"two", "three"} and max(per_class.values()) == pytest.approx(
        a.metrics["final_norm_inf"]
    )
    assert a.x_final.shape == (24, 3) and np.isnan(a.x_final[0::2, 2]).all()
    # to rounding (the discontinuous ISM law amplifies the last bits over the run)
    tol = 1e-9 * np.nanmax(np.abs(a.x_final))
    np.testing.assert_allclose(b.x_final, a.x_final, rtol=0, atol=tol)
    np.testing.assert_allclose(b.zeta_final, a.zeta_final, rtol=0, atol=tol)
    for key in ("V_final", "max_abs_sigma", "sliding_mismatch", "control_effort", "clf_floor"):
        assert b.metrics[key] == pytest.approx(a.metrics[key], rel=1e-8, abs=1e-15), key
    xa, xb = _collect(ca)["x"], _collect(cb)["x"]
    assert np.isnan(xa[:, 0, 2]).all() and np.isfinite(xa[:, 1]).all()  # 2-state rep padded
    np.testing.assert_allclose(xb, xa, rtol=0, atol=tol)
    # each class draws x(0) as it would alone (per subsystem index, with its own n)
    x0 = draw_initial_states(24, 3, 1.0, seed=0)
    assert np.array_equal(_collect(ca)["x"][0, 1], x0[1])


def test_a_class_network_needs_one_block_per_class():
    net, blocks = _mixed_ring(8)
    with pytest.raises(SimulationError, match="one design block per class"):
        simulate(net, blocks[:1], x0=1.0, horizon=1e-3)


@pytest.mark.slow
def test_a_killed_run_keeps_each_scenario_up_to_about_a_second_before_the_kill(tmp_path):
    """The CLI with sim.n_jobs=2 and the MCAP logger, killed while both scenarios run: run.mcap
    (read back by the robust reader) holds each scenario up to ~1 simulated second before the
    last progress line the run printed for it."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time

    from ddism_lab.recorders.recovery import read_mcap

    run_dir = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "ddism_lab.cli", "experiment=paper_ring",
        "topology.n_subsystems=1000", "logger=mcap", "sim.n_jobs=2", "sim.figures=false",
        "sim.representatives=2", f"hydra.run.dir={run_dir}",
        "sim.scenarios=[{name: a, controller: iss_only, horizon: 40},"
        " {name: b, controller: ism, horizon: 40}]",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
        start_new_session=True,
    )  # fmt: skip
    seen: dict[str, float] = {}
    deadline = time.monotonic() + 400
    try:
        for line in proc.stderr:
            m = re.match(r"sim (\w+): ([0-9.e+-]+)/40 s simulated", line)
            if m:
                seen[m.group(1)] = float(m.group(2))
            if len(seen) == 2 and min(seen.values()) >= 8.0 or time.monotonic() > deadline:
                break
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(seen) == 2 and min(seen.values()) >= 8.0, seen
    log = read_mcap(run_dir / "run.mcap")
    assert not log.complete
    for name, t_seen in seen.items():
        times = [m.log_time * 1e-9 for m in log.messages if m.topic == f"/{name}/network/summary"]
        assert times and max(times) >= t_seen - 1.5, (name, t_seen, max(times, default=None))


def test_figure_titles_say_when_a_scenario_left_its_guarantees():
    from ddism_lab.figures import _title

    meta = {"controller": "ism", "N": 4, "x0_box": [-1.0, 1.0]}
    assert "BAND" not in _title("ring", {**meta, "status": "ok"}, "ism")
    assert _title("ring", {**meta, "status": "band_exceeded"}, "ism").endswith("[BAND EXCEEDED]")
    assert _title("ring", {**meta, "status": "stiff"}, "ism").endswith("[STIFF]")


def test_progress_on_a_terminal_draws_one_bar_per_scenario():
    import io

    from ddism_lab.simulate.progress import ScenarioProgress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    out = Tty()
    z = np.zeros((1, 1, 2))
    with ScenarioProgress({"a": 2.0, "b": 1.0}, stream=out) as p:
        for name, t in (("a", 0.5), ("b", 0.5), ("a", 2.0)):
            p(SimChunk(name, np.array([t]), np.array([1]), np.array([0]), z, z[..., :1],
                       z[..., :1], {}))  # fmt: skip
        p.finish("a", "ok", 2.0)
        p.finish("b", "band_exceeded", 0.7)
    text = out.getvalue()
    assert "sim a" in text and "sim b" in text and "s simulated" in text
    assert "band_exceeded" in text and "2/2 s" in text


# ------------------------------------------------------------------ strict JSON (issue 14 item 8)
def _refuse_constant(name: str):
    raise ValueError(f"non-standard JSON constant {name} in metrics.json")


def test_uncertified_run_writes_strict_json(tmp_path):
    """An uncertified run's metrics.json is strict JSON: no NaN/Infinity, non-finite as null."""
    import json

    from hydra import compose, initialize_config_dir

    from ddism_lab.pipeline import run

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                "experiment=smoke",
                "data.noise_std=5",  # no subsystem designs: composition bounds are NaN
                "design.max_rounds=1",
                "parallel.n_jobs=1",
                "parallel.progress=false",
            ],
        )
    res = run(cfg, tmp_path)
    assert not res.metrics["certified"]
    design = res.metrics["classes"][0]["design"]
    assert not math.isfinite(design["max_abs_K"])  # what a lax writer puts as NaN
    text = (tmp_path / "metrics.json").read_text()
    m = json.loads(text, parse_constant=_refuse_constant)  # raises on NaN, Infinity, -Infinity
    assert m["certified"] is False and m["classes"][0]["design"]["max_abs_K"] is None
    assert m["classes"][0]["rounds"][0]["composition"]["alpha1"] is None
    assert m["N"] == res.metrics["N"] and m["first_failure"] == res.metrics["first_failure"]


# ------------------------------------------------------------------ the band without perturbation
def test_unperturbed_band_includes_the_ism_inputs_mismatch():
    """Gamma_i = 0: the unit-vector law chatters exactly at the true loop's edge h |C B| Theta.

    A user's plant (random_plant(1098) of the generality benchmark) written as config strings.
    The data-based B^ is off by about 4e-8 relative, so max |sigma| sits 4e-8 above the
    nominal h |C B^| Theta (far beyond the 1e-16 rounding of sigma = C x + zeta at |C x| < 1);
    the band adds h (Theta + Gamma) |C (B - B^)| and the scenario is ok.
    """
    from ddism_lab.config import compose
    from ddism_lab.pipeline import run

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
            "sim.scenarios=[{name: ism, controller: ism, x0_box: 1.0, horizon: 0.02}]",
            "plant.name=unperturbed",
            "plant.f=['-0.296*x1 + 0.302*x2 - 0.7092*log(1 + x1**2) - 0.9329*cos(x1)',"
            "'-1.791*x1 + 1.178*x2 - 0.1356*log(1 + x1**2) - 1.325*cos(x1)']",
            "plant.B=[[0.014,2.149],[1.822,0.411]]",
            "plant.gamma=['0','0']",
            "plant.gamma_bound=0.0",
            "dictionary=custom",
            "dictionary.terms=['cos(x1)','cos(x1*x2)','sin(x1*x2)','sin(x1)',"
            "'log(1 + x1**2)','log(1 + x2**2)']",
        ]
    )
    res = run(cfg)
    assert res.certificate.certified
    m = res.metrics["sim"]["scenarios"]["ism"]
    top, nominal, extra = m["max_abs_sigma_after_first_step"], m["sigma_band_nominal"], m[
        "sigma_band_input"
    ]
    h = 1e-4
    assert nominal == pytest.approx(h * 1.0, rel=1e-12)  # |C B^| Theta = 1 (C B^ = I)
    assert top > nominal * (1 + 1e-9)  # beyond the old check's slack: not rounding
    assert 0 < top - nominal <= extra  # what the ISM input's mismatch accounts for
    assert extra < 1e-6 * nominal
    assert m["sigma_band"] == pytest.approx(nominal + extra + h * m["sliding_mismatch"])
    assert m["status"] == "ok", m["message"]
