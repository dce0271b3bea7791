"""Command-line entry points: ``ddism-lab`` (the Hydra main) and ``ddism-table``.

``ddism-lab [-m] [overrides...]`` composes ``conf/``, validates it (:mod:`ddism_lab.config`),
runs :func:`ddism_lab.pipeline.run` and writes into the Hydra output directory

* ``config.yaml``, ``metrics.json``, ``design.parquet``, ``COMPLETE`` (the pipeline),
* ``timings.json`` (this module: the job's wall time beside the pipeline's stage times),
* ``FAILED`` (this module, instead of ``COMPLETE``) with the one-line reason when the job
  raised; the traceback goes to the job's log file ``ddism_lab.log``.

A folder with neither marker was killed (or is still running): ``ddism-table`` reports it as
``incomplete``. With ``resume=true`` a job whose folder already holds ``COMPLETE`` and a readable
``metrics.json`` for the same config prints ``skipped (complete)`` and returns, so relaunching a
sweep into the same ``hydra.sweep.dir`` runs only the missing jobs.

Exit codes: 0 success; 1 the network was not certified (single run) or a job raised; 2 a config
error (before any design work). In a multirun an uncertified job is a result, not an error: it is
reported and the sweep goes on.
"""

from __future__ import annotations

import json
import logging
import os
import re
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from ddism_lab.config import CONF_DIR, CONF_SOURCE

log = logging.getLogger("ddism_lab")

__all__ = ["main", "table_main", "check_group_overrides", "job_is_complete", "CONF_DIR"]

#: Marker files written into a job's output folder.
COMPLETE = "COMPLETE"
FAILED = "FAILED"

_PLAIN_VALUE = re.compile(r"^[A-Za-z0-9_.\-/]+$")


class JobFailed(RuntimeError):
    """A multirun job raised; the sweep goes on and exits non-zero at the end."""


# ------------------------------------------------------------------------------ pre-checks
def check_group_overrides(argv: Sequence[str], conf_dir: str | Path = CONF_DIR) -> str | None:
    """Return an error message if an override selects a config-group option that does not exist.

    Hydra reports a missing option too, but with its whole search path; this gives one line that
    names the key and lists the options (and, for ``topology``, the builders that exist).

    Parameters
    ----------
    argv : sequence of str
        Command-line arguments (flags are ignored; sweep values ``a,b`` are checked one by one).
    conf_dir : path
        The config tree.

    Returns
    -------
    str or None

    Examples
    --------
    >>> check_group_overrides(["experiment=smoke", "design.kappa=2"]) is None
    True
    >>> print(check_group_overrides(["topology=hypercube"]))  # doctest: +ELLIPSIS
    topology=hypercube: no such option in conf/topology/; known: binary_tree, ...
    """
    conf = Path(conf_dir)
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+~").split("@", 1)[0]
        if not key or "." in key or not (conf / key).is_dir():
            continue
        for option in value.split(","):
            option = option.strip()
            if not option or option == "null" or not _PLAIN_VALUE.match(option):
                continue
            if not (conf / key / f"{option}.yaml").is_file():
                known = sorted(p.stem for p in (conf / key).glob("*.yaml"))
                msg = f"{key}={option}: no such option in conf/{key}/; known: {', '.join(known)}"
                if key == "topology":
                    from ddism_lab.topology import TOPOLOGIES

                    msg += f" (topology builders: {', '.join(TOPOLOGIES)})"
                return msg
    return None


# ------------------------------------------------------------------------------ job helpers
def _job_dir() -> Path | None:
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except Exception:  # noqa: BLE001 - not running under Hydra
        return None


def _is_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001
        return False


def job_is_complete(out: Path) -> bool:
    """``True`` when ``out`` holds the ``COMPLETE`` marker and a readable ``metrics.json``."""
    out = Path(out)
    if not (out / COMPLETE).is_file():
        return False
    try:
        json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return False
    return True


def _diff_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two plain configs differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for key in sorted(set(a) | set(b), key=str):
            out += _diff_keys(a.get(key), b.get(key), f"{prefix}{key}.")
        return out
    return [] if a == b else [prefix.rstrip(".") or "<root>"]


def _config_difference(out: Path, plain: dict) -> list[str]:
    """Dotted keys whose value differs from the config stored in ``out/config.yaml``.

    ``resume`` itself is ignored (the first launch usually had ``resume=false``).
    """
    from omegaconf import OmegaConf

    try:
        stored = OmegaConf.to_container(OmegaConf.load(out / "config.yaml"), resolve=True)
    except Exception:  # noqa: BLE001 - unreadable: treat as different
        return ["config.yaml"]
    if not isinstance(stored, dict):
        return ["config.yaml"]
    return [k for k in _diff_keys(stored, dict(plain)) if k != "resume"]


