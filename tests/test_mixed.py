"""Networks of several subsystem classes (one pipeline) and bounded multi-input gains."""

from __future__ import annotations

import functools
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import compose

from ddism_lab.config import ConfigError
from ddism_lab.data import CollectionSettings, collect_trajectories
from ddism_lab.design.algorithm import DesignSettings, design_dataset
from ddism_lab.design.ism import ISMSettings
from ddism_lab.design.iss import ISSSettings, ISSSettingsError
from ddism_lab.dictionary import Dictionary
from ddism_lab.network_config import network_from_config
from ddism_lab.network_design import design_classes
from ddism_lab.pipeline import run
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.simulate import simulate
from ddism_lab.util import to_plain


def _cfg(*overrides: str) -> dict:
    return to_plain(
        compose(["experiment=mixed_ring", "parallel.progress=false", "logger=none", *overrides])
    )


@functools.cache
def _designed():
    cfg = _cfg()
    network = network_from_config(cfg)
    return design_classes(network, network.classes[0].settings)


def test_mixed_ring_is_certified_with_bounded_gains():
    d = _designed()
    mixed = d.network
    assert [c.name for c in mixed.classes] == ["paper", "two_input3"]
    assert [(c.n_states, c.n_inputs) for c in mixed.classes] == [(2, 1), (3, 2)]
    assert d.certificate.certified and d.ok().all()
    paper, two = d.blocks
    # the paper's class as in the homogeneous design: cancellation and B estimate
    K2 = paper.K[:, 0, 2:]
    assert np.abs(K2 - [-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0]).max() < 1e-6
    # the 2-input class: B_hat = B, C = (B'B)^-1 B' so C B = I, Theta from Gamma = 14.15
    np.testing.assert_allclose(two.B_hat, np.broadcast_to(mixed.classes[1].plant.B, (20, 3, 2)),
                               atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(two.C @ two.B_hat, np.broadcast_to(np.eye(2), (20, 2, 2)), atol=1e-6)
    assert np.all(two.scalars["Theta"] > 14.15)
    # design.gain_weight keeps the linear gains and the closed loop tame (no fast oscillation)
    assert np.abs(two.K[:, :, :3]).max() < 1e3
    ev = np.linalg.eigvals(two.F[:, :, :3])
    assert ev.real.max() < 0 and np.abs(ev.imag).max() < 1e2
    # rho_i from the exact ||D_i|| of the mixed blocks (ring: two senders)
    assert np.all(d.global_scalar("rho") > 0)


def test_mixed_ring_ism_converges_and_iss_only_keeps_fluctuating():
    """The fused kernel simulates the network of classes (one block per class)."""
    d = _designed()
    kw = {"x0": 1.0, "kappa": d.certificate.kappa}
    ism = simulate(d.network, d.blocks, scenario="ism", horizon=2.5, **kw)
    m = ism.metrics
    assert m["status"] == "ok", ism.message
    assert m["max_abs_sigma_after_first_step"] <= m["sigma_band"]
    assert m["sigma_band"] == pytest.approx(1e-4 * (20.1 + 20.0), rel=1e-3)
    assert m["clf_bound_ok"] and m["converged"] and m["final_norm_inf"] < 0.05
    iss = simulate(d.network, d.blocks, scenario="iss_only", horizon=1.5, **kw)
    assert iss.metrics["clf_bound_ok"] and not iss.metrics["converged"]
    assert iss.metrics["final_norm_inf"] > 10 * m["final_norm_inf"]
    # both classes converge, not only the slower-decaying one
    for c in d.network.classes:
        assert np.abs(ism.x_final[c.members, : c.n_states]).max() < 0.05, c.name
    # the numpy reference agrees with the kernel to rounding
    ref = simulate(d.network, d.blocks, scenario="ism", horizon=0.05, engine="numpy", **kw)
    fast = simulate(d.network, d.blocks, scenario="ism", horizon=0.05, **kw)
    np.testing.assert_allclose(ref.x_final, fast.x_final, rtol=1e-9, atol=1e-12)


def _two_input_data(S=8):
    spec = PlantSpec(
        f=("x2 - x1", "x1*x3 + sin(x1)", "-x3 + x2**2"),
        B=((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)),
        gamma=("10*sin(100*t)", "10*cos(50*t)"),
        gamma_bound=14.15,
    )
    D = np.zeros((S, 3, 3))
    return collect_trajectories(
        Plant(spec), CollectionSettings(T=20), np.arange(S), D, np.zeros(S), seed=2
    )


def test_gain_weight_bounds_the_multi_input_gains():
    ds = _two_input_data()
    dic = Dictionary.from_config(
        {"kind": "custom", "terms": ["x1*x3", "sin(x1)", "x2**2", "x1**2", "x2*x3"], "n_states": 3}
    )
    ism = ISMSettings(c_rule="pseudo_inverse", C=None)
    out = {}
    # the paper's SDP alone (no step known: no LMI region) gives |K_1| ~ 1e5-1e7; the default
    # path with the run's step (the region, retried in the input-free parametrization) and
    # the explicit gain_weight both keep K_1 small
    cases = {
        "paper_sdp": {},
        "default": {"step": 1e-4},
        "gain_weight": {"gain_weight": 1e-2},
    }
    for key, kw in cases.items():
        s = DesignSettings(iss=ISSSettings(interface="direct", **kw), ism=ism)
        b = design_dataset(ds, dic, np.ones(8), np.ones(8), s)
        assert b.verified.sum() >= 6, b.messages  # a draw may be not rich (collected again)
        out[key] = np.abs(b.K[b.verified][:, :, :3]).max(axis=(1, 2))
    assert np.median(out["paper_sdp"]) > 1e4
    assert out["default"].max() < 1e3 and out["gain_weight"].max() < 1e3
    with pytest.raises(ISSSettingsError, match="design.gain_weight > 0 needs design.interface"):
        ISSSettings(interface="cvxpy", gain_weight=0.1)


def test_run_writes_per_class_artefacts(tmp_path):
    res = run(compose(["experiment=mixed_ring", "parallel.progress=false", "sim=none",
                       "logger=none"]), out_dir=tmp_path)  # fmt: skip
    assert res.metrics["certified"] and res.metrics["n_certified"] == 40
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert [c["name"] for c in m["classes"]] == ["paper", "two_input3"]
    assert m["classes"][1]["T_used"] == [20] and m["classes"][0]["T_used"] == [10]
    assert m["classes"][1]["n_states"] == 3 and m["n_classes"] == 2
    # per class and network extremes of every per-subsystem scalar
    theta = [c["extremes"]["Theta"]["max"] for c in m["classes"]]
    assert m["extremes"]["Theta"]["max"] == max(theta)
    # one design.parquet, a class column, global indices, K of each class's own shape
    table = pq.read_table(tmp_path / "design.parquet").to_pydict()
    assert sorted(table["i"]) == list(range(40))
    kinds = dict(zip(table["i"], table["class"], strict=True))
    assert {kinds[0], kinds[1]} == {"paper", "two_input3"} and kinds[2] == "paper"
    K = dict(zip(table["i"], table["K"], strict=True))
    assert np.asarray(K[0]).shape == (1, 9) and np.asarray(K[1]).shape == (2, 8)
    assert not list(tmp_path.glob("design_*.parquet"))
    assert (tmp_path / "config.yaml").exists() and (tmp_path / "COMPLETE").exists()


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"members": {"stride": 2, "offset": 0}}, "belongs to class 'paper' and to 'two_input3'"),
        (
            {"members": {"stride": 4, "offset": 1}},
            r"10 subsystem\(s\) of the N=40 have no class \(first: 3\)",
        ),
        ({"members": {"indices": [1, 1]}}, "must be distinct"),
        ({"colour": "red"}, r"unknown key\(s\) \['colour'\]"),
        ({"plant": None}, r"classes\[two_input3\]\.plant must be given"),
        (  # data.T below z + m is raised to design.T_min; with T_min lowered it is refused
            {"data": {"T": 5}, "design": {"T_min": 2}},
            r"classes\[two_input3\]: data\.T=5 must exceed",
        ),
    ],
)
def test_bad_class_configs_name_the_class_and_key(change, needle):
    cfg = _cfg("design.max_rounds=1")
    cfg["classes"][1].update(change)
    with pytest.raises(ConfigError, match=needle):
        network_from_config(cfg)


