"""Command-line entry points: ``ddism-lab`` (the Hydra main) and ``ddism-table``."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")

log = logging.getLogger("ddism_lab")


def _hydra_main(cfg) -> float | None:
    from ddism_lab.config import ConfigError
    from ddism_lab.pipeline import failure_reason, run

    try:
        result = run(cfg)
    except ConfigError as exc:
        print(f"ddism-lab: config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    m = result.metrics
    print(
        f"ddism-lab: {m['experiment']} N={m['N']} certified={m['certified']} "
        f"kappa={m['kappa']:.4g} (paper {m['paper'].get('kappa', 'n/a')}) "
        f"alpha1={m['alpha1']:.4g} verified={m['n_certified']}/{m['N']} "
        f"wall={m['design_wall_s']:.2f}s -> {result.out_dir}"
    )
    reason = failure_reason(result)
    if reason:
        print(f"ddism-lab: FAILED: {reason}", file=sys.stderr)
        raise SystemExit(1)
    return m["kappa"]


def main() -> None:
    """``ddism-lab``: compose ``conf/`` with Hydra and run one experiment (or a sweep with -m)."""
    import hydra

    hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")(_hydra_main)()


def table_main(argv: list[str] | None = None) -> int:
    """``ddism-table PATH...``: gather runs into Table I (CSV, Markdown, LaTeX)."""
    from ddism_lab.tables import main as _main

    return _main(argv)


if __name__ == "__main__":  # pragma: no cover
    main()
