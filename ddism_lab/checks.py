"""The guarantees checked after a run, not only simulated (``checks`` config group).

Two checks go into ``metrics.json["guarantees"]``:

* ``clf``: the network CLF condition ``L V <= -kappa V`` (the compositional theorem, eq.
  ``comp con``) evaluated on the **data-based** nominal closed loop at sampled states of every
  subsystem in the box ``|x_ij| <= checks.clf_box``, with the coupling bound of the theorem
  (:mod:`ddism_lab.design.guarantees`; designer side: the design's numbers, ``D_i`` and the
  dictionary only). Reported: the worst network margin, its subsystem and state, the number of
  subsystems with a negative margin, the worst ISS margin.
* ``equivalent``: the equivalent control of Theorem ``Filippov`` (low-pass filtered ``u^ISM``)
  against ``-gamma(t)`` along a dedicated ISM simulation of the first ISM scenario
  (:mod:`ddism_lab.equivalent`; simulator side), with the figure
  ``figures/equivalent_control.{png,pdf}``.

``checks.clf_box`` defaults to ``ism.region`` when it is set (the box the ISM must hold its band
from), else to the largest ``x0_box`` of the ISM scenarios, else to ``data.x0_amplitude``.

Examples
--------
>>> CheckSettings.from_config({"clf_samples": 16}).clf_samples
16
>>> CheckSettings.from_config({"clf_box": -1})
Traceback (most recent call last):
...
ValueError: checks.clf_box must be null or a number > 0, got -1
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ddism_lab.equivalent import EquivalentSettings

__all__ = ["CheckSettings", "posterior_checks", "clf_check", "equivalent_check"]

log = logging.getLogger("ddism_lab")

KEYS = (
    "clf",
    "clf_box",
    "clf_samples",
    "equivalent",
    "equivalent_horizon",
    "equivalent_cutoff_hz",
    "equivalent_order",
    "equivalent_skip",
)


@dataclass(frozen=True)
class CheckSettings:
    """Validated ``checks`` group (``conf/checks/default.yaml``)."""

    clf: bool = True
    clf_box: float | None = None
    clf_samples: int = 64
    equivalent: EquivalentSettings = field(default_factory=EquivalentSettings)

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> CheckSettings:
        """Validate the ``checks`` mapping; every error names the key."""
        cfg = dict(cfg or {})
        unknown = sorted(set(cfg) - set(KEYS))
        if unknown:
            raise ValueError(f"checks.{unknown[0]} is not a known key; known: {', '.join(KEYS)}")

        def boolean(k: str, d: bool) -> bool:
            v = cfg.get(k, d)
            if not isinstance(v, bool):
                raise ValueError(f"checks.{k} must be true or false, got {v!r}")
            return v

        def number(k: str, d: float | None, *, optional: bool, integer: bool = False) -> Any:
            v = cfg.get(k, d)
            if v is None and optional:
                return None
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and v > 0 and (not integer or float(v).is_integer())
            if not ok:
                what = "a positive integer" if integer else "a number > 0"
                raise ValueError(
                    f"checks.{k} must be {'null or ' if optional else ''}{what}, got {v!r}"
                )
            return int(v) if integer else float(v)

        eq = EquivalentSettings(
            enabled=boolean("equivalent", True),
            horizon=number("equivalent_horizon", 1.0, optional=False),
            cutoff_hz=number("equivalent_cutoff_hz", None, optional=True),
            order=number("equivalent_order", 4, optional=False, integer=True),
            skip=number("equivalent_skip", None, optional=True),
        )
        return cls(
            clf=boolean("clf", True),
            clf_box=number("clf_box", None, optional=True),
            clf_samples=number("clf_samples", 64, optional=False, integer=True),
            equivalent=eq,
        )


def _default_box(settings: Any, sim_cfg: Mapping | None) -> float:
    region = float(getattr(settings.design.ism, "region", 0.0) or 0.0)
    if region > 0:
        return region
    best = 0.0
    for sc in (sim_cfg or {}).get("scenarios") or []:
        if sc.get("controller") == "ism" and sc.get("x0_box") is not None:
            b = sc["x0_box"]
            best = max(best, *(abs(float(v)) for v in (b if isinstance(b, list | tuple) else [b])))
    return best if best > 0 else float(settings.data.x0_amplitude)


def clf_check(design: Any, box: float, *, n_samples: int, seed: int, chunk: int = 512) -> dict:
    """The sampled network-CLF check over all subsystems of every class.

    Chunks of ``chunk`` subsystems: memory independent of ``N``. ``design`` is a
    :class:`~ddism_lab.network_design.NetworkDesign`; subsystem indices are global.
    """
    from ddism_lab.design.guarantees import CLFCheck, check_network_clf

    network, cert = design.network, design.certificate
    one = network.n_classes == 1
    all_to_all = one and network.interconnection.kind == "all_to_all"
    summaries = []
    for k, block in enumerate(design.blocks):
        gidx = design.global_index(k)
        dictionary = network.classes[k].dictionary
        parts = []
        for lo in range(0, len(block), chunk):
            rows = np.arange(lo, min(len(block), lo + chunk))
            D, _ = network.coupling_for(gidx[rows])
            DDt = np.einsum("sap,sbp->sab", D, D)
            if all_to_all:  # D is the one block of the sum-minus-self operator: [D D ... D]
                DDt = DDt * max(network.n_subsystems - 1, 0)
            sc = block.scalars
            parts.append(
                check_network_clf(
                    gidx[rows],
                    block.F[rows],
                    block.P[rows],
                    DDt,
                    sc["rho"][rows],
                    sc["kappa"][rows],
                    cert.Xi[gidx[rows]],
                    block.ok[rows],
                    dictionary,
                    kappa=float(cert.kappa),
                    box=box,
                    n_samples=n_samples,
                    seed=seed,
                )
            )
        cat = {
            key: np.concatenate([getattr(p, key) for p in parts])
            for key in ("max_rate", "network_margin", "iss_margin", "worst_state", "index")
        }
        first = parts[0]
        res = CLFCheck(
            box=first.box, n_states_sampled=first.n_states_sampled, kappa=first.kappa, **cat
        )
        summaries.append(res.to_dict())
    if len(summaries) == 1:
        return summaries[0]
    # several classes: the worst over all of them
    have = [d for d in summaries if d.get("worst_margin") is not None]
    out = dict(min(have, key=lambda d: d["worst_margin"])) if have else dict(summaries[0])
    if have:
        iss = min(have, key=lambda d: d["worst_iss_margin"])
        out["worst_iss_margin"] = iss["worst_iss_margin"]
        out["worst_iss_subsystem"] = iss["worst_iss_subsystem"]
    out["n_checked"] = int(sum(d["n_checked"] for d in summaries))
    out["n_violations"] = int(sum(d.get("n_violations") or 0 for d in summaries))
    out["ok"] = bool(out["n_checked"] > 0 and all(d["ok"] for d in summaries))
    out["states_per_subsystem"] = [d["states_per_subsystem"] for d in summaries]
    out["per_class"] = summaries
    return out


def posterior_checks(
    design: Any,
    settings: Any,
    plain: Mapping,
    out_dir: Path | None,
    *,
    equivalent: dict | None = None,
) -> dict:
    """Run the configured checks of a designed run; the pipeline's ``metrics["guarantees"]``.

    Parameters
    ----------
    design : NetworkDesign
        The designed network (blocks per class and the certificate).
    settings : RunSettings
        The run's validated settings.
    plain : mapping
        The plain config (its ``checks`` and ``sim`` groups).
    out_dir : Path or None
        Run directory (the equivalent-control figure goes to ``figures/``).
    equivalent : dict, optional
        The result of :func:`equivalent_check` when it already ran (the pipeline runs it in
        a scenario worker while the scenarios run); None runs it here.

    Never raises on a failed check: a failure is reported (``ok: false`` or an ``error``).
    """
    cert = design.certificate
    cs = CheckSettings.from_config(plain.get("checks"))
    sim_cfg = plain.get("sim") or {}
    out: dict = {}
    if cs.clf:
        t0 = time.perf_counter()
        if not cert.certified or not np.isfinite(cert.kappa):
            out["clf"] = {"skipped": "the network is not certified: no network rate to check"}
        else:
            box = cs.clf_box if cs.clf_box is not None else _default_box(settings, sim_cfg)
            out["clf"] = clf_check(design, box, n_samples=cs.clf_samples, seed=settings.seed)
        out["clf"]["wall_s"] = time.perf_counter() - t0
        c = out["clf"]
        if c.get("ok") is False and c.get("n_violations"):
            log.warning(
                "a-posteriori CLF check: %d subsystem(s) violate L V <= -kappa V in the box %g "
                "(worst margin %.3g at subsystem %s)", c["n_violations"], c["box"],
                c["worst_margin"], c["worst_subsystem"],
            )  # fmt: skip
    if cs.equivalent.enabled:
        out["equivalent"] = (
            equivalent if equivalent is not None
            else equivalent_check(design, settings, plain, out_dir)
        )  # fmt: skip
    return out


def equivalent_check(design: Any, settings: Any, plain: Mapping, out_dir: Path | None) -> dict:
    """The ``equivalent`` check of :func:`posterior_checks` alone (``checks.equivalent``).

    A simulation of its own (it runs in any process: the arguments pickle). Returns the
    result of :func:`~ddism_lab.equivalent.equivalent_control_run` with its ``wall_s``, a
    ``skipped`` reason (checks off, simulator off, not certified, several classes) or an
    ``error``; never raises.
    """
    network, cert = design.network, design.certificate
    cs = CheckSettings.from_config(plain.get("checks"))
    sim_cfg = plain.get("sim") or {}
    if not cs.equivalent.enabled:
        return {"skipped": "checks.equivalent is false"}
    if not sim_cfg.get("enabled", False):
        return {"skipped": "sim.enabled is false"}
    if not cert.certified:
        return {"skipped": "the network is not certified"}
    if network.n_classes != 1:
        return {"skipped": "heterogeneous network: one class only for now"}
    t0 = time.perf_counter()
    try:
        from ddism_lab.equivalent import equivalent_control_run

        figs = out_dir if sim_cfg.get("figures", True) else None
        out = equivalent_control_run(
            network,
            design.block,
            sim_cfg,
            cs.equivalent,
            seed=settings.seed,
            kappa=float(cert.kappa),
            out_dir=figs,
            formats=tuple(sim_cfg.get("figure_formats") or ("png", "pdf")),
        )
    except Exception as exc:  # noqa: BLE001 - reported, the run's artefacts stay
        log.warning("equivalent-control check failed: %s", exc)
        out = {"error": f"{type(exc).__name__}: {exc}"}
    out["wall_s"] = time.perf_counter() - t0
    return out
