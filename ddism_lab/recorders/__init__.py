"""Recorders: Rerun (.rrd), MCAP, and the fan-out that feeds them.

``make_recorder(cfg.logger, out_dir=..., run_id=..., config=cfg, version=...)`` builds the
recorders selected by ``logger.kind`` (none|rerun|mcap|all) as one :class:`FanOut`;
``read_mcap`` / ``read_rrd`` read the files back (also after a crash). Importing this package
does not import rerun, mcap or pyarrow (the recorders import them when used).
"""

from ddism_lab.recorders.base import FanOut, NullRecorder, Recorder, SimChunk
from ddism_lab.recorders.factory import LOGGER_KINDS, make_recorder
from ddism_lab.recorders.mcap_recorder import McapRecorder
from ddism_lab.recorders.recovery import read_mcap, read_rrd, rrd_scalars
from ddism_lab.recorders.rerun_recorder import RerunRecorder

__all__ = [
    "FanOut",
    "LOGGER_KINDS",
    "McapRecorder",
    "NullRecorder",
    "Recorder",
    "RerunRecorder",
    "SimChunk",
    "make_recorder",
    "read_mcap",
    "read_rrd",
    "rrd_scalars",
]
