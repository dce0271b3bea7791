"""Command-line entry points: ``ddism-lab`` (the Hydra main) and ``ddism-table``.

``ddism-lab [-m] [overrides...]`` composes the config tree (:data:`ddism_lab.config.CONF_DIR`
plus ``--config-dir`` / ``hydra.searchpath``), validates it (:mod:`ddism_lab.config`), runs
:func:`ddism_lab.pipeline.run` and writes into the run folder

* ``config.yaml``, ``metrics.json``, ``design.parquet`` (the pipeline),
* ``timings.json`` (this module: the job's wall time beside the pipeline's stage times),
* ``COMPLETE`` last, after every other artefact, or
* ``FAILED`` (instead of ``COMPLETE``) with the one-line reason when the job ended any other
  way (``interrupted`` for Ctrl-C); the traceback goes to the job's log ``ddism_lab.log``.

A folder with neither marker was killed (or is still running): ``ddism-table`` reports it as
``incomplete``. Run folders are ``<outputs>/runs/<experiment>/<date>_<time>_<suffix>`` and
sweeps ``<outputs>/multirun/<date>_<time>_<suffix>/<job>``: the suffix is unique per launch, so
runs and sweeps started in the same second never share a folder. With ``resume=true`` a job
whose folder already holds ``COMPLETE`` and a readable ``metrics.json`` for the same config
prints ``skipped (complete)`` and returns, so relaunching a sweep into the same
``hydra.sweep.dir`` runs only the missing jobs.

Exit codes (:class:`Exit`; a sweep exits with the largest code of its jobs):

==== ===================================================================================
0    success (the network is certified)
1    the network was not certified (a result: in a sweep the other jobs go on)
2    config error: composition (unknown option or key, wrong type, null group) or
     validation (ranges, shapes, NaN/inf, ...); nothing was designed
3    the run raised (an unexpected error; the traceback is in the run's log)
4    too large: the up-front memory estimate refuses the size, or the run ran out of memory
130  interrupted (SIGINT, Ctrl-C)
143  terminated (SIGTERM)
==== ===================================================================================

Worker processes end with the run (loky workers die with their parent, also on SIGKILL).
"""

from __future__ import annotations

import contextlib
import enum
import json
import logging
import os
import re
import signal
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ddism_lab.config import CONF_DIR, CONF_SOURCE

log = logging.getLogger("ddism_lab")

__all__ = [
    "main",
    "table_main",
    "check_group_overrides",
    "precheck",
    "refused_folder",
    "run_job",
    "job_is_complete",
    "CONF_DIR",
    "Exit",
]

#: Marker files written into a job's output folder.
COMPLETE = "COMPLETE"
FAILED = "FAILED"

_PLAIN_VALUE = re.compile(r"^[A-Za-z0-9_.\-/]+$")


class Exit(enum.IntEnum):
    """``ddism-lab``'s exit codes (see the module docstring)."""

    OK = 0
    NOT_CERTIFIED = 1
    CONFIG = 2
    RUN_ERROR = 3
    TOO_LARGE = 4
    INTERRUPTED = 130
    TERMINATED = 143


class JobFailed(RuntimeError):
    """A multirun job in another process failed; the sweep goes on and exits non-zero."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so every stage unwinds and cleans up."""


#: Exit codes of the jobs of the current invocation (a sweep exits with the largest).
_JOB_CODES: list[int] = []
#: Set by :func:`main` to its process id; a launcher's worker process (joblib, submitit)
#: inherits it and reports a failed job to Hydra instead of recording it.
_MAIN_PID_ENV = "DDISM_LAB_MAIN_PID"