def test_bad_coupling_pattern_shape():
    cfg = _cfg()
    cfg["coupling_patterns"]["paper<-two_input3"] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ConfigError, match=r"shape \(2, 2\); it must be n_recv x n_send = 2 x 3"):
        network_from_config(cfg)
    cfg = _cfg()
    cfg["coupling_patterns"]["paper<-motor"] = [[1.0]]
    with pytest.raises(ConfigError, match="receiver<-sender"):
        network_from_config(cfg)


def test_run_simulates_the_classes_through_the_one_pipeline(tmp_path):
    res = run(compose(["experiment=mixed_ring", "parallel.progress=false", "logger=none",
                       "sim.figure_formats=[png]",
                       "sim.scenarios=[{name: ism, controller: ism, x0_box: 1.0, horizon: 0.2}]"]),
              out_dir=tmp_path)  # fmt: skip
    sc = res.metrics["sim"]["scenarios"]["ism"]
    assert sc["status"] == "ok" and sc["clf_bound_ok"] and sc["N"] == 40
    m = json.loads((tmp_path / "metrics.json").read_text())
    figs = sorted(p.rsplit("/", 1)[-1] for p in m["sim"]["figures"])
    assert figs == ["ism_sliding.png", "ism_states.png", "lyapunov.png"]
    with pytest.raises(AttributeError, match="network.plant is defined for one class"):
        res.network.plant  # noqa: B018 - the property raises
    assert len(res.blocks) == 2 and res.network.class_view(1).n_subsystems == 20


