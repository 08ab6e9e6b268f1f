"""Tracked data in and out: PLUS sequence files, tracker exports, SE(3) maths,
the named transform repository and pose interpolation at image times."""

from uscal.trackers.sequence import TrackedSequence

__all__ = ["TrackedSequence"]
