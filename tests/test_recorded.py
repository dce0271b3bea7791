"""Recorded data (issue 16): format, readers, round trip, bad data, data_request, MCAP."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import REPO, compose

from ddism_lab.config import CONFIG_ERRORS
from ddism_lab.recorded import RecordedDataError, check_columns
from ddism_lab.recorded.source import derive_w

N = 12
#: a small network written as config strings (not the paper's plant): a damped pendulum-like
#: subsystem with a cubic term, ring of N, the polynomial dictionary of degree 3
PLANT = [
    "plant.name=user_cubic",
    "plant.f=['x2','-x1 - 0.5*x2 + 0.3*x1**3']",
    "plant.B=[[0.0],[1.0]]",
    "plant.gamma=['2*sin(10*t)']",
    "plant.gamma_bound=2.0",
    "dictionary=polynomial",
    "dictionary.degree=3",
]
BASE = [
    "experiment=smoke",
    f"topology.n_subsystems={N}",
    "sim.enabled=false",
    "parallel.n_jobs=1",
    "parallel.progress=false",
    "design.max_rounds=1",
    "data.T=20",
    "ism.C=[[1.0,1.0]]",
]
ARRAYS = ("P", "K", "F", "B_hat", "C", "status", "verified", "T", "round")


def _run(out: Path | None, *extra: str):
    from ddism_lab.pipeline import run

    return run(compose([*BASE, *PLANT, *extra]), out_dir=out)


def _same_design(a, b) -> None:
    for k in ARRAYS:
        x, y = getattr(a.block, k), getattr(b.block, k)
        assert np.array_equal(x, y, equal_nan=True), k
    for k, v in a.block.scalars.items():
        if k != "held_bytes":
            assert np.array_equal(v, b.block.scalars[k], equal_nan=True), k
    assert a.block.messages == b.block.messages


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A plant run with exact derivative samples, exported (the default settings)."""
    out = tmp_path_factory.mktemp("plant")
    res = _run(out, "data.export=true")
    assert res.metrics["n_certified"] == N
    return res, out / "data.parquet"


@pytest.fixture(scope="module")
def exported_fwd(tmp_path_factory):
    """A plant run with forward differences (no derivative columns in the file)."""
    out = tmp_path_factory.mktemp("plant_fwd")
    extra = ("data.derivative=forward", "design.residual_tol=1e-1", "design.eq_tol=1e-4")
    res = _run(out, "data.export=true", *extra)
    return res, out / "data.parquet", extra


def test_export_has_the_documented_columns(exported):
    import pyarrow.parquet as pq

    _, path = exported
    tab = pq.read_table(path)
    cols = check_columns(tab.column_names, 2, 1, str(path))
    assert cols.has_dx and cols.q == 2  # ring: one sender with n = 2 states
    df = tab.to_pandas()
    assert set(df["experiment"]) == {"excited", "zero_input"}
    assert (df.loc[df["experiment"] == "zero_input", "u1"] == 0).all()
    assert df.groupby(["subsystem", "experiment"]).size().eq(20).all()
    meta = json.loads(tab.schema.metadata[b"ddism_lab"])
    assert meta["format"] == 1 and meta["n"] == 2 and meta["N"] == N


def test_round_trip_is_bit_for_bit(exported, tmp_path):
    a, path = exported
    b = _run(
        tmp_path, "data.source=recorded", f"data.path={path}", "data.export=true",
        "design.max_rounds=5",
    )  # fmt: skip
    _same_design(a, b)
    assert len(b.metrics["rounds"]) == 1  # recorded data: no second collection round
    assert b.metrics["recorded"]["n_requested"] == 0
    assert (tmp_path / "data_request.csv").read_text().startswith("subsystem,status")
    # the same numbers whatever the shards
    _same_design(
        a, _run(None, "data.source=recorded", f"data.path={path}", "parallel.shard_size=5")
    )
    # a recorded run exports the data it designed from
    assert pd.read_parquet(tmp_path / "data.parquet").equals(pd.read_parquet(path))