# ------------------------------------------------------------------------------ pre-checks
def _search_dirs(config_dir: str | None, overrides: Sequence[str]) -> list[Path]:
    """The config tree, ``--config-dir`` and the file entries of ``hydra.searchpath=[...]``."""
    dirs = [Path(CONF_DIR)]
    if config_dir:
        dirs.append(Path(config_dir).expanduser().resolve())
    for arg in overrides:
        key, _, value = arg.partition("=")
        if key.lstrip("+~") != "hydra.searchpath":
            continue
        for entry in value.strip("[]").split(","):
            entry = entry.strip().strip("'\"")
            if entry.startswith("pkg://"):
                try:
                    from importlib.resources import files

                    dirs.append(Path(str(files(entry[6:].replace("/", ".")))))
                except (ModuleNotFoundError, TypeError, ValueError):
                    continue
            elif entry:
                dirs.append(Path(entry.removeprefix("file://")).expanduser().resolve())
    return dirs


def check_group_overrides(
    argv: Sequence[str], conf_dir: str | Path | Sequence[str | Path] = CONF_DIR
) -> str | None:
    """Return an error message if an override selects a config-group option that does not exist.

    Hydra reports a missing option too, but with its whole search path; this gives one line that
    names the key and lists the options of every searched tree (and, for ``topology``, the
    builders that exist). ``group=null`` is refused (a run needs every group).

    Parameters
    ----------
    argv : sequence of str
        Command-line arguments (flags are ignored; sweep values ``a,b`` are checked one by one).
    conf_dir : path or sequence of paths
        The config trees searched (the repository's, ``--config-dir``, ``hydra.searchpath``).

    Returns
    -------
    str or None

    Examples
    --------
    >>> check_group_overrides(["experiment=smoke", "design.kappa=2"]) is None
    True
    >>> print(check_group_overrides(["topology=hypercube"]))  # doctest: +ELLIPSIS
    topology=hypercube: no such option in conf/topology/; known: binary_tree, ...
    >>> print(check_group_overrides(["topology=null"]))  # doctest: +ELLIPSIS
    topology=null: a run needs a topology; choose one of: binary_tree, ...
    """
    trees = [Path(conf_dir)] if isinstance(conf_dir, str | Path) else [Path(c) for c in conf_dir]
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+~").split("@", 1)[0]
        groups = [t / key for t in trees if (t / key).is_dir()]
        if not key or "." in key or key.startswith("hydra") or not groups:
            continue
        known = sorted({p.stem for g in groups for p in g.glob("*.yaml")})
        for option in value.split(","):
            option = option.strip()
            if option == "null" or (not option and value.strip() == ""):
                if key == "local":
                    continue
                article = "an" if key[0] in "aeiou" else "a"
                return (
                    f"{key}={value}: a run needs {article} {key}; choose one of: {', '.join(known)}"
                )
            if not option or not _PLAIN_VALUE.match(option):
                continue
            if not any((g / f"{option}.yaml").is_file() for g in groups):
                where = " or ".join(
                    f"conf/{key}/" if g.parent == Path(CONF_DIR) or len(trees) == 1 else f"{g}/"
                    for g in groups
                )
                msg = f"{key}={option}: no such option in {where}; known: {', '.join(known)}"
                if key == "topology":
                    from ddism_lab.topology import TOPOLOGIES

                    msg += f" (topology builders: {', '.join(TOPOLOGIES)})"
                return msg
    return None


def _composition_message(exc: BaseException) -> str:
    """One line from Hydra's composition error (the key named, Hydra's search path dropped)."""
    text = str(exc).strip()
    cause = exc.__cause__ or exc.__context__
    first = text.splitlines()[0] if text else type(exc).__name__
    if cause is not None and str(cause).strip():
        lines = [ln.strip() for ln in str(cause).strip().splitlines() if ln.strip()]
        key = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("full_key:")), "")
        detail = lines[0]
        if key and key not in detail:
            detail = f"{key}: {detail}"
        return f"{first.rstrip('.')}: {detail}"
    if "Could not find" in first or "Could not load" in first:
        first = first.split("\n")[0]
    return first


