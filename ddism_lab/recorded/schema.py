"""The recorded-data format: one long table per network, one row per sample.

===============  ========  ==============================================================
column           type      meaning
===============  ========  ==============================================================
``subsystem``    int       global index ``i`` (0-based, the topology's order)
``experiment``   str       ``excited`` (input ``U_i``) or ``zero_input`` (``bar U_i = 0``)
``t``            float     sample time in seconds, spaced ``data.tau`` (eqs. ``data_ct``)
``x1..xn``       float     states ``x_i`` (eq. ``Si``)
``u1..um``       float     inputs ``u_i`` (eq. ``Ii``); 0 or empty in ``zero_input`` rows
``w1..wq``       float     internal inputs ``w_i`` (eq. ``Wi``): the senders' states stacked
                           in the topology's sender order (increasing index), ``n`` per
                           sender; for the all-to-all topology the sum of the other
                           subsystems' states. Empty beyond the subsystem's own width.
                           Optional: without ``w`` columns ``w_i`` is formed from the
                           senders' own rows (network-wide experiments, equal time stamps).
``dx1..dxn``     float     optional measured derivatives ``X_i^+`` (eq. ``Sip``)
``dx1_lo..``     float     optional low parts: ``dx = dx_hi + dx_lo`` in ``np.longdouble``
                           (written by the export of extended-precision data)
``round``        int       optional: the Algorithm-1 round of the experiments; per subsystem
                           the highest round wins (later files win ties)
===============  ========  ==============================================================

Both experiments of a subsystem must start from the same state (Lemma 1, tolerance
``data.x0_tol``). The rows of one experiment are in time order; when the two experiments
differ in length the design uses their common length.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from ddism_lab.data import DataError

__all__ = [
    "EXPERIMENTS",
    "FORMAT_VERSION",
    "RecordedDataError",
    "Columns",
    "check_columns",
    "state_cols",
    "input_cols",
    "w_cols",
    "dx_cols",
    "lo_cols",
]

FORMAT_VERSION = 1
EXPERIMENTS = ("excited", "zero_input")
#: relative tolerance on the sample spacing against ``data.tau``
SPACING_RTOL = 1e-3


class RecordedDataError(DataError):
    """The recorded data as a whole cannot be used (reported as a one-line config error)."""


def state_cols(n: int) -> list[str]:
    """``["x1", ..., "xn"]``.

    >>> state_cols(2)
    ['x1', 'x2']
    """
    return [f"x{k}" for k in range(1, n + 1)]


def input_cols(m: int) -> list[str]:
    """``["u1", ..., "um"]``."""
    return [f"u{k}" for k in range(1, m + 1)]


def w_cols(q: int) -> list[str]:
    """``["w1", ..., "wq"]``."""
    return [f"w{k}" for k in range(1, q + 1)]


def dx_cols(n: int) -> list[str]:
    """``["dx1", ..., "dxn"]``."""
    return [f"dx{k}" for k in range(1, n + 1)]


def lo_cols(n: int) -> list[str]:
    """``["dx1_lo", ..., "dxn_lo"]``."""
    return [f"dx{k}_lo" for k in range(1, n + 1)]


@dataclass(frozen=True)
class Columns:
    """What a table carries beyond the required columns."""

    n: int
    m: int
    q: int  # number of w columns (0: none, w follows from the senders' states)
    has_dx: bool
    has_lo: bool
    has_round: bool


def _numbered(columns: Iterable[str], prefix: str, suffix: str = "") -> list[int]:
    pat = re.compile(rf"^{prefix}(\d+){suffix}$")
    return sorted(int(mt.group(1)) for c in columns if (mt := pat.match(c)))


def _span(nums: list[int], name: str, where: str) -> int:
    if nums and nums != list(range(1, len(nums) + 1)):
        raise RecordedDataError(
            f"{where}: columns {name}<k> must be numbered 1..{len(nums)} without gaps, got "
            f"{', '.join(f'{name}{k}' for k in nums)}"
        )
    return len(nums)


def check_columns(columns: Iterable[str], n: int, m: int, where: str) -> Columns:
    """Check a table's column names against the plant's ``n`` and ``m``.

    Raises
    ------
    RecordedDataError
        Naming the file, the columns and the fix.

    Examples
    --------
    >>> check_columns(["subsystem", "experiment", "t", "x1", "x2", "u1", "w1", "w2"], 2, 1, "f")
    Columns(n=2, m=1, q=2, has_dx=False, has_lo=False, has_round=False)
    >>> check_columns(["subsystem", "experiment", "t", "x1", "u1"], 2, 1, "f.csv")
    Traceback (most recent call last):
    ...
    ddism_lab.recorded.schema.RecordedDataError: f.csv: 1 state column(s) x1..x1 but the plant \
has n=2 states: write x1..x2 (or fix the plant group)
    """
    columns = list(columns)
    missing = [c for c in ("subsystem", "experiment", "t") if c not in columns]
    if missing:
        raise RecordedDataError(
            f"{where}: missing column(s) {missing}; a recorded table needs subsystem, "
            f"experiment, t, x1..x{n}, u1..u{m} (README, 'Your own data')"
        )
    nx = _span(_numbered(columns, "x"), "x", where)
    nu = _span(_numbered(columns, "u"), "u", where)
    q = _span(_numbered(columns, "w"), "w", where)
    ndx = _span(_numbered(columns, "dx"), "dx", where)
    nlo = _span(_numbered(columns, "dx", "_lo"), "dx", where)
    if nx != n:
        raise RecordedDataError(
            f"{where}: {nx} state column(s) x1..x{nx} but the plant has n={n} states: "
            f"write x1..x{n} (or fix the plant group)"
        )
    if nu != m:
        raise RecordedDataError(
            f"{where}: {nu} input column(s) u1..u{nu} but the plant has m={m} inputs "
            f"(columns of plant.B): write u1..u{m} (or fix the plant group)"
        )
    if ndx not in (0, n):
        raise RecordedDataError(
            f"{where}: {ndx} derivative column(s) dx1..dx{ndx} but n={n}: write dx1..dx{n} "
            f"or none (then data.derivative=forward|central|savgol estimates them)"
        )
    if nlo not in (0, n) or (nlo and not ndx):
        raise RecordedDataError(f"{where}: dx<k>_lo columns need dx1..dx{n} and all n of them")
    return Columns(n, m, q, bool(ndx), bool(nlo), "round" in columns)
