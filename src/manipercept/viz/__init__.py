"""Recordings of every stage (rerun .rrd) and static image overlays."""

from manipercept.viz.recording import Recorder

__all__ = ["Recorder"]