def test_round_trip_with_an_estimator_and_csv(exported_fwd, tmp_path):
    a, path, extra = exported_fwd
    b = _run(None, "data.source=recorded", f"data.path={path}", *extra)
    _same_design(a, b)
    # the same data as a hand-made CSV (17 significant digits round-trip float64 exactly):
    # no round column, empty inputs in the zero-input rows, subsystems in another order,
    # zero-input rows first, columns in another order
    df = pd.read_parquet(path).drop(columns=["round"])
    df["u1"] = df["u1"].where(df["experiment"] == "excited")
    df = df.sort_values(["experiment", "subsystem"], ascending=[False, False], kind="stable")
    csv = tmp_path / "data.csv"
    df[df.columns[::-1]].to_csv(csv, index=False, float_format="%.17g")
    c = _run(None, "data.source=recorded", f"data.path={csv}", *extra)
    _same_design(a, c)


def _bad_file(path: Path, out: Path) -> Path:
    """One bad-data case per subsystem 1..8; 0 and 9..11 stay good."""
    df = pd.read_parquet(path)
    df = df[df["subsystem"] != 1]  # 1: missing subsystem
    df = df[~((df["subsystem"] == 2) & (df["experiment"] == "zero_input"))]  # 2: experiment
    df = df.reset_index(drop=True)
    exc, zero = df["experiment"] == "excited", df["experiment"] == "zero_input"
    df.loc[(df["subsystem"] == 3) & zero, "x1"] += 0.5  # 3: not the same initial state
    rows = df.index[(df["subsystem"] == 4) & exc]
    df.loc[rows[5], "t"] = df.loc[rows[3], "t"]  # 4: non-increasing time stamps
    rows = df.index[(df["subsystem"] == 5) & exc]
    df.loc[rows[7], "x2"] = np.nan  # 5: NaN
    df.loc[(df["subsystem"] == 7) & zero, "u1"] = 1.0  # 7: input in the zero-input run
    df["w3"] = np.where(df["subsystem"] == 8, 0.3, np.nan)  # 8: w wider than its senders
    keep = df.groupby(["subsystem", "experiment"]).cumcount() < 6
    df = df[(df["subsystem"] != 6) | keep]  # 6: too few samples
    bad = out / "bad.parquet"
    df.to_parquet(bad, index=False)
    return bad


def test_bad_data_are_statuses_naming_the_subsystem_and_the_fix(exported, tmp_path):
    a, path = exported
    bad = _bad_file(path, tmp_path)
    b = _run(tmp_path / "run", "data.source=recorded", f"data.path={bad}")
    msg = b.block.messages
    expect = {
        1: "no rows",
        2: "experiment zero_input missing",
        3: "start from different states",
        4: "time stamps not increasing",
        5: "NaN/inf in x2",
        6: "Lemma 1 needs T >= z_i + m_i",
        7: "zero_input has |u| up to 1",
        8: "w has 3 columns but the topology gives it 1 sender(s)",
    }
    for i, text in expect.items():
        assert msg[i].startswith(f"subsystem {i}: ") and text in msg[i], (i, msg[i])
        assert not b.block.ok[i]
    labels = {i: b.block.status[i] for i in expect}
    assert labels[6] == 2 and all(labels[i] == 1 for i in expect if i != 6)  # not rich/invalid
    good = [0, 9, 10, 11]
    assert b.block.ok[good].all()
    for k in ("P", "K", "C"):  # the good subsystems get the same design as from clean data
        assert np.array_equal(getattr(a.block, k)[good], getattr(b.block, k)[good])
    # Algorithm 1 cannot collect again: data_request.csv says what to record next
    req = pd.read_csv(tmp_path / "run" / "data_request.csv")
    assert req["subsystem"].tolist() == sorted(expect)
    assert (req["experiments"] == "excited+zero_input").all() and (req["round"] == 1).all()
    assert (req["samples"] >= 10).all()
    assert req.loc[req["subsystem"] == 6, "samples"].item() >= 10  # z + m = 10
    assert "start from different states" in req.loc[req["subsystem"] == 3, "reason"].item()
    # ... the experimenter records them (round 1); a second run with both files continues
    new = pd.read_parquet(path)
    new = new[new["subsystem"].isin(req["subsystem"])].assign(round=1)
    new_path = tmp_path / "round1.csv"
    new.to_csv(new_path, index=False, float_format="%.17g")
    c = _run(tmp_path / "run2", "data.source=recorded", f"data.path=[{bad},{new_path}]")
    assert c.certificate.certified and c.block.ok.all()
    assert c.block.round[sorted(expect)].tolist() == [1] * len(expect)
    assert np.array_equal(c.block.K, a.block.K)
    assert pd.read_csv(tmp_path / "run2" / "data_request.csv").empty