def precheck(argv: Sequence[str]) -> str | None:
    """Compose every job of the command line outside Hydra's run; one line on the first error.

    The group options are checked first (:func:`check_group_overrides`); then each sweep value
    is composed once (the first value of every other swept key), so a wrong type, an unknown
    key in a file or an unparsable override is refused before any work (the would-be folder,
    :func:`refused_folder`, gets ``FAILED``).
    """
    from hydra._internal.utils import get_args_parser

    try:
        args = get_args_parser().parse_args(list(argv))
    except SystemExit:  # argparse printed its message
        return "could not parse the command line (see ddism-lab --help)"
    if args.help or args.hydra_help or args.info or args.shell_completion or args.config_path:
        return None
    overrides = list(args.overrides)
    err = check_group_overrides(overrides, _search_dirs(args.config_dir, overrides))
    if err:
        return err
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    parsed = []
    for arg in overrides:
        try:
            parsed += parser.parse_overrides([arg])
        except Exception as exc:  # noqa: BLE001 - Hydra's parse error, reported in one line
            msg = _one_line(exc).split(": ", 1)[-1]
            return f"cannot parse the override {arg!r}: {msg} (quote values with brackets or spaces)"
    variants: list[list[str]] = []
    base = []
    sweeps = []
    for ov in parsed:
        if ov.is_sweep_override() and ov.is_discrete_sweep():
            key = ov.get_key_element()
            values = [f"{key}={v}" for v in ov.sweep_string_iterator()]
            base.append(values[0])
            sweeps.append((len(base) - 1, values))
        elif ov.is_sweep_override():
            return None  # a range/interval sweep: left to the sweeper
        else:
            base.append(f"{ov.get_key_element()}={ov.get_value_element_as_str()}")
    variants.append(base)
    for pos, values in sweeps:
        for v in values[1:]:
            variants.append([*base[:pos], v, *base[pos + 1 :]])
    extra = []
    if args.config_dir:
        have = [o for o in base if o.split("=", 1)[0].lstrip("+") == "hydra.searchpath"]
        entry = f"file://{Path(args.config_dir).expanduser().resolve()}"
        if not have:
            extra = [f"hydra.searchpath=[{entry}]"]
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    _COMPOSED.clear()
    for variant in variants:
        ov = [o for o in variant if not o.startswith("hydra.searchpath")] + extra + [
            o for o in variant if o.startswith("hydra.searchpath")
        ]
        GlobalHydra.instance().clear()
        try:
            with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
                cfg = compose(args.config_name or "config", overrides=ov, return_hydra_config=True)
            if len(variants) == 1 and not args.multirun:
                _COMPOSED.append(cfg)  # the one run's config (its scenario workers start now)
        except Exception as exc:  # noqa: BLE001 - any composition error: one line
            return _composition_message(exc)
        finally:
            GlobalHydra.instance().clear()
    return None


#: The config :func:`precheck` composed for a single run (not a sweep).
_COMPOSED: list[Any] = []


def _prestart_scenario_workers() -> None:
    """Start the scenario workers of the checked single run now, before Hydra composes it
    again and the network is built: they import the simulator meanwhile and the run takes
    them (:func:`ddism_lab.simulate.scenarios.take_workers`), so the kernel compile that one
    of them does beside the design starts about a second earlier."""
    if not _COMPOSED:
        return
    try:
        from omegaconf import OmegaConf

        from ddism_lab.simulate.scenarios import prestart_workers, scenario_workers
        from ddism_lab.simulate.settings import SimSettings

        cfg = _COMPOSED.pop()
        sim = SimSettings.from_config(OmegaConf.to_container(cfg.sim, resolve=True))
        n = scenario_workers(sim) if sim.engine == "numba" else 0
    except Exception:  # noqa: BLE001 - the run validates its config itself
        return
    if n > 1:
        prestart_workers(n)


