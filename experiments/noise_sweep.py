"""How the certificate degrades with measurement noise (beyond the paper's noise-free data).

For each noise level sigma (additive Gaussian noise on the sampled states, and on the
derivative samples when they are "exact"), each derivative estimator and each variant, the
paper's ring (T = 40 samples) is designed with the a-posteriori tolerances relaxed to the
noise level (``design.eq_tol = max(1e-8, 100 sigma)``, ``design.b_tol = max(1e-6, 100 sigma)``,
``design.residual_tol`` 1 for estimated derivatives), and the table reports: the fraction of
subsystems verified, whether the network is certified, its kappa and min alpha1, and -- a
simulator-side diagnostic the designer cannot compute -- the largest error of the nonlinearity
cancellation |K2 - K2_true| (true K2 = [-1,-1,0,0,-1,0,-1]). The certificate is only as good as
that error allows: it is a statement about the measured data. Beside it, the guarantees checked
after the design (``metrics["guarantees"]``, :mod:`ddism_lab.checks`): ``clf_margin`` is the worst
margin of the sampled network-CLF check in the box [-1, 1] (< 0: some sampled state of the
data-based loop breaks ``L V <= -kappa V``). Certified designs are then simulated (ISM from
[-1, 1] for 1 s, true plant, :func:`ddism_lab.equivalent.equivalent_control_run`):
``sim_band_ratio`` is max |sigma| after the first step over the band dt |C B| (Theta + Gamma)
(<= 1: Lemma 3 holds), ``sim_final_norm`` the state after 1 s, ``sim_mismatch_x0`` the true
sliding mismatch at x(0) and ``ueq_rel_l2`` the relative L2 error of the equivalent control
(filtered u_ISM) against -gamma (Theorem Filippov).

Sets (``--set``):

* ``paper`` (the earlier study): ``exact``/``forward``/``savgol`` with the plain design, and the
  robust design (``design.robust=true ism.b_estimator=joint``) with and without
  ``ism.region=1 ism.theta_rule=robust`` (the predicted mismatch carried into ``Theta_i``);
  N = 200, the default excitation (uniform, a new level every sample).
* ``estimators``: the derivative estimators of Remark 2 side by side -- ``forward``,
  ``central``, ``savgol``, ``tv`` (noise level estimated from the samples) and ``tv_known``
  (``data.tv_noise`` = the true sigma) -- with the robust+theta design in one Algorithm-1 round
  (``design.max_rounds=1``: every estimator sees the same data), x0 in [-1, 1], in two data
  regimes: ``uniform`` (N = 60, T = 40, tau = 0.01, a new input level in [-100, 100] every
  sample: the derivative jumps at every sample, which is not TV's prior, and the O(tau) bias of
  every difference scheme dominates the noise) and ``fine`` (N = 20, T = 400, tau = 0.001,
  ``data.excitation=prbs data.prbs_hold=20 data.amplitude=30``: the same 0.4 s record, a
  piecewise-smooth derivative -- TV's prior -- and a bias small enough for the noise to matter).

Usage::

    python experiments/noise_sweep.py                   # both sets
    python experiments/noise_sweep.py --set estimators  # writes outputs/noise_sweep_<set>.*
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TRUE_K2 = np.array([-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0])
SIM = {
    "enabled": True,
    "representatives": 5,
    "scenarios": [{"name": "ism", "controller": "ism", "x0_box": 1.0, "horizon": 1.0}],
}
#: data regimes of the estimators set: (overrides, N)
REGIMES = {
    "uniform": ([], 60),
    "fine": (
        [
            "data.excitation=prbs",
            "data.prbs_hold=20",
            "data.amplitude=30",
            "data.tau=0.001",
            "data.T=400",
        ],
        20,
    ),
}
#: the design of the estimators set: robust to noise, the predicted mismatch carried into Theta,
#: one Algorithm-1 round (every estimator sees the same T = 40)
ROBUST = [
    "design.robust=true",
    "ism.b_estimator=joint",
    "ism.region=1.0",
    "ism.theta_rule=robust",
    "data.x0_amplitude=1",
    "design.max_rounds=1",
]


def _cases(which: str):
    """(set, regime, variant, estimator, sigma, N, overrides) rows of the sweep."""
    if which == "paper":
        variants = [("plain", e) for e in ("exact", "forward", "savgol")]
        variants += [("robust", "exact"), ("robust+theta", "exact")]
        for variant, est in variants:
            for sigma in (0.0, 1e-8, 1e-7, 1e-6, 1e-4, 1e-2):
                extra = ["ism.region=0"]
                if variant.startswith("robust"):
                    extra = ["design.robust=true", "ism.b_estimator=joint", "data.x0_amplitude=1"]
                    extra += (
                        ["ism.region=1.0", "ism.theta_rule=robust"]
                        if variant == "robust+theta"
                        else ["ism.region=0"]
                    )
                yield "paper", "uniform", variant, est, sigma, 200, extra
    else:
        for regime, (extra, N) in REGIMES.items():
            for est in ("forward", "central", "savgol", "tv", "tv_known"):
                for sigma in (0.0, 1e-5, 1e-4, 1e-3):
                    over = [*ROBUST, *extra]
                    if est == "tv_known":
                        over.append(f"data.tv_noise={sigma}")
                    yield "estimators", regime, "robust+theta", est, sigma, N, over


def _one(regime, variant, est, sigma, N, extra) -> dict:
    from ddism_lab.config import compose
    from ddism_lab.equivalent import EquivalentSettings, equivalent_control_run
    from ddism_lab.pipeline import run

    tol = max(1e-8, 100 * sigma)
    estimator = "tv" if est == "tv_known" else est
    t0 = time.perf_counter()
    r = run(
        compose(
            [
                "experiment=paper_ring",
                f"topology.n_subsystems={N}",
                "data.T=40",  # (the fine regime overrides it)
                f"data.derivative={estimator}",
                f"data.noise_std={sigma}",
                f"design.residual_tol={max(tol, 1e-6) if estimator == 'exact' else 1.0}",
                f"design.eq_tol={tol}",
                f"design.b_tol={max(tol, 1e-6)}",
                "sim.enabled=false",
                "parallel.progress=false",
                "checks.clf_box=1.0",
                *extra,
            ]
        )
    )
    t_design = time.perf_counter() - t0
    b, m = r.block, r.metrics
    ok = b.ok
    e_i = np.abs(b.K[ok][:, 0, 2:] - TRUE_K2).max(axis=1)  # per verified subsystem
    err = e_i.max() if ok.any() else np.nan
    med = float(np.median(e_i)) if ok.any() else np.nan
    clf = (m.get("guarantees") or {}).get("clf") or {}
    cl = {}
    if m["certified"]:
        cl = equivalent_control_run(
            r.network, r.block, SIM, EquivalentSettings(horizon=1.0), seed=0,
            kappa=r.certificate.kappa,
        )  # fmt: skip
    return {
        "regime": regime,
        "variant": variant,
        "derivative": est,
        "noise_std": sigma,
        "N": N,
        "verified_fraction": ok.mean(),
        "certified": m["certified"],
        "kappa": m["kappa"],
        "alpha1_min": float(np.nanmin(b.scalars["alpha1"])) if ok.any() else np.nan,
        "max_cancellation_error": err,
        "median_cancellation_error": med,
        "Theta_max": float(np.nanmax(b.scalars["Theta"])) if ok.any() else np.nan,
        "clf_margin": clf.get("worst_margin", np.nan),
        "sim_band_ratio": cl.get("max_abs_sigma_over_band", np.nan),
        "sim_final_norm": cl.get("final_norm_inf", np.nan),
        "sim_mismatch_x0": cl.get("transient_mismatch_x0", np.nan),
        "ueq_rel_l2": cl.get("rel_l2_error", np.nan),
        "design_s": t_design,
        "derivative_s": float(m["stage_s"].get("data", np.nan)),
        "wall_s": time.perf_counter() - t0,
    }


def _plot(df, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(16, 3.4))
    for key, g in df.groupby(["regime", "variant", "derivative"]):
        x = g["noise_std"].replace(0.0, 1e-10)
        lab = ", ".join(str(k) for k in key)
        ax[0].semilogx(x, g["verified_fraction"], "o-", label=lab)
        ax[1].loglog(x, g["max_cancellation_error"], "o-", label=lab)
        ax[2].loglog(x, g["sim_band_ratio"], "o-", label=lab)
        ax[3].loglog(x, g["ueq_rel_l2"], "o-", label=lab)
    ax[0].set(xlabel="noise std (0 drawn at 1e-10)", ylabel="verified fraction")
    ax[1].set(xlabel="noise std", ylabel="max |K2 - K2_true|")
    ax[2].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[2].set(xlabel="noise std", ylabel="max |sigma| / band (ISM, 1 s)")
    ax[3].set(xlabel="noise std", ylabel="|u_eq + gamma|_2 / |gamma|_2")
    ax[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def main(argv: list[str] | None = None) -> int:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", choices=("paper", "estimators", "all"), default="all")
    args = ap.parse_args(argv)
    out = REPO / "outputs"
    out.mkdir(exist_ok=True)
    for which in ("paper", "estimators") if args.set == "all" else (args.set,):
        rows = []
        for _, regime, variant, est, sigma, N, extra in _cases(which):
            rows.append(_one(regime, variant, est, sigma, N, extra))
            print(rows[-1], flush=True)
        df = pd.DataFrame(rows)
        stem = "noise_sweep" if which == "paper" else f"noise_sweep_{which}"
        df.to_csv(out / f"{stem}.csv", index=False)
        (out / f"{stem}.md").write_text(df.to_markdown(index=False, floatfmt=".3g"))
        _plot(df, out / f"{stem}.png")
        print(df.to_markdown(index=False, floatfmt=".3g"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