def test_x0_tolerance_is_configurable(exported, tmp_path):
    _, path = exported
    df = pd.read_parquet(path)
    df.loc[(df["subsystem"] == 0) & (df["experiment"] == "zero_input"), "x2"] += 1e-4
    p = tmp_path / "x0.parquet"
    df.to_parquet(p, index=False)
    strict = _run(None, "data.source=recorded", f"data.path={p}")
    assert "start from different states" in strict.block.messages[0]
    loose = _run(None, "data.source=recorded", f"data.path={p}", "data.x0_tol=1e-3")
    assert "start from different states" not in loose.block.messages[0]


def test_irregular_sampling_and_inf_with_an_estimator(exported_fwd, tmp_path):
    _, path, extra = exported_fwd
    df = pd.read_parquet(path)
    rows = df.index[(df["subsystem"] == 2) & (df["experiment"] == "excited")]
    df.loc[rows[4], "t"] += 0.3 * 0.01  # data.tau = 0.01
    rows = df.index[(df["subsystem"] == 3) & (df["experiment"] == "zero_input")]
    df.loc[rows[2], "w1"] = np.inf
    p = tmp_path / "irregular.parquet"
    df.to_parquet(p, index=False)
    b = _run(None, "data.source=recorded", f"data.path={p}", *extra)
    assert "samples spaced" in b.block.messages[2] and "data.tau=0.01" in b.block.messages[2]
    assert "NaN/inf in w1" in b.block.messages[3]
    assert b.block.status[2] == 1 and b.block.status[3] == 1


@pytest.mark.parametrize(
    ("edit", "text"),
    [
        (lambda df: df.drop(columns=["x2"]), "1 state column(s) x1..x1 but the plant has n=2"),
        (lambda df: df.assign(x3=0.0), "3 state column(s) x1..x3 but the plant has n=2"),
        (lambda df: df.assign(u2=0.0), "but the plant has m=1 inputs"),
        (lambda df: df.drop(columns=["t"]), "missing column(s) ['t']"),
        (lambda df: df.assign(subsystem=df["subsystem"] + 5), f"N={N} subsystems"),
        (lambda df: df.replace({"experiment": {"zero_input": "free"}}), "labels ['free']"),
        (lambda df: df.drop(columns=["dx1", "dx2", "dx1_lo", "dx2_lo"]), "set data.derivative"),
        (lambda df: df.drop(columns=["w1"]), "columns w<k> must be numbered 1..1"),
    ],
)
def test_unusable_files_are_one_line_config_errors(exported, tmp_path, edit, text):
    _, path = exported
    p = tmp_path / "bad.parquet"
    edit(pd.read_parquet(path)).to_parquet(p, index=False)
    with pytest.raises(RecordedDataError) as err:
        _run(None, "data.source=recorded", f"data.path={p}")
    assert text in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, CONFIG_ERRORS)  # the CLI prints it as a config error


def test_time_units_and_missing_files(exported_fwd, tmp_path):
    _, path, extra = exported_fwd
    df = pd.read_parquet(path)
    df["t"] *= 1000.0  # milliseconds
    p = tmp_path / "ms.parquet"
    df.to_parquet(p, index=False)
    with pytest.raises(RecordedDataError, match="write t in seconds"):
        _run(None, "data.source=recorded", f"data.path={p}", *extra)
    with pytest.raises(RecordedDataError, match="does not exist"):
        _run(None, "data.source=recorded", f"data.path={tmp_path / 'nope.parquet'}")
    with pytest.raises(CONFIG_ERRORS, match="data.source"):
        _run(None, "data.source=recorded")
    for name in ("junk.parquet", "junk.mcap", "junk.csv"):
        (tmp_path / name).write_bytes(b"\x00junk\x01")
        with pytest.raises(RecordedDataError, match=f"{name}"):
            _run(None, "data.source=recorded", f"data.path={tmp_path / name}")


