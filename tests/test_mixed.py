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
from ddism_lab.figures import class_figures
from ddism_lab.network_config import network_from_config
from ddism_lab.network_design import design_classes
from ddism_lab.pipeline import run
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.simulate_classes import simulate_classes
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


def test_mixed_ring_ism_converges_and_iss_only_keeps_fluctuating(tmp_path):
    d = _designed()
    ism = simulate_classes(d, controller="ism", x0=1.0, horizon=2.5)
    assert ism["band_ok"], (ism["max_abs_sigma_after_first_step"], ism["sigma_band"])
    assert ism["sigma_band"] == pytest.approx(1e-4 * (20.1 + 20.0), rel=1e-3)
    assert ism["clf_bound_ok"] and ism["converged"] and ism["final_norm_inf"] < 0.05
    figs = class_figures({"ism": ism}, ["paper", "two_input3"], tmp_path, ("png",))
    assert [p.rsplit("/", 1)[-1] for p in figs] == ["classes_ism.png"]
    iss = simulate_classes(d, controller="iss_only", x0=1.0, horizon=1.5)
    assert iss["clf_bound_ok"] and not iss["converged"]
    assert iss["final_norm_inf"] > 10 * ism["final_norm_inf"]
    # both classes converge, not only the slower-decaying one
    assert max(ism["final_norm_inf_per_class"].values()) < 0.05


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
    for w in (0.0, 1e-2):
        s = DesignSettings(iss=ISSSettings(interface="direct", gain_weight=w), ism=ism)
        b = design_dataset(ds, dic, np.ones(8), np.ones(8), s)
        assert b.verified.sum() >= 6, b.messages  # a draw may be not rich (collected again)
        out[w] = np.abs(b.K[b.verified][:, :, :3]).max(axis=(1, 2))
    assert np.median(out[0.0]) > 1e4 and out[1e-2].max() < 1e3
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
        ({"data": {"T": 5}}, r"classes\[two_input3\]: data\.T=5 must exceed"),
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
    assert sc["status"] == "ok" and sc["band_ok"] and sc["clf_bound_ok"]
    assert set(sc["final_norm_inf_per_class"]) == {"paper", "two_input3"}
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert [p.rsplit("/", 1)[-1] for p in m["sim"]["figures"]] == ["classes_ism.png"]
    with pytest.raises(AttributeError, match="network.plant is defined for one class"):
        res.network.plant  # noqa: B018 - the property raises
    assert len(res.blocks) == 2 and res.network.class_view(1).n_subsystems == 20
