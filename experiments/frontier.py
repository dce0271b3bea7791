"""The certifiable-size frontier of the paper's fully connected network.

For the all-to-all network every subsystem receives from the N - 1 others with weight w, so
``rho_i = (N - 1) w^2 ||pattern||^2 / mu`` and every ``x_j`` feeds the N - 1 others: (eq.
``comp con``) ``Xi = -kappa + (N - 1)^2 w^2 ||pattern||^2 / (mu alpha1(kappa))``, and the network
is certifiable iff ``N - 1 < sqrt(kappa alpha1(kappa) mu) / (w ||pattern||)``. ``alpha1(kappa)`` comes from
the Theorem-2 SDP on collected data (the smallest over a sample of subsystems). The frontier is
reported for the paper's ``kappa_i = 2`` and for the best ``kappa`` (tuned), against the paper's
N = 1000, and checked by real design runs 5 % below and above it.

Usage::

    python experiments/frontier.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    from ddism_lab.config import compose, validate_config
    from ddism_lab.data import collect_trajectories
    from ddism_lab.design.tuning import alpha1_curve
    from ddism_lab.network import build_network
    from ddism_lab.pipeline import run
    from ddism_lab.plant import Plant

    s = validate_config(compose(["experiment=paper_fully_connected"]))
    net = build_network(s.plant, s.dictionary, s.topology)
    idx = np.arange(16)
    D, Dn = net.coupling_for(idx)
    ds = collect_trajectories(Plant(net.plant), s.data, idx, D, Dn, seed=s.seed, round_=10**6)
    grid = np.unique(np.concatenate([np.geomspace(0.05, 20, 80), [s.kappa]]))
    curve = alpha1_curve(ds, net.dictionary, s.design.iss, grid=grid, mu=s.mu)
    w = float(s.topology["weight"])
    pnorm2 = float(np.linalg.norm(net.pattern, 2)) ** 2
    cap = np.sqrt(curve.kappa * curve.alpha1 * s.mu / (w**2 * pnorm2))
    k_paper = int(np.flatnonzero(np.isclose(curve.kappa, s.kappa))[0])
    n_paper = 1 + int(np.floor(cap[k_paper]))
    best = int(np.nanargmax(cap))
    n_best = 1 + int(np.floor(cap[best]))
    print(f"alpha1(kappa={s.kappa}) = {curve.alpha1[k_paper]:.4f}")
    print(f"frontier with the paper's kappa_i={s.kappa}: N_max = {n_paper:,} (paper used N=1000)")
    print(f"frontier with the best kappa={curve.kappa[best]:.3g}: N_max = {n_best:,}")
    # check by real runs just below and above the frontier (paper's kappa_i, weight)
    for N in (int(0.95 * n_paper), int(1.05 * n_paper)):
        t0 = time.perf_counter()
        r = run(
            compose(
                [
                    "experiment=paper_fully_connected",
                    f"topology.n_subsystems={N}",
                    "parallel.progress=false",
                    "sim.enabled=false",
                ]
            )
        )
        print(
            f"N={N:,} (predicted frontier {n_paper:,}): certified={r.metrics['certified']} "
            f"max Xi={r.metrics['max_Xi']:.4g} ({time.perf_counter() - t0:.1f} s)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