def _write_mcap(df: pd.DataFrame, path: Path, encoding: str, per_experiment: bool = True) -> None:
    msgs = []
    for (i, exp), g in df.groupby(["subsystem", "experiment"], sort=True):
        for _, row in g.iterrows():
            msgs.append(
                (
                    f"/lab/node{i}/{exp}" if per_experiment else f"/lab/node{i}",
                    {
                        **({} if per_experiment else {"experiment": exp}),
                        "t": float(row["t"]),
                        "x": [float(row["x1"]), float(row["x2"])],
                        "u": [float(row["u1"])],
                        "w": [float(row["w1"]), float(row["w2"])],
                    },
                )
            )
    with open(path, "wb") as fh:
        if encoding == "json":
            from mcap.writer import Writer

            w = Writer(fh)
            w.start()
            sid = w.register_schema("Sample", "jsonschema", b'{"type": "object"}')
            chans: dict = {}
            for k, (topic, m) in enumerate(msgs):
                if topic not in chans:
                    chans[topic] = w.register_channel(topic, "json", sid)
                w.add_message(chans[topic], k, json.dumps(m).encode(), k)
            w.finish()
        else:
            from mcap_ros2.writer import Writer as Ros2Writer

            w = Ros2Writer(fh)
            schema = w.register_msgdef(
                "lab_msgs/msg/Sample", "float64 t\nfloat64[] x\nfloat64[] u\nfloat64[] w"
            )
            for k, (topic, m) in enumerate(msgs):
                w.write_message(topic, schema, m, log_time=k)
            w.finish()


@pytest.mark.parametrize("encoding", ["json", "cdr"])
def test_mcap_input_gives_the_same_design(exported_fwd, tmp_path, encoding):
    a, path, extra = exported_fwd
    df = pd.read_parquet(path)
    df = df[df["subsystem"] < 4]  # a small recording; the others are missing (a status)
    p = tmp_path / f"lab_{encoding}.mcap"
    _write_mcap(df, p, encoding)
    b = _run(
        None,
        "data.source=recorded",
        f"data.path={p}",
        "data.mcap={pattern:'/lab/node{i}/{experiment}'}",
        *extra,
    )
    for k in ("P", "K", "C", "B_hat"):
        assert np.array_equal(getattr(a.block, k)[:4], getattr(b.block, k)[:4]), k
    assert all("no rows" in m for m in b.block.messages[4:])


def test_mcap_topic_per_subsystem_with_the_experiment_in_a_field(exported_fwd, tmp_path):
    from ddism_lab.recorded import read_mcap

    _, path, _ = exported_fwd
    df = pd.read_parquet(path)
    df = df[df["subsystem"] < 2]
    p = tmp_path / "lab.mcap"
    _write_mcap(df, p, "json", per_experiment=False)
    tab = read_mcap(p, {"pattern": "/lab/node{i}"}).to_pandas()
    assert len(tab) == len(df) and set(tab["experiment"]) == {"excited", "zero_input"}
    cols = ["subsystem", "experiment", "t", "x1", "x2", "u1", "w1", "w2"]
    assert np.array_equal(tab[cols].to_numpy(), df[cols].to_numpy())


def test_mcap_config_block_is_checked(tmp_path):
    from ddism_lab.recorded.readers import parse_mcap_config

    with pytest.raises(RecordedDataError, match="unknown key"):
        parse_mcap_config({"patern": "/x{i}"})
    with pytest.raises(RecordedDataError, match="must contain"):
        parse_mcap_config({"pattern": "/x"})
    conf = parse_mcap_config({"topics": {"/arm": [3, "excited"]}})
    assert conf["topics"]["/arm"] == (3, "excited")