def _mark_failed(out: Path | None, reason: str) -> None:
    if out is None:
        return
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / COMPLETE).unlink(missing_ok=True)
        tmp = out / (FAILED + ".tmp")
        tmp.write_text(reason.rstrip() + "\n")
        os.replace(tmp, out / FAILED)
    except OSError:  # pragma: no cover - a read-only folder must not hide the real error
        pass


def _log_to_files(text: str) -> None:
    """Append ``text`` to the file handlers of the root logger only (the job's log file)."""
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            try:
                handler.acquire()
                handler.stream.write(text if text.endswith("\n") else text + "\n")
                handler.flush()
            except (OSError, ValueError):  # pragma: no cover - closed or read-only
                pass
            finally:
                handler.release()


def _write_timings(out: Path, job_wall_s: float, metrics: dict) -> None:
    from ddism_lab.pipeline import write_json_atomic

    write_json_atomic(
        out / "timings.json",
        {
            "job_wall_s": job_wall_s,
            "design_wall_s": metrics.get("design_wall_s"),
            "stage_s": metrics.get("stage_s"),
            "rt_s_per_subsystem": metrics.get("rt_s_per_subsystem"),
            "N": metrics.get("N"),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "pid": os.getpid(),
        },
    )


def _config_error(out: Path | None, exc: BaseException) -> NoReturn:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    _mark_failed(out, f"config error: {msg}")
    print(f"ddism-lab: config error: {msg}", file=sys.stderr)
    raise SystemExit(2)


# ------------------------------------------------------------------------------ Hydra task
def _hydra_main(cfg: Any) -> float | None:
    from ddism_lab.config import CONFIG_ERRORS, to_plain, validate_config

    t0 = time.perf_counter()
    out = _job_dir()
    multirun = _is_multirun()
    try:
        settings = validate_config(cfg)
    except CONFIG_ERRORS as exc:
        _config_error(out, exc)
    if settings.resume and out is not None and job_is_complete(out):
        diff = _config_difference(out, to_plain(cfg))
        if not diff:
            print(f"ddism-lab: skipped (complete): {out}")
            return json.loads((out / "metrics.json").read_text()).get("kappa")
        shown = ", ".join(diff[:5]) + (", ..." if len(diff) > 5 else "")
        print(f"ddism-lab: re-running {out}: its stored config differs in {shown}")

    from ddism_lab.pipeline import failure_reason, run

    if out is not None:  # a stale marker of an earlier attempt
        (out / FAILED).unlink(missing_ok=True)
    try:
        result = run(cfg)
    except CONFIG_ERRORS as exc:
        _config_error(out, exc)
    except Exception as exc:  # noqa: BLE001 - reported in one line, traceback in the log
        reason = f"{type(exc).__name__}: {exc}".strip().splitlines()[0]
        trace = traceback.format_exc()
        log.error("run failed: %s", reason)
        _log_to_files(trace)
        _mark_failed(out, f"{reason}\n\n{trace}")
        where = f" (traceback in {out / FAILED})" if out is not None else ""
        print(f"ddism-lab: error: {reason}{where}", file=sys.stderr)
        if multirun:
            raise JobFailed(f"{out}: {reason}") from None
        raise SystemExit(1) from None
    m = result.metrics
    if result.out_dir is not None:
        _write_timings(Path(result.out_dir), time.perf_counter() - t0, m)
    print(
        f"ddism-lab: {m['experiment']} N={m['N']} certified={m['certified']} "
        f"kappa={m['kappa']:.4g} (paper {m['paper'].get('kappa', 'n/a')}) "
        f"alpha1={m['alpha1']:.4g} verified={m['n_certified']}/{m['N']} "
        f"wall={m['design_wall_s']:.2f}s -> {result.out_dir}"
    )
    reason = failure_reason(result)
    if reason:
        print(f"ddism-lab: FAILED: {reason}", file=sys.stderr)
        if not multirun:
            raise SystemExit(1)
    return m["kappa"]


def main() -> None:
    """``ddism-lab``: compose ``conf/`` with Hydra and run one experiment (or a sweep with -m)."""
    err = check_group_overrides(sys.argv[1:])
    if err:
        print(f"ddism-lab: config error: {err}", file=sys.stderr)
        raise SystemExit(2)
    import hydra

    hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="config")(_hydra_main)()


def table_main(argv: list[str] | None = None) -> int:
    """``ddism-table PATH...``: gather runs into Table I (CSV, Markdown, LaTeX)."""
    from ddism_lab.tables import main as _main

    return _main(argv)


if __name__ == "__main__":  # pragma: no cover
    main()