def refused_folder(argv: Sequence[str]) -> Path | None:
    """The run (or sweep) folder of a command line refused while composing, to mark it FAILED.

    Composed from the overrides that place the folder (``hydra.*``, ``paths.*``,
    ``experiment_name``) and the requested experiment's name, so the refused run lands where
    the user looks for it (``outputs/runs/<experiment>/<date>_<time>_<suffix>``); ``None`` when
    even that cannot be composed.
    """
    from hydra._internal.utils import get_args_parser

    try:
        args = get_args_parser().parse_args(list(argv))
    except SystemExit:
        return None
    keep: list[str] = []
    name = None
    for arg in args.overrides:
        key, _, value = arg.partition("=")
        key = key.lstrip("+~")
        if key.startswith(("hydra.", "paths.")) and "," not in value:
            keep.append(arg)
        elif key == "experiment_name":
            name = value
        elif key == "experiment" and _PLAIN_VALUE.match(value) and "," not in value:
            name = name or value
    if name and _PLAIN_VALUE.match(name) and name != "null":
        keep.append(f"experiment_name={name}")
    if args.config_dir:
        keep.append(f"hydra.searchpath=[file://{Path(args.config_dir).expanduser().resolve()}]")
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(args.config_name or "config", overrides=keep, return_hydra_config=True)
        key = "hydra.sweep.dir" if args.multirun else "hydra.run.dir"
        return Path(str(OmegaConf.select(cfg, key)))
    except Exception:  # noqa: BLE001 - no folder rather than a second error
        return None
    finally:
        GlobalHydra.instance().clear()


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


def _write_marker(out: Path, name: str, text: str) -> None:
    tmp = out / f".{name}.{os.getpid()}.tmp"
    tmp.write_text(text.rstrip() + "\n")
    os.replace(tmp, out / name)


def _mark_failed(out: Path | None, reason: str) -> None:
    if out is None:
        return
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / COMPLETE).unlink(missing_ok=True)
        for tmp in out.rglob("*.tmp"):  # a writer interrupted between its write and rename
            tmp.unlink(missing_ok=True)
        _write_marker(out, FAILED, reason)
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
    from ddism_lab.util import write_json_atomic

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


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _classify(exc: BaseException) -> tuple[Exit, str]:
    """Exit code and one-line reason of whatever ended a job."""
    from ddism_lab.config import CONFIG_ERRORS
    from ddism_lab.errors import TooLargeError

    if isinstance(exc, Terminated):
        return Exit.TERMINATED, "terminated (SIGTERM)"
    if isinstance(exc, KeyboardInterrupt):
        return Exit.INTERRUPTED, "interrupted"
    if isinstance(exc, TooLargeError):
        return Exit.TOO_LARGE, f"too large: {_one_line(exc)}"
    if isinstance(exc, MemoryError):
        return Exit.TOO_LARGE, f"out of memory: {_one_line(exc)}"
    if isinstance(exc, CONFIG_ERRORS):
        return Exit.CONFIG, f"config error: {_one_line(exc)}"
    return Exit.RUN_ERROR, f"error: {type(exc).__name__}: {_one_line(exc)}"


def _fail(out: Path | None, exc: BaseException, multirun: bool) -> None:
    """Mark the folder FAILED, print one line, end the workers; exit (or record, in a sweep)."""
    from ddism_lab.parallel import shutdown_workers

    code, reason = _classify(exc)
    shutdown_workers(kill=True)
    trace = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    _log_to_files(f"[ddism_lab] run failed ({int(code)}): {reason}\n{trace}")
    _mark_failed(out, f"{reason}\n\nexit code {int(code)}\n\n{trace}")
    where = f" [{out}]" if out is not None else ""
    print(f"ddism-lab: {reason}{where}", file=sys.stderr, flush=True)
    interrupted = code in (Exit.INTERRUPTED, Exit.TERMINATED)
    if multirun and not interrupted:
        if os.environ.get(_MAIN_PID_ENV, str(os.getpid())) != str(os.getpid()):
            # a launcher's worker process: Hydra carries the failure to the sweep's exit code
            raise JobFailed(f"{out}: {reason}") from None
        _JOB_CODES.append(int(code))
        return
    raise SystemExit(int(code)) from None