def test_one_model_two_spellings_of_a_homogeneous_ring():
    """The paper's ring as one class and as two classes of the same plant: the same D_i."""
    from ddism_lab.network import Network, SubsystemClass
    from ddism_lab.plant import paper_plant_spec
    from ddism_lab.topology import ring

    spec, dic, net = paper_plant_spec(), Dictionary.paper_extended(), ring(6, 0.01)
    P = np.array([[0.0, 1.0], [1.0, 0.0]])
    one = Network(spec, dic, net, P)
    two = Network(
        interconnection=net,
        classes=[SubsystemClass("even", spec, dic, [0, 2, 4]),
                 SubsystemClass("odd", spec, dic, [1, 3, 5])],
        patterns={(a, b): P for a in (0, 1) for b in (0, 1)},
    )  # fmt: skip
    assert one.n_classes == 1 and one.classes[0].members.tolist() == list(range(6))
    np.testing.assert_allclose(two.D_norm(), one.D_norm(), rtol=1e-15)
    D1, n1 = one.coupling_for(np.array([1, 3, 5]))
    D2, n2 = two.coupling_for(np.array([1, 3, 5]))
    np.testing.assert_array_equal(D1, D2)
    np.testing.assert_allclose(n1, n2, rtol=1e-15)
    # a class view: local rows, the whole network's senders, its own (here: no) edges
    view = two.class_view(1)
    np.testing.assert_array_equal(view.coupling_for(np.arange(3))[0], D2)
    assert view.interconnection.n_edges == 0 and view.n_states == 2
    # the simulator's stacked coupling: D_ij = w_ij P, in class-contiguous order
    M, off = two.coupling_matrix()
    order = np.concatenate([c.members for c in two.classes])
    dense = np.kron(net.to_scipy().toarray(), P)
    perm = (order[:, None] * 2 + np.arange(2)).ravel()
    np.testing.assert_array_equal(M.toarray(), dense[np.ix_(perm, perm)])
    assert off.tolist() == [0, 6, 12]
    with pytest.raises(ValueError, match="belongs to class 'even' and to 'odd'"):
        Network(interconnection=net, classes=[SubsystemClass("even", spec, dic, [0, 1, 2, 3]),
                                              SubsystemClass("odd", spec, dic, [3, 4, 5])])  # fmt: skip
