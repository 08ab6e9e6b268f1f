"""Marker layouts of tracked tools, shared by the simulators and the error models.

A passive optical tool carries retro-reflective markers at fixed positions in
its own frame; the tracker reports the least-squares rigid fit of that layout
to the measured markers (Arun et al. 1987). The tool-error model of
:mod:`uscal.calib.covariance` and the simulators of :mod:`uscal.simulate`
use the same layout, so it lives here, with the tracked data.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MARKER_LAYOUT_MM"]

MARKER_LAYOUT_MM = np.array(
    [[0.0, 0.0, 0.0], [0.0, 28.59, 41.02], [0.0, 0.0, 88.0], [0.0, -44.32, 40.45]]
)
"""(4, 3) marker positions of a passive tool in its own frame, mm (a common NDI layout)."""
