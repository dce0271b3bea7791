"""Theorem ``Filippov``'s equivalent control measured along ISM simulations.

In the sliding mode ``sigma_i = 0`` the proof of the paper's Theorem ``Filippov`` (Theorem 3 in
the paper's numbering, "Theorem 4" in this project's issues) solves ``sigma_i' = 0`` for the
equivalent control, ``C_i B_i (u_i,eq^ISM + gamma_i) = 0``, so ``u_i,eq^ISM = -gamma_i`` when
``C_i B_i > 0``: on the manifold the discontinuous law cancels the matched perturbation exactly
and the motion is the nominal closed loop (eq. ``ISSsys``). Utkin's classical way to see the
equivalent control of a switching law is to low-pass filter it: the filter removes the switching
and keeps its average. This module does that with the arrays the simulator already records:

* the applied input ``u_i = u_i* + u_i^ISM`` and the state ``x_i`` of the representative
  subsystems at every step (a dedicated simulation with ``decimate = 1``; a decimated record
  aliases the switching), so ``u_i^ISM = u_i - K_i Z_i(x_i)`` at the controller's instants
  ``t_k = k h`` (eq. ``lemma_u``);
* ``gamma_i(x_i, t)`` re-evaluated exactly as the simulator applies it (the plant's expression,
  or the ``sine`` / ``random`` / ``step`` streams of ``sim.perturbation``) -- simulator-side
  knowledge: this is a diagnostic of the closed loop, not part of the design;
* a zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``, order 4, cutoff ``1 / (100 h)``
  by default: 100 Hz at ``h = 1e-4``, far above the paper's 16 Hz perturbation and far below the
  switching) gives ``u_eq``; zero phase, so the comparison with ``-gamma`` has no lag.

Metrics (after ``skip`` seconds, default five filter time constants, and as long before the end):
the relative L2 error ``|u_eq + gamma|_2 / |gamma|_2``, the relative Linf error
``max |u_eq + gamma| / max |gamma|`` and the absolute Linf error, worst over the representatives.
What remains is the filter's ripple (a duty-cycle pattern of the sampled switching that is slower
than the cutoff when ``Theta_i`` is barely above ``|gamma_i|``) plus the model mismatch the ISM
also absorbs: ``u_eq = -gamma - (C_i B_i)^-1 C_i delta_i(x)`` where the data-based nominal model
misses the true one by ``delta_i``.

Examples
--------
>>> import numpy as np
>>> h = 1e-4
>>> t = np.arange(20000) * h
>>> gamma = 20 * np.sin(100 * t)
>>> sig, u = 0.0, np.empty_like(t)
>>> for k in range(t.size):                    # a sampled sliding mode on sigma' = u + gamma
...     u[k] = -20.1 * np.sign(sig) if sig != 0 else 0.0
...     sig += h * (u[k] + gamma[k])
>>> ueq = equivalent_control(u, h)
>>> m = equivalent_metrics(t, ueq[:, None, None], -gamma[:, None, None], skip=0.05)
>>> bool(m["rel_l2_error"] < 0.02)
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "EquivalentSettings",
    "equivalent_control",
    "equivalent_metrics",
    "matched_perturbation",
    "u_ism_from_record",
    "equivalent_control_run",
    "plot_equivalent_control",
]


@dataclass(frozen=True)
class EquivalentSettings:
    """Settings of the equivalent-control check (``checks.equivalent_*`` keys).

    Parameters
    ----------
    enabled : bool
        Run the check after the configured scenarios (needs an ISM scenario).
    horizon : float
        Simulated time of the dedicated ISM run (s); its box and perturbation are those of the
        first ISM scenario.
    cutoff_hz : float or None
        Low-pass cutoff; None is ``1 / (100 h)`` with ``h`` the control period.
    order : int
        Butterworth order.
    skip : float or None
        Seconds left out at both ends (filter edge effects); None is ``5 / cutoff``.
    """

    enabled: bool = True
    horizon: float = 1.0
    cutoff_hz: float | None = None
    order: int = 4
    skip: float | None = None

    def cutoff(self, h: float) -> float:
        """The cutoff in Hz for control period ``h``."""
        return float(self.cutoff_hz) if self.cutoff_hz is not None else 1.0 / (100.0 * h)

    def skip_s(self, h: float) -> float:
        """The seconds skipped at both ends."""
        return float(self.skip) if self.skip is not None else 5.0 / self.cutoff(h)


def equivalent_control(
    u: np.ndarray, h: float, *, cutoff_hz: float | None = None, order: int = 4
) -> np.ndarray:
    """Zero-phase low-pass of a switching input sampled every ``h`` seconds (time axis 0).

    Parameters
    ----------
    u : ndarray, shape (K, ...)
        ``u^ISM`` at the control instants.
    h : float
        Sample period (the control period).
    cutoff_hz : float, optional
        Cutoff; default ``1 / (100 h)``.
    order : int
        Butterworth order.

    Returns
    -------
    ndarray, same shape
    """
    from scipy.signal import butter, sosfiltfilt

    fc = 1.0 / (100.0 * h) if cutoff_hz is None else float(cutoff_hz)
    nyq = 0.5 / h
    if not 0 < fc < nyq:
        raise ValueError(
            f"checks.equivalent_cutoff_hz={fc:g} must be in (0, {nyq:g}) (the Nyquist "
            f"frequency of the control period {h:g} s)"
        )
    sos = butter(int(order), fc / nyq, output="sos")
    u = np.asarray(u, dtype=float)
    padlen = min(u.shape[0] - 1, 3 * (2 * len(sos) + 1) * 10)
    return sosfiltfilt(sos, u, axis=0, padlen=max(padlen, 0))


def equivalent_metrics(
    t: np.ndarray, u_eq: np.ndarray, minus_gamma: np.ndarray, *, skip: float
) -> dict:
    """Errors of ``u_eq`` against ``-gamma`` on ``[t_0 + skip, t_end - skip]``.

    Parameters
    ----------
    t : ndarray (K,)
    u_eq, minus_gamma : ndarray (K, R, m)
    skip : float

    Returns
    -------
    dict
        ``rel_l2_error`` and ``rel_linf_error`` (worst representative), ``abs_linf_error``,
        ``worst_representative`` (row), ``window_s``.
    """
    t = np.asarray(t, float)
    sel = (t >= t[0] + skip) & (t <= t[-1] - skip)
    if sel.sum() < 2:
        return {"rel_l2_error": None, "rel_linf_error": None, "abs_linf_error": None,
                "worst_representative": None, "window_s": [None, None],
                "message": f"the horizon {t[-1] - t[0]:g} s is shorter than 2 x skip={skip:g} s"}  # fmt: skip
    e = (u_eq - minus_gamma)[sel]
    g = minus_gamma[sel]
    l2 = np.sqrt((e**2).sum(axis=(0, 2)))
    gl2 = np.sqrt((g**2).sum(axis=(0, 2)))
    linf = np.abs(e).max(axis=(0, 2))
    ginf = np.abs(g).max(axis=(0, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        rel2 = np.where(gl2 > 0, l2 / gl2, np.where(l2 > 0, np.inf, 0.0))
        relinf = np.where(ginf > 0, linf / ginf, np.where(linf > 0, np.inf, 0.0))
    w = int(np.argmax(rel2))
    return {
        "rel_l2_error": float(rel2.max()),
        "rel_linf_error": float(relinf.max()),
        "abs_linf_error": float(linf.max()),
        "worst_representative": w,
        "window_s": [float(t[sel][0]), float(t[sel][-1])],
    }


def _sim_private(name: str):
    """A helper of the simulator's perturbation streams (module layout may be a package)."""
    import importlib

    for mod in ("ddism_lab.simulate", "ddism_lab.simulate.rng", "ddism_lab.simulate.kernels"):
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        if hasattr(m, name):
            return getattr(m, name)
    raise ImportError(f"ddism_lab.simulate does not provide {name}")  # pragma: no cover


