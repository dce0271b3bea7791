"""Config tree and validation: every experiment composes; bad values fail naming the key."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.errors import ConfigCompositionException

import ddism_lab.config as config_mod
from ddism_lab.config import ConfigError, RunSettings, validate_config
from ddism_lab.topology import TOPOLOGIES

REPO = Path(__file__).resolve().parent.parent
CONF = REPO / "conf"
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
PAPER = {
    "paper_fully_connected": ("fully_connected", 1000),
    "paper_ring": ("ring", 2000),
    "paper_binary_tree": ("binary_tree", 4095),
    "paper_star": ("star", 2000),
    "paper_line": ("line", 2000),
}


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=overrides)


def _smoke(*overrides: str) -> RunSettings:
    return validate_config(_compose(["experiment=smoke", *overrides]))


def test_schema_is_registered():
    assert ConfigStore.instance().load("schema/ddism.yaml").node is not None


def test_experiment_list_covers_the_paper():
    assert set(PAPER) | {"smoke"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_validates(experiment):
    settings = validate_config(_compose([f"experiment={experiment}"]))
    assert isinstance(settings, RunSettings)
    assert settings.experiment == experiment
    assert settings.n_features == 9 and settings.data.T > settings.n_features
    if experiment in PAPER:
        topology, N = PAPER[experiment]
        assert settings.topology["name"] == topology
        assert settings.topology["n_subsystems"] == N
        assert settings.paper["N"] == N and settings.paper["T"] == settings.data.T
        assert {"kappa", "RT_s", "MU_mbit"} <= set(settings.paper)


def test_default_run_is_a_paper_network():
    settings = validate_config(_compose([]))
    assert settings.experiment == "paper_ring" and settings.topology["n_subsystems"] == 2000
    assert settings.resume is False


@pytest.mark.parametrize(
    "option, extra",
    [
        ("grid", ["topology.n_subsystems=9"]),
        ("torus", ["topology.n_subsystems=9"]),
        ("erdos_renyi", []),
        ("small_world", []),
    ],
)
def test_every_topology_option_validates(option, extra):
    assert _smoke(f"topology={option}", *extra).topology["name"] == option


def test_edge_list_option(tmp_path):
    edges = tmp_path / "edges.csv"
    edges.write_text("i,j\n0,1\n1,2\n2,0\n")
    with pytest.raises(ConfigError, match=r"topology\.params\.path is missing"):
        _smoke("topology=edge_list", "topology.n_subsystems=3")
    s = _smoke("topology=edge_list", "topology.n_subsystems=3", f"topology.params.path={edges}")
    assert s.topology["name"] == "edge_list"


def test_every_topology_builder_has_a_config_file():
    assert set(TOPOLOGIES) <= {p.stem for p in (CONF / "topology").glob("*.yaml")}


@pytest.mark.parametrize(
    "override, key",
    [
        ("design.kappa=abc", "design.kappa"),
        ("data.T=abc", "data.T"),
        ("data.T=10.5", "data.T"),
        ("seed=x", "seed"),
        ("parallel.n_jobs=two", "parallel.n_jobs"),
        ("resume=maybe", "resume"),
    ],
)
def test_bad_types_fail_at_composition_naming_the_key(override, key):
    with pytest.raises(ConfigCompositionException) as info:
        _compose(["experiment=smoke", override])
    assert f"full_key: {key}" in str(info.value.__cause__)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["data.T=-1"], r"data\.T must be >= 2"),
        (["data.T=2", "design.max_rounds=3", "design.T_min=2"], r"data\.T=2 must exceed z_i=9"),
        (["data.T=9", "design.max_rounds=1", "design.T_min=2"], r"data\.T=9 must exceed z_i=9"),
        (["data.tau=0"], r"data\.tau must be > 0"),
        (["design.kappa=0"], r"design\.kappa must be > 0"),
        (["design.mu=-1"], r"design\.mu must be > 0"),
        (["topology.name=hypercube"], r"topology\.name='hypercube' is not a known.*small_world"),
        (["topology.n_subsystems=0"], r"topology\.n_subsystems must be >= 1"),
        (["topology.pattern=[[1,0,0]]"], r"topology\.pattern has shape \(1, 3\)"),
        (["data.excitation=chirp"], r"data\.excitation='chirp'; choose one of"),
        (["data.derivative=spline"], r"data\.derivative='spline'; choose one of"),
        (["design.formulation=dual"], r"design\.formulation='dual'; choose one of"),
        (["design.objective=min_time"], r"design\.objective='min_time'; choose one of"),
        (["ism.C=[[1,1,1]]"], r"ism\.C has shape \(1, 3\)"),
        (["parallel.n_jobs=0"], r"parallel\.n_jobs must be a positive integer or -1"),
        (["parallel.backend=mpi"], r"parallel\.backend='mpi'"),
        (["dictionary.kind=poly"], r"dictionary\.kind: unknown kind 'poly'"),
        (
            ["sim.enabled=true", "++sim.dt=0.01", "++sim.control_period=0.001"],
            r"sim\.dt=0\.01 must be <= sim\.control_period=0\.001",
        ),
    ],
)
def test_bad_values_fail_validation_naming_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        _smoke(*overrides)


def test_sim_group_checked_by_the_simulator_when_enabled():
    pytest.importorskip("ddism_lab.simulate")
    with pytest.raises(ConfigError, match=r"sim\.integrator='leapfrog'"):
        _smoke("sim.enabled=true", "++sim.integrator=leapfrog")


def test_sim_rule_holds_only_when_enabled():
    _smoke("sim.enabled=false", "++sim.dt=0.01", "++sim.control_period=0.001")
    _smoke("sim.enabled=true", "++sim.dt=0.001", "++sim.control_period=0.001")


def test_short_T_recoverable_by_algorithm1_warns(caplog):
    """T <= z_i fails round 0 only; Algorithm 1 collects again with ceil(T * 2**r) samples."""
    with caplog.at_level(logging.WARNING, logger="ddism_lab"):
        s = _smoke("data.T=9", "design.T_min=2")
    assert s.data.T == 9
    assert "Algorithm 1 will collect again" in caplog.text


def test_short_T_raised_to_z_plus_m(caplog):
    """data.T < z_i + m_i: round 0 takes design.T_min = z_i + m_i samples (logged)."""
    with caplog.at_level(logging.INFO, logger="ddism_lab"):
        s = _smoke("data.T=6")
    assert s.data.T == 6 and s.design.T_min == 9 + 1
    assert "design.T_min=10" in caplog.text


def test_validation_of_a_plain_dict_without_hydra():
    cfg = {
        "plant": {
            "f": ["x1 + x2", "x1**2"],
            "B": [[0.0], [1.0]],
            "gamma": ["0"],
            "gamma_bound": 0.0,
        },
        "dictionary": {"kind": "paper_extended"},
        "topology": {"name": "ring", "n_subsystems": 4, "weight": 0.01},
        "data": {"T": 10, "tau": 0.01},
        "design": {"kappa": 1.0, "mu": 1.0},
    }
    s = validate_config(cfg)
    assert s.kappa == 1.0 and s.parallel.n_jobs == 2 and s.n_features == 9
    # a missing key takes the schema's default, the same as conf/'s
    assert validate_config({**cfg, "design": {"mu": 1.0}}).kappa == 1.0
    with pytest.raises(ConfigError, match="plant must be a config group"):
        validate_config({k: v for k, v in cfg.items() if k != "plant"})


def test_config_errors_cover_the_builders():
    from ddism_lab.dictionary import DictionaryError
    from ddism_lab.topology import TopologyError

    for cls in (ConfigError, TopologyError, DictionaryError):
        assert issubclass(cls, config_mod.CONFIG_ERRORS)


# ------------------------------------------------------------------------------ one source
def _python_base() -> dict:
    from omegaconf import OmegaConf

    return {
        "plant": OmegaConf.to_container(OmegaConf.load(CONF / "plant" / "paper_nonlinear.yaml")),
        "dictionary": {"kind": "paper_extended"},
        "topology": {"name": "ring", "n_subsystems": 4, "weight": 0.01},
    }


@pytest.mark.parametrize(
    "group, option, attrs",
    [
        ("data", "default", ["data"]),
        ("design", "default", ["design", "kappa", "mu", "tune_kappa", "tune_samples"]),
        ("ism", "default", ["design"]),
        ("parallel", "loky", ["parallel"]),
    ],
)
def test_shipped_defaults_equal_the_python_defaults(group, option, attrs):
    """The CLI's group file and validate_config from Python (the group left out) agree."""
    from omegaconf import OmegaConf

    base = _python_base()
    python = validate_config(base)
    section = OmegaConf.to_container(OmegaConf.load(CONF / group / f"{option}.yaml"))
    if group == "ism":
        section = {k: v for k, v in section.items() if k != "boundary_layer"} | {
            "boundary_layer": 0.0
        }
    cli = validate_config({**base, group: section})
    for attr in attrs:
        assert getattr(cli, attr) == getattr(python, attr), (group, attr)


