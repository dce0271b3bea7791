"""The config tree's location and its structured-config schemas (Hydra's ConfigStore).

The dataclass schemas below are registered as ``schema/ddism`` so that Hydra checks every value's
type while composing; their fields and defaults come from the settings classes of the stages
(:class:`~ddism_lab.data.CollectionSettings`, :class:`~ddism_lab.design.algorithm.DesignSettings`,
...), so schema and settings cannot drift. :mod:`ddism_lab.config` validates ranges and
cross-field rules and re-exports every name here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddism_lab.data import CollectionSettings

log = logging.getLogger("ddism_lab")

_PACKAGE = Path(__file__).resolve().parent
_REPO_CONF = _PACKAGE.parent / "conf"
_WHEEL_CONF = _PACKAGE / "conf"
#: ``True`` in a checkout or an editable install: the repository's ``conf/`` is read in place.
IN_CHECKOUT = (_REPO_CONF / "config.yaml").is_file() and (_PACKAGE.parent / "pyproject.toml").is_file()
#: The config tree as a directory: the repository's ``conf/`` in a checkout (or an editable
#: install), else the copy a wheel carries inside the package (``ddism_lab/conf``, put there by
#: the build hook in ``setup.py``; the repository keeps a single ``conf/``).
CONF_DIR = str(_REPO_CONF if IN_CHECKOUT else _WHEEL_CONF)
#: The same tree as Hydra's primary config source: a directory path in a checkout,
#: ``pkg://ddism_lab.conf`` in an installed wheel.
CONF_SOURCE = CONF_DIR if IN_CHECKOUT else "pkg://ddism_lab.conf"




BACKENDS = ("loky", "threading", "sequential", "dask")


# ---------------------------------------------------------------------------------- schemas
@dataclass
class TopologyConf:
    """Schema of the ``topology`` group (see :func:`ddism_lab.topology.build_topology`)."""

    name: str = "ring"
    n_subsystems: int | None = None
    weight: float | None = None
    pattern: Any = None  # n x n matrix (list of rows); shape checked by validate_config
    params: dict[str, Any] = field(default_factory=dict)


def _schema_of(name: str, settings: type, doc: str) -> type:
    """A Hydra schema dataclass with the fields and defaults of a settings dataclass.

    One source of truth: a field or default added to the settings class appears in the schema
    (types other than int/float/str/bool become ``Any``; the settings class validates them).
    """
    import typing
    from dataclasses import fields, make_dataclass

    hints = typing.get_type_hints(settings)
    spec = []
    for f in fields(settings):
        tp = hints[f.name] if hints[f.name] in (int, float, str, bool) else Any
        spec.append((f.name, tp, field(default=f.default)))
    cls = make_dataclass(name, spec)
    cls.__doc__ = doc
    cls.__module__ = __name__
    return cls


DataConf = _schema_of(
    "DataConf",
    CollectionSettings,
    "Schema of the ``data`` group (the fields of :class:`ddism_lab.data.CollectionSettings`).",
)


@dataclass
class DesignConf:
    """Schema of the ``design`` group (Theorem 2 SDP and Algorithm 1)."""

    kappa: float = 1.0
    mu: float = 1.0
    formulation: str = "eliminated"
    objective: str = "max_alpha1"
    lmi_margin: float = 1e-6
    cond_cap: float = 100.0
    rank_tol: float = 1e-13
    residual_tol: float = 1e-6
    eq_tol: float = 1e-8
    b_tol: float = 1e-6
    max_iter: int = 200
    max_rounds: int = 5
    T_growth: float = 2.0
    interface: str = "direct"
    tune_kappa: bool = False
    kappa_fallback: bool = True
    robust: bool = False
    gain_weight: float = 0.0
    tune_samples: int = 8
    step: Any = None  # s; null = max(sim.dt, sim.control_period) (ddism_lab.design.iss.design_step)
    step_fraction: float = 0.2
    spectral_rule: str = "auto"
    T_min: Any = None  # null = z_i + m_i (Lemma 1: [Delta; U] of full row rank)


@dataclass
class ISMConf:
    """Schema of the ``ism`` group (Lemmas 1 and 3)."""

    c_rule: str = "auto"
    C: Any = None  # m x n matrix (list of rows); shape checked by validate_config
    theta_margin: float = 0.005
    boundary_layer: float = 0.0
    b_estimator: str = "lemma"
    region: float = 0.0
    region_safety: float = 5.0
    theta_rule: str = "paper"
    prescreen: bool = True


@dataclass(frozen=True)
class ParallelSettings:
    """How shards are executed (the ``parallel`` config group; also its schema's fields).

    ``n_jobs``: ``-1`` (all cores) or a positive integer, clipped to the cores by
    :func:`validate_config` (with a warning) and to the number of shards by
    :func:`ddism_lab.parallel.execute`.
    """

    backend: str = "loky"
    n_jobs: int = 2
    shard_size: int | None = None
    address: str | None = None
    progress: bool = True
    dashboard: bool = False  # Dask's dashboard of the local cluster (parallel=dask), off unless asked
    # a worker collects and designs Algorithm 1's next round of its own failed subsystems at
    # once (the same plan and numbers as the driver; see design.algorithm.collect_ahead)
    collect_ahead: bool = True


ParallelConf = _schema_of(
    "ParallelConf",
    ParallelSettings,
    "Schema of the ``parallel`` group (the fields of :class:`ParallelSettings`).",
)


@dataclass
class PathsConf:
    """Schema of the ``paths`` group."""

    root_dir: str = "."
    output_dir: str = "outputs"


@dataclass
class RootConf:
    """Schema of the whole composed config.

    ``plant``, ``dictionary``, ``sim`` and ``logger`` are open (their keys depend on the chosen
    option and are checked by their own builders); ``resume=true`` makes a relaunched sweep
    skip jobs whose artefacts are complete. ``classes`` (with ``coupling_patterns``) makes
    the network heterogeneous (:mod:`ddism_lab.mixed`).
    """

    seed: int = 0
    experiment_name: str = "custom"
    resume: bool = False
    paper: dict[str, Any] = field(default_factory=dict)
    plant: Any = None
    dictionary: Any = None
    topology: TopologyConf = field(default_factory=TopologyConf)
    data: DataConf = field(default_factory=DataConf)
    design: DesignConf = field(default_factory=DesignConf)
    ism: ISMConf = field(default_factory=ISMConf)
    sim: Any = None
    logger: Any = None
    checks: Any = None  # a-posteriori guarantee checks (ddism_lab.checks validates the keys)
    parallel: ParallelConf = field(default_factory=ParallelConf)
    paths: PathsConf = field(default_factory=PathsConf)
    # heterogeneous networks (beyond the paper, ddism_lab.mixed): a list of subsystem classes,
    # each with its own plant, dictionary, members and data/design/ism overrides
    classes: Any = None
    coupling_patterns: Any = None


def register_configs() -> None:
    """Register :class:`RootConf` as ``schema/ddism`` (package ``_global_``) in the ConfigStore.

    Idempotent; called when this module is imported. ``conf/config.yaml`` lists
    ``optional schema@_global_: ddism`` first, so composing without this module imported still
    works (without the type checks at composition; :func:`validate_config` still runs).
    """
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # pragma: no cover - hydra is a dependency
        return
    ConfigStore.instance().store(group="schema", name="ddism", node=RootConf, package="_global_")


def _unique_suffix() -> str:
    """A short token unique to this launch (cached per config, like Hydra's ``now``)."""
    import secrets

    return f"{secrets.token_hex(3)}"


def register_resolvers() -> None:
    """``${ddism_unique:}``: the run folder's unique suffix (``conf/config.yaml``'s ``hydra.run``).

    Cached per config (``use_cache``), so a sweep's jobs share their sweep folder while two
    launches in the same second get different folders.
    """
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("ddism_unique"):
        OmegaConf.register_new_resolver("ddism_unique", _unique_suffix, use_cache=True)


register_configs()
register_resolvers()