def matched_perturbation(
    network: Any, pert: Any, *, seed: int, rows: np.ndarray, step: np.ndarray, dt: float,
    X: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``gamma_i(x_i, t)`` of the representatives as the simulator applies it.

    Parameters
    ----------
    network : Network
    pert : PerturbationSettings
        The scenario's perturbation (``kind`` plant, sine, random, step or none).
    seed : int
        The run's root seed (the streams of ``sine`` and ``random``).
    rows : ndarray (R,)
        Global indices of the representatives.
    step : ndarray (K,)
        Integration steps; ``t = step dt``.
    dt : float
    X : ndarray (K, R, n)
        Their states (``plant`` perturbations may depend on the state).

    Returns
    -------
    ndarray (K, R, m)
    """
    from ddism_lab.plant import Plant

    K, R = step.size, rows.size
    m = network.plant.n_inputs
    t = step * dt
    amp = pert.resolved_amplitude(float(network.plant.gamma_bound))
    amp_c = amp / math.sqrt(m)
    if pert.kind == "plant":
        plant = Plant(network.plant)
        g = plant.gamma(X.reshape(K * R, -1), np.repeat(t, R))
        return np.asarray(g, float).reshape(K, R, m)
    if pert.kind == "sine":
        uni, key = _sim_private("_uniform_np"), _sim_private("_stream_key")
        phase = pert.phase_spread * uni(
            key(seed, "phase", pert.seed), rows[:, None], np.arange(m)[None, :], 0
        )
        return amp_c * np.sin(pert.frequency * t[:, None, None] + phase[None])
    if pert.kind == "random":
        uni, key = _sim_private("_uniform_np"), _sim_private("_stream_key")
        hold = max(1, round(pert.hold / dt))
        k0 = key(seed, "random", pert.seed)
        out = np.empty((K, R, m))
        for q in np.unique(step // hold):
            sel = step // hold == q
            u01 = uni(k0, rows[:, None], np.arange(m)[None, :], int(q))
            out[sel] = amp_c * (2.0 * u01 - 1.0)
        return out
    if pert.kind == "step":
        return np.where(t[:, None, None] >= pert.time, amp_c, 0.0) * np.ones((K, R, m))
    return np.zeros((K, R, m))


def u_ism_from_record(
    network: Any, block: Any, rows: np.ndarray, step: np.ndarray, x: np.ndarray, u: np.ndarray,
    control_every: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``u^ISM = u - K_i Z_i(x_i)`` at the recorded control instants.

    Returns
    -------
    (keep, u_ism)
        ``keep``: boolean mask of the recorded steps that are control instants (all of them must
        be recorded: ``decimate`` dividing ``control_every``); ``u_ism`` (K', R, m).
    """
    keep = step % control_every == 0
    keep[-1] = keep[-1] and step.size == 1  # the last record is the state after the last step
    xs, us = x[keep], u[keep]
    Z = network.dictionary.transform(xs)  # (K', R, z)
    K = np.asarray(block.K, float)[rows]  # (R, m, z)
    ustar = np.einsum("rmz,krz->krm", K, Z)
    return keep, us - ustar


def equivalent_control_run(
    network: Any,
    block: Any,
    sim_cfg: Mapping,
    settings: EquivalentSettings,
    *,
    seed: int,
    kappa: float | None = None,
    out_dir: Path | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> dict:
    """Simulate the first ISM scenario of ``sim_cfg`` with ``decimate = 1`` and compare the
    filtered ``u^ISM`` of the representatives with ``-gamma``.

    Returns
    -------
    dict
        The metrics of :func:`equivalent_metrics` plus ``scenario``, ``cutoff_hz``, ``skip_s``,
        ``horizon``, ``representatives``, ``sim_status``, ``max_abs_sigma_over_band`` and
        ``figure`` (paths), or ``{"skipped": reason}``.
    """
    from ddism_lab.figures import ChunkCollector
    from ddism_lab.simulate import SimSettings, simulate

    sim = SimSettings.from_config(sim_cfg)
    scs = [sc for sc in sim.scenarios if sc.controller == "ism"]
    if not scs:
        return {"skipped": "no ISM scenario in sim.scenarios"}
    sc = scs[0]
    h = sim.dt * sim.control_every
    horizon = min(float(settings.horizon), float(sc.horizon))
    col = ChunkCollector()
    res = simulate(
        network, block, scenario=f"{sc.name}_equivalent", controller="ism", x0=sc.x0_box,
        horizon=horizon, dt=sim.dt, control_period=h, integrator=sim.integrator,
        engine=sim.engine, perturbation=sc.perturbation, boundary_layer=sim.boundary_layer,
        representatives=sim.representatives, decimate=1, block_steps=sim.block_steps, seed=seed,
        draw=sc.draw, kappa=kappa, threads=sim.threads, callbacks=[col],
    )  # fmt: skip
    tr = col.trajectory(f"{sc.name}_equivalent")
    rows = np.asarray(tr.index, np.int64)
    keep, u_ism = u_ism_from_record(network, block, rows, tr.step, tr.x, tr.u, sim.control_every)
    t = tr.t[keep]
    gamma = matched_perturbation(
        network, sc.perturbation, seed=seed, rows=rows, step=tr.step[keep], dt=sim.dt,
        X=tr.x[keep],
    )  # fmt: skip
    fc = settings.cutoff(h)
    skip = settings.skip_s(h)
    ueq = equivalent_control(u_ism, h, cutoff_hz=fc, order=settings.order)
    met = equivalent_metrics(t, ueq, -gamma, skip=skip)
    sm = res.metrics
    band = sm.get("sigma_band") or float("nan")
    out = {
        "scenario": sc.name,
        "x0_box": list(sc.x0_box),
        "horizon": horizon,
        "control_period": h,
        "cutoff_hz": fc,
        "order": settings.order,
        "skip_s": skip,
        "representatives": rows.tolist(),
        **met,
        "sim_status": res.status,
        "final_norm_inf": sm.get("final_norm_inf"),
        "transient_mismatch_x0": sm.get("transient_mismatch_x0"),
        "max_abs_sigma_over_band": (
            sm["max_abs_sigma_after_first_step"] / band if band and band > 0 else None
        ),
        "figure": [],
    }
    if out_dir is not None and met["rel_l2_error"] is not None:
        w = int(met["worst_representative"])
        paths = plot_equivalent_control(
            t, u_ism[:, w], ueq[:, w], -gamma[:, w], int(rows[w]), Path(out_dir) / "figures",
            title=f"{network.interconnection.name} (N={network.n_subsystems})",
            window=met["window_s"], formats=formats,
        )  # fmt: skip
        out["figure"] = [str(p) for p in paths]
    return out


def plot_equivalent_control(
    t: np.ndarray, u_ism: np.ndarray, u_eq: np.ndarray, minus_gamma: np.ndarray, index: int,
    out_dir: Path, *, title: str = "", window: Sequence[float] | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:  # fmt: skip
    """``u^ISM`` (switching), its low-pass ``u_eq`` and ``-gamma`` over time, and the error.

    The sliding-mode literature's figure of the equivalent control (Utkin): the filtered
    discontinuous control lies on top of the perturbation it cancels.
    """
    import matplotlib
    from matplotlib.figure import Figure

    from ddism_lab.figures import PAPER_STYLE, _save

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(PAPER_STYLE):
        fig = Figure(figsize=(3.5, 3.4))
        ax, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
        c = 0
        ax.plot(t, u_ism[:, c], color="0.75", lw=0.3, label=r"$u_i^{\mathrm{ISM}}$ (switching)")
        lab = r"$u_{i,\mathrm{eq}}^{\mathrm{ISM}}$ (low-pass)"
        ax.plot(t, u_eq[:, c], color="C0", lw=1.0, label=lab)
        ax.plot(t, minus_gamma[:, c], color="C3", lw=0.8, ls="--", label=r"$-\gamma_i(t)$")
        lim = 1.3 * max(float(np.abs(minus_gamma).max()), 1e-12)
        ax.set_ylim(-lim, lim)
        ax.set_ylabel("input")
        ax.legend(loc="upper right", ncol=1, framealpha=0.8)
        ax.set_title(f"{title}: equivalent control of subsystem {index}" if title else
                     f"equivalent control of subsystem {index}")  # fmt: skip
        err = u_eq[:, c] - minus_gamma[:, c]
        ax2.plot(t, err, color="C0", lw=0.8)
        if window:
            inside = (t >= window[0]) & (t <= window[1])
            if inside.any():
                e = 1.5 * max(float(np.abs(err[inside]).max()), 1e-12)
                ax2.set_ylim(-e, e)
            for a in (ax, ax2):
                a.axvspan(t[0], window[0], color="0.9", lw=0)
                a.axvspan(window[1], t[-1], color="0.9", lw=0)
        ax2.set_ylabel(r"$u_{\mathrm{eq}} + \gamma$")
        ax2.set_xlabel("t (s)")
        return _save(fig, out_dir, "equivalent_control", formats)
