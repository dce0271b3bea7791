"""The Recorder protocol: what the simulator streams and what every recorder receives.

The simulator produces :class:`SimChunk` objects (a block of time steps for the
representative subsystems plus network aggregates); recorders receive them in order, plus the
design results once, and are always closed (also on error) by :class:`FanOut`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["SimChunk", "Recorder", "FanOut", "NullRecorder"]


@dataclass
class SimChunk:
    """One streamed block of a simulation.

    Attributes
    ----------
    scenario : str
        Scenario label (e.g. ``"ism"`` or ``"iss_only"``).
    t : ndarray, shape (K,)
        Simulation times (s) of the recorded (decimated) steps.
    step : ndarray of int64, shape (K,)
        Integration step numbers of those samples.
    index : ndarray of int64, shape (R,)
        Global indices of the representative subsystems.
    x : ndarray, shape (K, R, n)
        States of the representative subsystems.
    sigma : ndarray, shape (K, R, m)
        Sliding variables (NaN-free zeros when the ISM is off).
    u : ndarray, shape (K, R, m)
        Applied inputs ``u* + u_ISM``.
    aggregates : dict of str -> ndarray (K,)
        Network-wide series: at least ``V`` (the CLF), ``norm_x`` (``|x|``), ``max_abs_sigma``.
    """

    scenario: str
    t: np.ndarray
    step: np.ndarray
    index: np.ndarray
    x: np.ndarray
    sigma: np.ndarray
    u: np.ndarray
    aggregates: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])


@runtime_checkable
class Recorder(Protocol):
    """Anything that receives the design and the simulation stream."""

    def log_design(self, table, network_summary: dict) -> None:
        """Receive the per-subsystem design table (pandas/arrow) and a network summary dict."""

    def log_chunk(self, chunk: SimChunk) -> None:
        """Receive one simulation chunk (in time order per scenario)."""

    def close(self) -> None:
        """Flush and close; must be idempotent."""


class NullRecorder:
    """Records nothing (``logger=none``)."""

    def log_design(self, table, network_summary: dict) -> None:  # noqa: D102
        pass

    def log_chunk(self, chunk: SimChunk) -> None:  # noqa: D102
        pass

    def close(self) -> None:  # noqa: D102
        pass


class FanOut:
    """Send everything to several recorders; closes all of them even when one fails.

    Usable as a context manager: ``with FanOut([a, b]) as rec: ...``.
    """

    def __init__(self, recorders: list) -> None:
        self.recorders = list(recorders)
        self._closed = False

    def log_design(self, table, network_summary: dict) -> None:
        """Forward the design to every recorder."""
        for r in self.recorders:
            r.log_design(table, network_summary)

    def log_chunk(self, chunk: SimChunk) -> None:
        """Forward a chunk to every recorder."""
        for r in self.recorders:
            r.log_chunk(chunk)

    def close(self) -> None:
        """Close every recorder; re-raise the first error after all were closed."""
        if self._closed:
            return
        self._closed = True
        first: BaseException | None = None
        for r in self.recorders:
            try:
                r.close()
            except BaseException as exc:  # noqa: BLE001 - close the others first
                first = first or exc
        if first is not None:
            raise first

    def __enter__(self) -> FanOut:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __call__(self, chunk: SimChunk) -> None:
        """A FanOut is itself a chunk callback."""
        self.log_chunk(chunk)
