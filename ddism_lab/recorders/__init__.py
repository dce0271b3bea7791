"""Recorders: Rerun (.rrd), MCAP, and the fan-out that feeds them."""

from ddism_lab.recorders.base import FanOut, NullRecorder, Recorder, SimChunk

__all__ = ["FanOut", "NullRecorder", "Recorder", "SimChunk"]
