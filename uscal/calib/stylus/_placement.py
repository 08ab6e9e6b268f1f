"""The names of the landmark placement methods, importable without numpy.

``uscal register-phantom`` offers them as ``--landmark-placement`` choices, and
``uscal --help`` must not pay for numpy; the methods themselves are in
:mod:`uscal.calib.stylus.landmark_placement`, which re-exports these names.
"""

from __future__ import annotations

__all__ = ["DEFAULT_PLACEMENT", "PLACEMENT_METHODS"]

PLACEMENT_METHODS = ("pivot", "steady", "robust")
"""Ways of placing a landmark from the frames of its touch (see the module notes)."""

DEFAULT_PLACEMENT = "robust"
"""The default placement, by the truth error of the registration on simulated
touches (``benchmarks/bench_landmark_placement.py``, table 1: tip at the apex,
random or tilt-coupled wander of 0.2-0.3 mm along the wall, settling slides;
0.1 and 0.2 mm tracker noise): the robust blend had the lowest p95 error over
the phantom in every row and the lowest median in 8 of 12 (within 0.003 mm in
the others), 1-2 % below the pivot point on average; the steadiest 1 s
averages 3-4 times fewer frames and loses more to the tracker noise than it
gains from a steadier tip (17 % more error on average)."""
