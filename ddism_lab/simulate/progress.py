"""Progress of the simulation scenarios, in simulated seconds.

One bar per scenario on a terminal (tqdm); on anything else (a log file, CI) one plain line
per tenth of the horizon, ``sim ism: 1.5/5 s simulated (30%)``. It is a chunk callback: it
moves when a chunk arrives, in this process, whether the scenario runs here or in a worker.

Examples
--------
>>> import io
>>> import numpy as np
>>> from ddism_lab.recorders.base import SimChunk
>>> out = io.StringIO()
>>> p = ScenarioProgress({"ism": 1.0}, stream=out)
>>> z = np.zeros((1, 1, 2))
>>> with p:
...     p(SimChunk("ism", np.array([0.5]), np.array([5]), np.array([0]), z, z[..., :1],
...                z[..., :1], {}))
...     p.finish("ism", "ok", 1.0)
>>> print(out.getvalue().strip())
sim ism: 0.5/1 s simulated (50%)
sim ism: done (1 s simulated, status ok)
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any, TextIO

from ddism_lab.recorders.base import SimChunk

__all__ = ["ScenarioProgress"]


class ScenarioProgress:
    """Chunk callback showing each scenario's simulated time against its horizon.

    Parameters
    ----------
    horizons : mapping
        ``{scenario: horizon in s}``.
    enabled : bool
        False shows nothing (``sim.progress=false``).
    stream : text stream, optional
        Default ``sys.stderr``; bars only when it is a terminal.
    """

    def __init__(
        self, horizons: Mapping[str, float], *, enabled: bool = True, stream: TextIO | None = None
    ) -> None:
        self.horizons = {k: float(v) for k, v in horizons.items()}
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done: dict[str, float] = {}
        self.next_line: dict[str, int] = {}
        self.bars: dict[str, Any] = {}

    def __enter__(self) -> ScenarioProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        for bar in self.bars.values():
            bar.close()
        self.bars.clear()

    def _bar(self, name: str) -> Any:
        bar = self.bars.get(name)
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(
                total=self.horizons.get(name, 0.0),
                desc=f"sim {name}",
                unit="s",
                position=len(self.bars),
                file=self.stream,
                mininterval=0.5,
                leave=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s simulated "
                "[{elapsed}<{remaining}{postfix}]",
            )
            self.bars[name] = bar
        return bar

    def __call__(self, chunk: SimChunk) -> None:
        if not self.enabled or chunk.t.size == 0:
            return
        name = chunk.scenario
        t = float(chunk.t[-1])
        horizon = self.horizons.get(name, 0.0)
        self.done[name] = t
        if self.tty:
            bar = self._bar(name)
            bar.update(min(t, horizon) - bar.n)
            return
        tenth = int(10 * t / horizon) if horizon > 0 else 10
        if tenth >= self.next_line.get(name, 1) and t < horizon:
            self.next_line[name] = tenth + 1
            print(
                f"sim {name}: {t:.3g}/{horizon:.3g} s simulated ({100 * t / horizon:.0f}%)",
                file=self.stream,
                flush=True,
            )

    def finish(self, name: str, status: str, t_final: float) -> None:
        """The scenario ``name`` ended with ``status`` at ``t_final`` simulated seconds."""
        if not self.enabled:
            return
        t = float(t_final)
        if self.tty:
            bar = self._bar(name)
            bar.update(min(t, bar.total) - bar.n)
            bar.set_postfix_str(status, refresh=True)
            return
        print(f"sim {name}: done ({t:.3g} s simulated, status {status})", file=self.stream,
              flush=True)  # fmt: skip
