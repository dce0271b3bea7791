"""End to end: a smoke run's run.mcap / run.rrd hold exactly what the simulator streamed, and
the logger choice never changes the simulation."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose
from test_recorders import _mcap_by_topic

from ddism_lab.figures import ChunkCollector
from ddism_lab.pipeline import design_table, network_summary, run
from ddism_lab.recorders import make_recorder
from ddism_lab.recorders.mcap_recorder import DESIGN_TOPIC, state_topic
from ddism_lab.recorders.recovery import read_rrd, rrd_scalars
from ddism_lab.simulate import simulate_from_config

SMOKE = ["experiment=smoke", "sim.figures=false"]


@pytest.fixture(scope="module")
def smoke_design():
    cfg = compose([*SMOKE, "sim.enabled=false"])
    return cfg, run(cfg)


@pytest.mark.parametrize("encoding", ["json", "cdr"])
def test_files_hold_exactly_the_simulated_arrays(smoke_design, tmp_path, encoding):
    """Every MCAP message decodes with its own schema (JSON validated against it, CDR through
    mcap-ros2-support, the simulator's real aggregate names) and equals what was simulated."""
    cfg, res = smoke_design
    sim_cfg = compose(SMOKE).sim
    collector = ChunkCollector()
    table = design_table(res.block, res.certificate)
    logger = {"kind": "all", "mcap": {"encoding": encoding}}
    with make_recorder(logger, out_dir=tmp_path, run_id="e2e", config={}) as rec:
        rec.log_design(table, network_summary(res.network, res.certificate))
        simulate_from_config(
            res.network, res.block, res.certificate, sim_cfg, seed=0, callbacks=[collector, rec]
        )
    by = _mcap_by_topic(tmp_path / "run.mcap")
    frames = read_rrd(tmp_path / "run.rrd")
    assert sorted(collector.scenarios) == ["ism", "iss_only"]  # parallel scenarios: any order
    for sc in collector.scenarios:
        tr = collector.trajectory(sc)
        for r, i in enumerate(tr.index):
            rows = by[state_topic(sc, int(i))]
            assert np.array_equal([d["t"] for d in rows], tr.t)
            got = np.array([[d[f"x{k + 1}"] for k in range(tr.x.shape[2])] for d in rows])
            assert np.array_equal(got, tr.x[:, r, :])
            assert np.array_equal([d["sigma1"] for d in rows], tr.sigma[:, r, 0])
            assert np.array_equal([d["u1"] for d in rows], tr.u[:, r, 0])
            assert np.array_equal(rrd_scalars(frames[f"/{sc}/subsystem/{i}/state"]), tr.x[:, r, :])
            assert np.array_equal(
                rrd_scalars(frames[f"/{sc}/subsystem/{i}/sigma"]), tr.sigma[:, r, :]
            )
        summary = by[f"/{sc}/network/summary"]
        assert np.array_equal([d["t"] for d in summary], tr.t)
        assert len(summary) == len(tr.t) and tr.aggregates
        for key, values in tr.aggregates.items():  # the original names, also through CDR
            got = np.array([np.nan if d[key] is None else d[key] for d in summary])
            assert np.array_equal(got, values, equal_nan=True), key
    design = by[DESIGN_TOPIC]
    for key in ("alpha1", "rho", "Theta"):
        assert np.array_equal([d[key] for d in design], res.block.scalars[key])
        assert np.array_equal(rrd_scalars(frames[f"/design/{key}"])[:, 0], res.block.scalars[key])


def test_logger_choice_never_changes_the_simulation(tmp_path):
    sims = {}
    for kind in ("none", "rerun", "mcap", "all"):
        res = run(compose([*SMOKE, f"logger={kind}"]), out_dir=tmp_path / kind)
        sims[kind] = res.metrics["sim"]["scenarios"]
        assert (tmp_path / kind / "run.rrd").exists() == (kind in ("rerun", "all"))
        assert (tmp_path / kind / "run.mcap").exists() == (kind in ("mcap", "all"))
    keys = (
        "final_norm_inf",
        "V0",
        "V_final",
        "max_abs_sigma",
        "rms_last_second",
        "control_effort",
        "steps",
    )
    for kind in ("rerun", "mcap", "all"):
        for sc, m in sims["none"].items():
            assert {k: sims[kind][sc][k] for k in keys} == {k: m[k] for k in keys}, (kind, sc)
