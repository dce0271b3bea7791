"""Validation of the composed Hydra config into frozen settings objects.

Every check runs before any work starts and names the offending key and the fix
(e.g. ``design.kappa must be a number > 0, got 'abc'``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddism_lab.data import CollectionSettings, DataError
from ddism_lab.design.algorithm import DesignSettings
from ddism_lab.design.ism import ISMSettings, ISMSettingsError
from ddism_lab.design.iss import ISSSettings, ISSSettingsError
from ddism_lab.design.verify import VerifySettings

__all__ = ["ConfigError", "RunSettings", "ParallelSettings", "validate_config", "to_plain"]


class ConfigError(ValueError):
    """A config value is wrong; the message names the key and how to fix it."""


BACKENDS = ("loky", "threading", "sequential", "dask")


@dataclass(frozen=True)
class ParallelSettings:
    """How shards are executed (the ``parallel`` config group)."""

    backend: str = "loky"
    n_jobs: int = 2
    shard_size: int | None = None
    address: str | None = None
    progress: bool = True


@dataclass(frozen=True)
class RunSettings:
    """Everything a run needs, validated."""

    seed: int
    plant: dict
    dictionary: dict
    topology: dict
    data: CollectionSettings
    design: DesignSettings
    kappa: float
    mu: float
    parallel: ParallelSettings
    sim: dict = field(default_factory=dict)
    logger: dict = field(default_factory=dict)
    experiment: str = "custom"
    paper: dict = field(default_factory=dict)


def to_plain(cfg: Any) -> Any:
    """DictConfig/ListConfig -> plain dict/list (resolved); plain data passes through."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, DictConfig | ListConfig):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return cfg


def _num(
    section: Mapping,
    key: str,
    where: str,
    *,
    positive: bool = False,
    integer: bool = False,
    minimum: float | None = None,
    default: Any = None,
) -> Any:
    if key not in section:
        if default is not None:
            return default
        raise ConfigError(f"{where}.{key} is missing")
    v = section[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{where}.{key} must be a number, got {v!r}")
    if integer and (not float(v).is_integer()):
        raise ConfigError(f"{where}.{key} must be an integer, got {v!r}")
    if not np.isfinite(v):
        raise ConfigError(f"{where}.{key} must be finite, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{where}.{key} must be > 0, got {v!r}")
    if minimum is not None and v < minimum:
        raise ConfigError(f"{where}.{key} must be >= {minimum}, got {v!r}")
    return int(v) if integer else float(v)


def _section(cfg: Mapping, key: str) -> dict:
    sec = cfg.get(key)
    if sec is None:
        return {}
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{key} must be a mapping, got {sec!r}")
    return dict(sec)


def validate_config(cfg: Any) -> RunSettings:
    """Check the composed config and build the settings objects.

    Parameters
    ----------
    cfg : DictConfig or dict
        The composed config.

    Returns
    -------
    RunSettings

    Raises
    ------
    ConfigError
        Naming the key, the bad value and the fix.
    """
    cfg = to_plain(cfg)
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the config must be a mapping, got {type(cfg).__name__}")
    seed = _num(cfg, "seed", "<root>", integer=True, minimum=0, default=0)
    data = _section(cfg, "data")
    design = _section(cfg, "design")
    ism = _section(cfg, "ism")
    par = _section(cfg, "parallel")
    topo = _section(cfg, "topology")
    for name, sec in (("plant", cfg.get("plant")), ("dictionary", cfg.get("dictionary"))):
        if not isinstance(sec, Mapping):
            raise ConfigError(f"{name} must be a config group (e.g. {name}=paper_...), got {sec!r}")
    if "name" not in topo:
        raise ConfigError("topology.name is missing; choose a topology, e.g. topology=ring")
    _num(topo, "n_subsystems", "topology", integer=True, minimum=1)
    _num(topo, "weight", "topology")
    try:
        data_s = CollectionSettings(
            T=_num(data, "T", "data", integer=True, minimum=2),
            tau=_num(data, "tau", "data", positive=True),
            excitation=str(data.get("excitation", "uniform")),
            amplitude=_num(data, "amplitude", "data", minimum=0, default=100.0),
            x0_amplitude=_num(data, "x0_amplitude", "data", minimum=0, default=3.0),
            internal_input=str(data.get("internal_input", "random")),
            internal_amplitude=_num(data, "internal_amplitude", "data", minimum=0, default=1.0),
            derivative=str(data.get("derivative", "exact")),
            substeps=_num(data, "substeps", "data", integer=True, minimum=1, default=10),
            prbs_hold=_num(data, "prbs_hold", "data", integer=True, minimum=1, default=1),
        )
        iss = ISSSettings(
            formulation=str(design.get("formulation", "eliminated")),
            objective=str(design.get("objective", "max_alpha1")),
            lmi_margin=_num(design, "lmi_margin", "design", positive=True, default=1e-6),
            cond_cap=_num(design, "cond_cap", "design", positive=True, default=100.0),
            rank_tol=_num(design, "rank_tol", "design", positive=True, default=1e-13),
            residual_tol=_num(design, "residual_tol", "design", positive=True, default=1e-6),
            max_iter=_num(design, "max_iter", "design", integer=True, minimum=1, default=200),
            interface=str(design.get("interface", "cvxpy")),
        )
        C = ism.get("C")
        ism_s = ISMSettings(
            c_rule=str(ism.get("c_rule", "fixed")),
            C=None if C is None else tuple(tuple(float(v) for v in row) for row in C),
            theta_margin=_num(ism, "theta_margin", "ism", positive=True, default=0.005),
            boundary_layer=_num(ism, "boundary_layer", "ism", minimum=0, default=0.0),
        )
    except (DataError, ISSSettingsError, ISMSettingsError) as exc:
        raise ConfigError(str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"bad value in the config: {exc}") from None
    design_s = DesignSettings(
        iss=iss,
        ism=ism_s,
        verify=VerifySettings(eq_tol=_num(design, "eq_tol", "design", positive=True, default=1e-6)),
        max_rounds=_num(design, "max_rounds", "design", integer=True, minimum=1, default=3),
        T_growth=_num(design, "T_growth", "design", minimum=1.0, default=2.0),
    )
    kappa = _num(design, "kappa", "design", positive=True)
    mu = _num(design, "mu", "design", positive=True)
    backend = str(par.get("backend", "loky"))
    if backend not in BACKENDS:
        raise ConfigError(f"parallel.backend={backend!r}; choose one of {BACKENDS}")
    shard = par.get("shard_size")
    if shard is not None:
        shard = _num(par, "shard_size", "parallel", integer=True, minimum=1)
    par_s = ParallelSettings(
        backend=backend,
        n_jobs=_num(par, "n_jobs", "parallel", integer=True, default=2),
        shard_size=shard,
        address=par.get("address"),
        progress=bool(par.get("progress", True)),
    )
    if par_s.n_jobs == 0:
        raise ConfigError("parallel.n_jobs must be a positive integer or -1 (all cores), got 0")
    return RunSettings(
        seed=seed,
        plant=dict(cfg["plant"]),
        dictionary=dict(cfg["dictionary"]),
        topology=topo,
        data=data_s,
        design=design_s,
        kappa=kappa,
        mu=mu,
        parallel=par_s,
        sim=_section(cfg, "sim"),
        logger=_section(cfg, "logger"),
        experiment=str(cfg.get("experiment_name", "custom")),
        paper=_section(cfg, "paper"),
    )
