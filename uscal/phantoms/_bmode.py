"""B-mode rendering of simulated N-wire frames: moved to :mod:`uscal.simulate.bmode`.

This old path re-exports the public names of :mod:`uscal.simulate.bmode` for one
release; import them from there.
"""

from uscal.simulate.bmode import (
    DISPLAY_THRESHOLD,
    BModeParameters,
    FanGeometry,
    compress,
    render_frames,
)

__all__ = [
    "DISPLAY_THRESHOLD",
    "BModeParameters",
    "FanGeometry",
    "compress",
    "render_frames",
]