def test_cli_and_python_paths_agree_on_the_whole_settings():
    """Composed through Hydra (the CLI) or written as a plain dict (Python): same settings."""
    cfg = _compose(["experiment=smoke"])
    cli = validate_config(cfg)
    plain = config_mod.to_plain(cfg)
    python = validate_config(
        {k: plain[k] for k in ("plant", "dictionary", "topology", "sim", "experiment_name")}
        | {"parallel": {"n_jobs": 1, "progress": False}, "paper": {}}
    )
    for attr in ("data", "design", "kappa", "mu", "parallel", "plant_spec", "n_features",
                 "experiment", "seed", "sim_settings"):
        assert getattr(cli, attr) == getattr(python, attr), attr
    assert python.design.iss.interface == "direct"  # the CLI's default, also from Python
    assert cli.sim["enabled"] is True and python.sim["enabled"] is True
    assert cli.interconnection == python.interconnection


def test_settings_hold_the_built_objects():
    s = _smoke()
    assert s.plant_spec.n_states == 2 and s.dictionary_spec.n_features == s.n_features
    assert s.interconnection.n_subsystems == 8
    assert s.sim_settings is not None and s.sim["enabled"] == s.sim_settings.enabled
    assert s.memory.total > 0
    with pytest.raises(AttributeError):
        s.seed = 3  # frozen


def test_parallel_schema_is_the_settings():
    from dataclasses import fields

    assert [f.name for f in fields(config_mod.ParallelConf)] == [
        f.name for f in fields(config_mod.ParallelSettings)
    ]
    assert config_mod.ParallelConf().n_jobs == config_mod.ParallelSettings().n_jobs


def test_one_exception_module():
    from ddism_lab import errors
    from ddism_lab.data import DataError
    from ddism_lab.design.ism import ISMSettingsError
    from ddism_lab.design.iss import ISSSettingsError
    from ddism_lab.dictionary import DictionaryError
    from ddism_lab.expressions import ExpressionError
    from ddism_lab.plant import PlantError

    for cls in (DataError, ISMSettingsError, ISSSettingsError, DictionaryError, ExpressionError,
                PlantError, ConfigError):
        assert cls is getattr(errors, cls.__name__)
        assert issubclass(cls, errors.ConfigurationError)
    assert errors.ConfigurationError in config_mod.CONFIG_ERRORS
