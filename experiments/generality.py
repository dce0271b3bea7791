"""Generality benchmark: random plants through the CLI's path with the defaults (issue 11).

Each plant of :func:`ddism_lab.generator.random_plant` (n = 2-5, m = 1..n, open-loop unstable
ones, extraneous dictionary terms, full and under-actuated B, some without perturbation) is
composed from Hydra overrides as ``ddism-lab`` would and run by ``pipeline.run`` on a small ring
with a short ISS-only and ISM simulation. Printed: the fraction certified in the first round and
in the end, the diverged simulations, the failure reasons by status (every round), the worst
true cancellation error (from the plant) and the gain / spectrum extremes.

Run::

    python experiments/generality.py --plants 200          # about 2-4 min on 2 loaded cores
    python experiments/generality.py --plants 200 --baseline 50   # + 50 with the paper's SDP alone
"""

from __future__ import annotations

import argparse
import collections
import logging
import time

import numpy as np

from ddism_lab.config import compose
from ddism_lab.generator import random_plant
from ddism_lab.pipeline import run


def one(seed: int, args) -> dict:
    g = random_plant(seed)
    cfg = compose(
        [
            "experiment=smoke",
            f"topology.n_subsystems={args.N}",
            "topology.pattern=null",
            "parallel=sequential",
            "logger=none",
            f"sim.engine={args.engine}",
            "sim.n_jobs=1",
            "sim.figures=false",
            "sim.scenarios=[{name: iss_only, controller: iss_only, x0_box: 1.0, horizon: "
            f"{args.horizon}}},{{name: ism, controller: ism, x0_box: 1.0, horizon: {args.horizon}}}]",
            f"design.spectral_rule={args.spectral_rule}",
            *g.overrides(),
        ]
    )
    t0 = time.perf_counter()
    res = run(cfg)
    b, m = res.block, res.metrics
    n = g.n
    out = {
        "seed": seed,
        "n": n,
        "m": g.m,
        "unstable": g.open_loop_unstable,
        "certified": bool(res.certificate.certified),
        "first_round": bool(m["rounds"][0]["n_ok"] == m["N"] and len(m["rounds"]) == 1),
        "rounds": len(m["rounds"]),
        "failures": [r["failures"] for r in m["rounds"]],
        "wall_s": time.perf_counter() - t0,
    }
    if res.certificate.certified:
        out["err"] = float(np.abs(np.einsum("ij,sjk->sik", g.B, b.K[:, :, n:] - g.true_K())).max())
        out["max_K1"] = float(np.abs(b.K[:, :, :n]).max())
        out["fastest"] = float(np.nanmax(b.scalars["fastest_mode"]))
        lam = np.linalg.eigvals(g.A[None] + g.B[None] @ b.K[:, :, :n])
        out["true_euler_margin"] = float(1 - np.abs(1 + 1e-4 * lam).max())
    sims = (m.get("sim") or {}).get("scenarios") or {}
    out["sim"] = {
        k: v.get("status") + ("" if v.get("status") == "ok" else f" ({v.get('message', '')})")
        for k, v in sims.items()
    }
    out["diverged"] = any(
        v.get("diverged") or not np.isfinite(v.get("final_norm_inf", np.nan)) for v in sims.values()
    )
    ism = sims.get("ism", {})
    out["band_ratio"] = float(
        ism.get("max_abs_sigma_after_first_step", np.nan) / ism.get("sigma_band", np.nan)
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--plants", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1000, help="first plant seed (tests use 0..39)")
    ap.add_argument("--N", type=int, default=3, help="ring size")
    ap.add_argument("--horizon", type=float, default=0.02, help="s per scenario")
    ap.add_argument("--engine", default="numpy", help="sim.engine (numpy: no compile per plant)")
    ap.add_argument("--spectral-rule", default="auto", help="design.spectral_rule")
    ap.add_argument(
        "--baseline",
        type=int,
        default=0,
        help="also run the first K plants with design.spectral_rule=off (the paper's SDP alone)",
    )
    args = ap.parse_args()
    logging.getLogger("ddism_lab").setLevel(logging.ERROR)
    runs = [(args.spectral_rule, args.plants)]
    if args.baseline:
        runs.append(("off", args.baseline))
    for rule, count in runs:
        args.spectral_rule = rule
        t0 = time.perf_counter()
        rows = []
        for k in range(count):
            r = one(args.seed + k, args)
            rows.append(r)
            if not r["certified"] or r["diverged"] or set(r["sim"].values()) - {"ok"}:
                print(
                    f"  seed {r['seed']} n={r['n']} m={r['m']}: certified={r['certified']} "
                    f"diverged={r['diverged']} failures={r['failures']} sim={r['sim']}"
                )
        summarise(rows, args, time.perf_counter() - t0)


def summarise(rows: list[dict], args, wall: float) -> None:
    """Print the figures of one set of plants."""
    P = len(rows)
    cert = [r for r in rows if r["certified"]]
    by_status: collections.Counter = collections.Counter()
    first_cause: collections.Counter = collections.Counter()
    for r in rows:
        for f in r["failures"]:
            by_status.update(f)
        first = next((f for f in r["failures"] if f), None)
        if first:
            first_cause[max(first, key=first.get)] += 1
    print(
        f"plants: {P} (seeds {args.seed}..{args.seed + P - 1}), ring N={args.N}, "
        f"design.spectral_rule={args.spectral_rule}, {wall:.0f} s"
    )
    print(
        f"  n: {dict(sorted(collections.Counter(r['n'] for r in rows).items()))}, "
        f"under-actuated {sum(r['m'] < r['n'] for r in rows)}, "
        f"open-loop unstable {sum(r['unstable'] for r in rows)}"
    )
    print(f"certified first try (round 0): {sum(r['first_round'] for r in rows) / P:.1%}")
    print(f"certified in the end:          {len(cert) / P:.1%}")
    print(f"diverged simulations:          {sum(r['diverged'] for r in rows)} of {P}")
    print(
        f"scenario statuses:             "
        f"{dict(collections.Counter(s.split(' (')[0] for r in rows for s in r['sim'].values()))}"
    )
    print(f"failures by status (subsystem-rounds, all rounds): {dict(by_status)}")
    print(f"first cause per plant that needed a second round:  {dict(first_cause)}")
    if cert:
        print(
            f"worst true cancellation error |B (K_nl - K_true)|: {max(r['err'] for r in cert):.2e}"
        )
        print(
            f"max |K_1|: median {np.median([r['max_K1'] for r in cert]):.3g}, "
            f"max {max(r['max_K1'] for r in cert):.3g}; fastest mode max "
            f"{max(r['fastest'] for r in cert):.4g} rad/s; min true Euler margin at dt=1e-4 "
            f"{min(r['true_euler_margin'] for r in cert):.3g}"
        )
        br = [r["band_ratio"] for r in cert if np.isfinite(r["band_ratio"])]
        if br:
            print(f"ISM max |sigma| / band: max {max(br):.6f}")
    print(
        f"rounds: {dict(sorted(collections.Counter(r['rounds'] for r in rows).items()))}; "
        f"mean wall per plant {np.mean([r['wall_s'] for r in rows]):.2f} s"
    )


if __name__ == "__main__":
    main()
