"""Progress feedback for long work: a tqdm bar on a terminal, plain lines otherwise.

:func:`progress` returns a :class:`tqdm.tqdm` bar when ``file`` (default: stderr) is a terminal.
When it is not (a log file, a pipe, CI), every tqdm frame would land in the file as a
carriage-return-separated line; instead a :class:`LineProgress` prints one plain line per
update, at most one every ``min_interval`` seconds (plus the first and the last), e.g.::

    simulate ism: 2.0/8.0 s (25%) 3.1 s elapsed

Both accept ``update(n)``, ``set_postfix_str(s)``, ``close()`` and work as context managers,
so call sites do not care which one they get. ``DDISM_PROGRESS=bar|lines|off`` forces a kind.

Examples
--------
>>> import io
>>> out = io.StringIO()
>>> with progress(total=4, desc="shards", unit="shard", file=out, min_interval=0) as bar:
...     for _ in range(4):
...         bar.update(1)
>>> print(out.getvalue().splitlines()[-1])  # doctest: +ELLIPSIS
shards: 4/4 shard (100%) ... elapsed
"""

from __future__ import annotations

import os
import sys
import time
from typing import IO, Any

__all__ = ["progress", "LineProgress"]


class LineProgress:
    """Line-per-update progress for files that are not terminals (see :func:`progress`)."""

    def __init__(
        self,
        total: float | None = None,
        desc: str = "",
        unit: str = "it",
        *,
        file: IO[str] | None = None,
        min_interval: float = 2.0,
        disable: bool = False,
        fmt: str = "{:g}",
    ) -> None:
        self.total = total
        self.desc = desc
        self.unit = unit
        self.n: float = 0
        self.file = file if file is not None else sys.stderr
        self.min_interval = float(min_interval)
        self.disable = disable
        self.fmt = fmt
        self.postfix = ""
        self._t0 = time.monotonic()
        self._last = -float("inf")
        self._closed = False

    def _line(self) -> str:
        done = self.fmt.format(self.n)
        if self.total:
            pct = 100.0 * self.n / self.total
            head = f"{done}/{self.fmt.format(self.total)} {self.unit} ({pct:.0f}%)"
        else:
            head = f"{done} {self.unit}"
        tail = f" {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {head}{tail} {time.monotonic() - self._t0:.1f} s elapsed"

    def _emit(self, force: bool = False) -> None:
        if self.disable:
            return
        now = time.monotonic()
        if force or now - self._last >= self.min_interval:
            self._last = now
            try:
                print(self._line(), file=self.file, flush=True)
            except (OSError, ValueError):  # pragma: no cover - closed stream
                pass

    def update(self, n: float = 1) -> None:
        """Advance by ``n``; prints a line when ``min_interval`` has passed or at the end."""
        self.n += n
        self._emit(force=self.total is not None and self.n >= self.total)

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        """Text appended to the next line."""
        self.postfix = str(s)

    def refresh(self) -> None:
        """Print the current line now."""
        self._emit(force=True)

    def close(self) -> None:
        """Print the final line (once) unless it was just printed."""
        if self._closed:
            return
        self._closed = True
        if self.total is None or self.n < self.total:
            self._emit(force=True)

    def __enter__(self) -> LineProgress:
        self._emit(force=True)
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _is_terminal(file: Any) -> bool:
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError):
        return False


def progress(
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    *,
    file: IO[str] | None = None,
    leave: bool = False,
    min_interval: float = 2.0,
    disable: bool = False,
    **tqdm_kw: Any,
) -> Any:
    """A progress bar: :class:`tqdm.tqdm` on a terminal, :class:`LineProgress` otherwise.

    Parameters
    ----------
    total : float, optional
        Units of the whole work (e.g. simulated seconds of a scenario, figures to draw).
    desc, unit : str
        Label and unit.
    file : file, optional
        Where to print (default stderr).
    leave : bool
        Keep the tqdm bar on screen when done.
    min_interval : float
        Seconds between plain lines (tqdm's ``mininterval`` is 0.5 s).
    disable : bool
        No output at all.
    **tqdm_kw
        Passed to tqdm (ignored by the plain lines).
    """
    file = file if file is not None else sys.stderr
    fmt = tqdm_kw.pop("fmt", "{:g}")
    kind = os.environ.get("DDISM_PROGRESS", "").strip().lower()
    if kind == "off":
        disable = True
    use_bar = kind == "bar" or (kind != "lines" and _is_terminal(file))
    if use_bar and not disable:
        try:
            from tqdm.auto import tqdm

            return tqdm(
                total=total, desc=desc, unit=unit, file=file, leave=leave, mininterval=0.5,
                **tqdm_kw,
            )
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass
    return LineProgress(
        total, desc, unit, file=file, min_interval=min_interval, disable=disable,
        fmt=fmt,
    )