# ------------------------------------------------------------------------------ Hydra task
def _hydra_main(cfg: Any) -> float | None:
    return run_job(cfg, _job_dir(), multirun=_is_multirun())


def run_job(cfg: Any, out: Path | None, *, multirun: bool = False) -> float | None:
    """One ``ddism-lab`` job on a composed config, writing into ``out``.

    Validates, runs the pipeline, writes ``timings.json`` and then ``COMPLETE``; whatever ends
    the job otherwise is marked ``FAILED`` in ``out`` with one console line and the exit code
    of :class:`Exit` (raised as :class:`SystemExit`; recorded instead in a sweep, which goes
    on). Returns the network's kappa.
    """
    from ddism_lab.config import to_plain

    try:  # the run's own settings (a network of classes validates each class in the pipeline)
        from ddism_lab.network_config import root_settings as validate
    except ImportError:  # pragma: no cover - an older pipeline
        from ddism_lab.config import validate_config as validate

    t0 = time.perf_counter()
    try:
        settings = validate(cfg)
        if settings.resume and out is not None and job_is_complete(out):
            diff = _config_difference(out, to_plain(cfg))
            if not diff:
                print(f"ddism-lab: skipped (complete): {out}")
                return json.loads((out / "metrics.json").read_text()).get("kappa")
            shown = ", ".join(diff[:5]) + (", ..." if len(diff) > 5 else "")
            print(f"ddism-lab: re-running {out}: its stored config differs in {shown}")
        from ddism_lab.pipeline import failure_reason, run

        if settings.parallel.backend == "dask":  # one Client for the whole run, started now
            from ddism_lab.parallel import dask_client, effective_jobs

            par = settings.parallel
            with dask_client(
                par.address,
                n_workers=effective_jobs(par.n_jobs),
                dashboard=par.dashboard,
                warm=("ddism_lab.network_design",),  # where the shard task lives
            ) as client:
                if par.dashboard:
                    print(f"ddism-lab: Dask dashboard at {client.dashboard_link}")

        if out is not None:  # a stale marker of an earlier attempt
            (out / FAILED).unlink(missing_ok=True)
            (out / COMPLETE).unlink(missing_ok=True)
        import inspect

        # COMPLETE is this module's to write, after timings.json (older pipelines write it)
        kw = {"mark_complete": False} if "mark_complete" in inspect.signature(run).parameters else {}
        result = run(cfg, **kw)
        m = result.metrics
        if result.out_dir is not None:
            done = Path(result.out_dir)
            (done / COMPLETE).unlink(missing_ok=True)
            _write_timings(done, time.perf_counter() - t0, m)
            _write_marker(done, COMPLETE, "ok")  # last, after every other artefact
    except BaseException as exc:  # noqa: BLE001 - every ending is marked
        if isinstance(exc, SystemExit):
            raise
        _fail(out, exc, multirun)
        return None
    print(
        f"ddism-lab: {m['experiment']} N={m['N']} certified={m['certified']} "
        f"kappa={m['kappa']:.4g} (paper {m['paper'].get('kappa', 'n/a')}) "
        f"alpha1={m['alpha1']:.4g} verified={m['n_certified']}/{m['N']} "
        f"wall={m['design_wall_s']:.2f}s -> {result.out_dir}"
    )
    reason = failure_reason(result)
    if reason:
        print(f"ddism-lab: not certified: {reason}", file=sys.stderr)
        if not multirun:
            raise SystemExit(int(Exit.NOT_CERTIFIED))
        _JOB_CODES.append(int(Exit.NOT_CERTIFIED))
    return m["kappa"]


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated()


def _teardown_code() -> int:
    """The exit code of the invocation being torn down (inside ``main``'s ``finally``)."""
    exc = sys.exc_info()[1]
    if isinstance(exc, SystemExit):
        return exc.code if isinstance(exc.code, int) else int(Exit.ERROR)
    if exc is not None:
        return int(Exit.ERROR)
    return max(_JOB_CODES, default=0)