def test_w_follows_from_the_senders_states():
    from ddism_lab.network import build_network

    net = build_network(
        {"f": ["x2", "-x1"], "B": [[0.0], [1.0]], "gamma": ["0"], "gamma_bound": 0.0},
        {"kind": "polynomial", "degree": 1},
        {"name": "ring", "n_subsystems": 3, "weight": 0.1},
    )
    rng = np.random.default_rng(0)
    rows = []
    for exp in ("excited", "zero_input"):
        for i in range(3):
            for k in range(4):
                rows.append({"subsystem": i, "experiment": exp, "t": 0.01 * k})
    df = pd.DataFrame(rows)
    df[["x1", "x2"]] = rng.standard_normal((len(df), 2))
    out, q = derive_w(df.copy(), net, 2)
    ic = net.interconnection
    assert q == 2 * int(np.diff(ic.indptr).max())
    for r in range(len(df)):
        i, exp, t = df.loc[r, ["subsystem", "experiment", "t"]]
        senders = ic.indices[ic.indptr[i] : ic.indptr[i + 1]]
        want = np.concatenate(
            [
                df.loc[
                    (df.subsystem == j) & (df.experiment == exp) & (df.t == t), ["x1", "x2"]
                ].to_numpy()[0]
                for j in senders
            ]
        )
        assert np.array_equal(out.loc[r, [f"w{c + 1}" for c in range(want.size)]], want)


def test_example_data_set_designs_with_the_robust_variant():
    """The committed noisy example (no derivative columns) through the recorded experiment."""
    path = REPO / "examples" / "data" / "ring50_noisy.parquet"
    assert path.exists(), "run experiments/make_recorded_example.py"
    from ddism_lab.pipeline import run

    res = run(compose(["experiment=recorded_ring", "parallel.progress=false", "parallel.n_jobs=1"]))
    m = res.metrics
    assert m["recorded"]["measured_derivatives"] is False
    assert m["N"] == 50 and m["certified"], m["composition_message"]
    # the noise-aware gain: Theta_i carries the predicted mismatch over the ISM box
    assert (res.block.scalars["Theta"][res.block.ok] > 2.0 * 1.005).all()


def test_without_w_columns_w_follows_from_the_rows_of_the_senders(exported, tmp_path):
    """The plant collector injects w, so deriving it from the senders is inconsistent here:
    the run must still finish with a status per subsystem (the data equations fail)."""
    _, path = exported
    p = tmp_path / "no_w.parquet"
    pd.read_parquet(path).drop(columns=["w1", "w2"]).to_parquet(p, index=False)
    b = _run(tmp_path / "run", "data.source=recorded", f"data.path={p}")
    assert b.metrics["recorded"]["w"] == "derived from the senders' states"
    assert len(b.block.messages) == N and not b.certificate.certified
    assert (tmp_path / "run" / "data_request.csv").exists()


def test_networks_of_several_classes_are_refused_in_one_line():
    from ddism_lab.pipeline import run

    cfg = compose(["experiment=mixed_ring", "sim.enabled=false", "data.export=true"])
    with pytest.raises(RecordedDataError, match="one subsystem class"):
        run(cfg)


def test_data_request_for_binding_and_not_rich_subsystems():
    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.design.status import Status
    from ddism_lab.recorded import data_request

    b = DesignBlock.empty(np.arange(4), 2, 1, 9)
    b.status[:], b.verified[:], b.T[:] = int(Status.CERTIFIED), True, 10

    class Cert:
        certified = False
        Xi = np.array([-1.0, 0.2, -0.5, 0.0])

    rows = data_request(b, Cert, z=9, m=1, margins=(0, 1), T_growth=2.0)
    assert [r["subsystem"] for r in rows] == [1, 3]  # all verified: the binding ones
    assert "binds the small-gain test" in rows[0]["reason"] and rows[0]["samples"] == 11
    b.status[2], b.verified[2] = int(Status.DATA_NOT_RICH), False
    rows = data_request(b, Cert, z=9, m=1, margins=(0, 1), T_growth=2.0)
    assert [r["subsystem"] for r in rows] == [2]
    assert rows[0]["T_design"] == 20 and rows[0]["samples"] == 21 and rows[0]["round"] == 1


def test_tune_kappa_uses_the_recorded_data(exported, monkeypatch):
    import ddism_lab.network_design as nd

    def no_collection(*args, **kwargs):
        raise AssertionError("recorded runs must not collect")

    monkeypatch.setattr(nd, "collect_trajectories", no_collection)
    _, path = exported
    b = _run(None, "data.source=recorded", f"data.path={path}", "design.tune_kappa=true")
    assert np.isfinite(b.metrics["tuning"]["kappa_min"])
