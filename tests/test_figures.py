"""Section V figures are drawn from the streamed chunks (PNG and PDF)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.dictionary import Dictionary
from ddism_lab.figures import ChunkCollector, make_figures
from ddism_lab.network import Network
from ddism_lab.plant import paper_plant_spec
from ddism_lab.recorders.base import SimChunk
from ddism_lab.simulate import simulate
from ddism_lab.topology import line


def _paper_block(N: int) -> DesignBlock:
    """The paper's fully connected design (Section V-A) for every subsystem."""
    d = Dictionary.paper_extended()
    block = DesignBlock.empty(np.arange(N), 2, 1, d.n_features)
    K = np.array([-64.2573, -16.2470, -1, -1, 0, 0, -1, 0, -1])
    A = np.zeros((2, 9))
    A[0, [0, 1]] = 1.0
    A[1, [2, 3, 6, 8]] = 1.0
    block.K[:] = K
    block.F[:] = A + np.array([[0.0], [1.0]]) @ K[None]
    block.C[:] = [[1.0, 1.0]]
    block.B_hat[:] = [[0.0], [1.0]]
    block.P[:] = [[15.0904, 3.5319], [3.5319, 0.9630]]
    block.scalars["Theta"][:] = 20.1
    return block


def _chunk(scenario: str, k0: int, K: int, *, sigma: float) -> SimChunk:
    t = (k0 + np.arange(K)) * 1e-3
    x = np.stack([np.exp(-t)[:, None] * np.ones((1, 3)), -np.exp(-2 * t)[:, None] * np.ones(3)], 2)
    return SimChunk(
        scenario=scenario,
        t=t,
        step=k0 + np.arange(K),
        index=np.array([0, 10, 19]),
        x=x,
        sigma=np.full((K, 3, 1), sigma),
        u=np.zeros((K, 3, 1)),
        aggregates={"V": 10 * np.exp(-2 * t), "norm_x": np.exp(-t), "max_abs_sigma": np.zeros(K)},
    )


def test_collector_concatenates_in_arrival_order():
    col = ChunkCollector()
    for k0 in (0, 5, 10):
        col(_chunk("ism", k0, 5, sigma=1e-3))
    col(_chunk("iss_only", 0, 4, sigma=0.0))
    traj = col.trajectory("ism")
    assert col.scenarios == ["ism", "iss_only"]
    assert traj.step.tolist() == list(range(15)) and traj.x.shape == (15, 3, 2)
    assert traj.aggregates["V"].shape == (15,)
    with pytest.raises(KeyError, match="no chunks recorded for scenario 'fig6'"):
        col.trajectory("fig6")


def test_make_figures_writes_png_and_pdf(tmp_path: Path):
    col = ChunkCollector()
    col(_chunk("fig3_iss_only", 0, 50, sigma=0.0))
    col(_chunk("fig4_ism", 0, 50, sigma=2e-3))
    metrics = {
        "fig3_iss_only": {"controller": "iss_only", "x0_box": [-1.0, 1.0], "N": 1000},
        "fig4_ism": {
            "controller": "ism",
            "x0_box": [-5e5, 5e5],
            "N": 1000,
            "kappa": 0.5,
            "clf_floor": 1e-3,
            "sigma_band": 4.01e-3,
        },
    }
    paths = make_figures(col, tmp_path / "figures", metrics=metrics, network_name="fully_connected")
    names = sorted(p.name for p in paths)
    assert names == sorted(
        f"{stem}.{ext}"
        for stem in ("fig3_iss_only_states", "fig4_ism_states", "fig4_ism_sliding", "lyapunov")
        for ext in ("png", "pdf")
    )
    for p in paths:
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG" if p.suffix == ".png" else b"%PDF")


def test_figures_come_from_a_simulation_stream(tmp_path: Path):
    """Fig. 6 style: the line network under the paper's design, from [-5000, 5000]."""
    N = 20
    net = Network(paper_plant_spec(), Dictionary.paper_extended(), line(N, 0.01), np.eye(2)[::-1])
    col = ChunkCollector()
    r = simulate(
        net, _paper_block(N), scenario="fig6_ism", controller="ism", x0=5000.0, horizon=0.3,
        callbacks=[col],
    )  # fmt: skip
    traj = col.trajectory("fig6_ism")
    assert traj.t[-1] == pytest.approx(0.3) and traj.x.shape[1] == 10
    assert np.abs(traj.sigma).max() <= 1.01 * r.metrics["sigma_band"]
    paths = make_figures(
        col, tmp_path, metrics={"fig6_ism": r.metrics}, network_name="line", formats=["png"]
    )
    assert {p.name for p in paths} == {
        "fig6_ism_states.png",
        "fig6_ism_sliding.png",
        "lyapunov.png",
    }
