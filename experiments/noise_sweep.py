"""How the certificate degrades with measurement noise (beyond the paper's noise-free data).

For each noise level sigma (additive Gaussian noise on the sampled states, and on the
derivative samples when they are "exact"), each derivative estimator, and the plain and the
robust design (``design.robust=true ism.b_estimator=joint``), the paper's ring
(N = 200 here, T = 40 samples) is designed with the a-posteriori tolerances relaxed to the
noise level (``design.residual_tol = design.eq_tol = design.b_tol = max(tol, 100 sigma)``), and
the table reports: the fraction of subsystems verified, whether the network is certified, its
kappa and min alpha1, and -- a simulator-side diagnostic the designer cannot compute -- the
largest error of the nonlinearity cancellation |K2 - K2_true| (true K2 = [-1,-1,0,0,-1,0,-1]).
The certificate is only as good as that error allows: it is a statement about the measured data.
Certified designs are then simulated (ISM from [-1, 1] for 1 s, true plant): ``sim_band_ratio``
is max |sigma| after the first step over the band dt |C B| (Theta + Gamma) (<= 1: Lemma 3 holds),
``sim_final_norm`` the state after 1 s and ``sim_mismatch_x0`` the true sliding mismatch at x(0).
The ``robust+theta`` variant adds ``ism.region=1 ism.theta_rule=robust``: the sliding mismatch
over ``|x| <= 1`` predicted from the noise level of the data is carried into ``Theta_i``
(``Theta_max`` column), which is how that error enters the ISM guarantee. The other variants run
without the precision screen (``ism.region=0``), so their columns describe the ISS certificate.

Usage::

    python experiments/noise_sweep.py            # writes outputs/noise_sweep.{csv,md,png}
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TRUE_K2 = np.array([-1.0, -1.0, 0.0, 0.0, -1.0, 0.0, -1.0])


def main() -> int:
    import pandas as pd

    from ddism_lab.config import compose
    from ddism_lab.pipeline import run
    from ddism_lab.simulate import simulate

    rows = []
    variants = [("plain", e) for e in ("exact", "forward", "savgol")]
    variants += [("robust", "exact"), ("robust+theta", "exact")]
    for variant, estimator in variants:
        for sigma in (0.0, 1e-8, 1e-7, 1e-6, 1e-4, 1e-2):
            tol = max(1e-8, 100 * sigma)
            extra = ["ism.region=0"]
            if variant.startswith("robust"):
                extra = ["design.robust=true", "ism.b_estimator=joint", "data.x0_amplitude=1"]
                extra += (
                    ["ism.region=1.0", "ism.theta_rule=robust"]
                    if variant == "robust+theta"
                    else ["ism.region=0"]
                )
            t0 = time.perf_counter()
            r = run(
                compose(
                    [
                        "experiment=paper_ring",
                        "topology.n_subsystems=200",
                        "data.T=40",
                        f"data.derivative={estimator}",
                        f"data.noise_std={sigma}",
                        f"design.residual_tol={max(tol, 1e-6) if estimator == 'exact' else 1.0}",
                        f"design.eq_tol={tol}",
                        f"design.b_tol={max(tol, 1e-6)}",
                        "sim.enabled=false",
                        "parallel.progress=false",
                        *extra,
                    ]
                )
            )
            b, m = r.block, r.metrics
            ok = b.ok
            err = np.abs(b.K[ok][:, 0, 2:] - TRUE_K2).max() if ok.any() else np.nan
            # the closed loop: ISM from [-1, 1] for 1 s with the true plant
            cl = {"band_ratio": np.nan, "final_norm": np.nan, "mismatch_x0": np.nan}
            if m["certified"]:
                sm = simulate(
                    r.network, b, scenario="ism", x0=1.0, horizon=1.0,
                    kappa=r.certificate.kappa, decimate=100,
                ).metrics  # fmt: skip
                cl = {
                    "band_ratio": sm["max_abs_sigma_after_first_step"] / sm["sigma_band"],
                    "final_norm": sm["final_norm_inf"],
                    "mismatch_x0": sm["transient_mismatch_x0"],
                }
            rows.append(
                {
                    "variant": variant,
                    "derivative": estimator,
                    "noise_std": sigma,
                    "verified_fraction": ok.mean(),
                    "certified": m["certified"],
                    "kappa": m["kappa"],
                    "alpha1_min": float(np.nanmin(b.scalars["alpha1"])) if ok.any() else np.nan,
                    "max_cancellation_error": err,
                    "Theta_max": float(np.nanmax(b.scalars["Theta"])) if ok.any() else np.nan,
                    "sim_band_ratio": cl["band_ratio"],
                    "sim_final_norm": cl["final_norm"],
                    "sim_mismatch_x0": cl["mismatch_x0"],
                    "wall_s": time.perf_counter() - t0,
                }
            )
            print(rows[-1], flush=True)
    df = pd.DataFrame(rows)
    out = REPO / "outputs"
    out.mkdir(exist_ok=True)
    df.to_csv(out / "noise_sweep.csv", index=False)
    (out / "noise_sweep.md").write_text(df.to_markdown(index=False, floatfmt=".3g"))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.2))
    for (var, est), g in df.groupby(["variant", "derivative"]):
        x = g["noise_std"].replace(0.0, 1e-10)
        ax[0].semilogx(x, g["verified_fraction"], "o-", label=f"{var}, {est}")
        ax[1].loglog(x, g["max_cancellation_error"], "o-", label=f"{var}, {est}")
        ax[2].loglog(x, g["sim_band_ratio"], "o-", label=f"{var}, {est}")
    ax[0].set(xlabel="noise std (0 drawn at 1e-10)", ylabel="verified fraction")
    ax[1].set(xlabel="noise std", ylabel="max |K2 - K2_true|")
    ax[2].axhline(1.0, color="k", lw=0.8, ls="--")
    ax[2].set(xlabel="noise std", ylabel="max |sigma| / band (ISM, 1 s)")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(out / "noise_sweep.png", dpi=150)
    print(df.to_markdown(index=False, floatfmt=".3g"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
