"""``data_request.csv``: Algorithm 1's "collect again", addressed to the experimenter.

With recorded data the run cannot collect again by itself (step 2 of Algorithm 1). It designs
what it can and lists, per subsystem that failed (or binds a failed small-gain test), the new
experiments to record, how many samples each, and why. The new experiments go into a file with
``round`` = the listed round; ``data.path=[old, new]`` then continues: per subsystem the highest
round is used.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ddism_lab.design.status import HINTS, Status

if TYPE_CHECKING:
    from ddism_lab.design.algorithm import DesignBlock
    from ddism_lab.design.compose import NetworkCertificate

__all__ = ["data_request", "write_data_request", "REQUEST_COLUMNS"]

REQUEST_COLUMNS = (
    "subsystem",
    "status",
    "experiments",
    "samples",
    "T_design",
    "round",
    "reason",
)
_GROW = (int(Status.DATA_NOT_RICH), int(Status.PRECISION_LIMITED))


def data_request(
    block: DesignBlock,
    cert: NetworkCertificate,
    *,
    z: int,
    m: int,
    margins: tuple[int, int],
    T_growth: float,
) -> list[dict]:
    """Rows of the request: dicts with :data:`REQUEST_COLUMNS`.

    ``samples`` is per experiment, the estimator's margins included: a longer record where the
    data were not rich or too ill-conditioned (``T_growth`` times, at least ``z_i + m_i``), the
    same length with a new excitation otherwise.
    """
    lead, tail = margins
    ok = block.ok
    todo = np.flatnonzero(~ok)
    binding = np.array([], np.int64)
    if todo.size == 0 and not cert.certified:
        binding = np.flatnonzero(np.asarray(cert.Xi) >= 0)
        todo = binding
    rows = []
    for r in todo:
        st = int(block.status[r])
        T = int(block.T[r])
        need = z + m
        T_new = max(need, math.ceil(T * T_growth) if (st in _GROW or T < need) else T)
        if r in binding:
            reason = (
                f"binds the small-gain test of Theorem 3 (Xi_i = {cert.Xi[r]:.3g} >= 0): richer "
                f"data (larger input amplitude, longer record) raise alpha1_i"
            )
        else:
            msg = block.messages[r] or HINTS.get(Status(st), "")
            reason = msg.replace("\n", " ")
        rows.append(
            {
                "subsystem": int(block.index[r]),
                "status": Status(st).label,
                "experiments": "excited+zero_input",
                "samples": T_new + lead + tail,
                "T_design": T_new,
                "round": int(block.round[r]) + 1,
                "reason": reason,
            }
        )
    return rows


def write_data_request(path: Path, rows: list[dict]) -> Path:
    """Write the request (header only when nothing is requested)."""
    tmp = Path(path).with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=REQUEST_COLUMNS)
        wr.writeheader()
        wr.writerows(rows)
    tmp.replace(path)
    return Path(path)