def _exit_on_signal_with(code: int) -> None:
    """Once every job has ended and been marked: SIGINT/SIGTERM exit with ``code`` at once.

    The teardown (worker shutdown, interpreter exit) has nothing left to interrupt; without
    this, a Ctrl-C in that window killed a completed run's process with -SIGINT.
    """

    def _now(signum: int, frame: Any) -> None:
        os._exit(code)

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError):  # not the main thread
            signal.signal(sig, _now)


def main(argv: Sequence[str] | None = None) -> None:
    """``ddism-lab``: compose the config with Hydra and run one experiment (or a sweep with -m).

    With ``argv=None`` (the console script, ``python -m ddism_lab``) the process ends with
    ``os._exit`` once every job has ended, been marked and its workers stopped: the
    interpreter's teardown (seconds, with numba and the solvers loaded) has nothing left to
    write, and a signal in it could not change what the run folder says. In-process callers
    pass ``argv`` and get :class:`SystemExit` as documented in :func:`run_cli`.
    """
    if argv is not None:
        run_cli(argv)
        return
    code = 0
    try:
        run_cli(None)
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:  # a message (as sys.exit would print it)
            print(exc.code, file=sys.stderr)
            code = 1
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_cli(argv: Sequence[str] | None = None) -> None:
    """``ddism-lab``: compose the config with Hydra and run one experiment (or a sweep with -m).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``); for calling the CLI in-process.

    Raises
    ------
    SystemExit
        With the codes of :class:`Exit` (0 is returned normally).
    """
    args = list(sys.argv[1:] if argv is None else argv)
    _JOB_CODES.clear()
    os.environ[_MAIN_PID_ENV] = str(os.getpid())
    old_term = signal.getsignal(signal.SIGTERM)
    old_argv = sys.argv
    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # pragma: no cover - not the main thread
        old_term = None
    try:
        err = precheck(args)
        if err:
            out = refused_folder(args)
            _mark_failed(out, f"config error: {err}\n\nexit code {int(Exit.CONFIG)}\n\n"
                         f"command line: {' '.join(args)}")
            where = f" [{out}]" if out is not None else ""
            print(f"ddism-lab: config error: {err}{where}", file=sys.stderr)
            raise SystemExit(int(Exit.CONFIG))
        _prestart_scenario_workers()
        import hydra
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()
        sys.argv = [old_argv[0] if old_argv else "ddism-lab", *args]
        hydra.main(version_base="1.3", config_path=CONF_SOURCE, config_name="config")(
            _hydra_main
        )()
    except KeyboardInterrupt as exc:  # outside a job (composition, launch)
        from ddism_lab.parallel import shutdown_workers

        shutdown_workers(kill=True)
        code, reason = _classify(exc)
        print(f"ddism-lab: {reason}", file=sys.stderr)
        raise SystemExit(int(code)) from None
    finally:
        sys.argv = old_argv
        if argv is None:  # the console script: a signal during the teardown ends it at once
            _exit_on_signal_with(_teardown_code())
        from ddism_lab.parallel import shutdown_workers
        from ddism_lab.simulate.scenarios import discard_workers

        discard_workers()  # scenario workers started for a run that did not take them
        shutdown_workers()  # the invocation's workers (shared by a sweep's jobs) and Dask client
        if old_term is not None and argv is not None:  # in-process callers get theirs back
            signal.signal(signal.SIGTERM, old_term)
    if _JOB_CODES and max(_JOB_CODES):
        raise SystemExit(max(_JOB_CODES))


def table_main(argv: list[str] | None = None) -> int:
    """``ddism-table PATH...``: gather runs into Table I (CSV, Markdown, LaTeX)."""
    from ddism_lab.tables import main as _main

    return _main(argv)


if __name__ == "__main__":  # pragma: no cover
    main()
