"""Helpers shared by the N-wire workflow tests (``from calib_helpers import ...``)."""

from __future__ import annotations

import numpy as np

from uscal.simulate.nwire import SimulatedNWire
from uscal.trackers.sequence import TrackedSequence


def sequence_of(
    sim: SimulatedNWire,
    *,
    images: np.ndarray | None = None,
    drop: tuple[str, ...] = (),
    source: str = "sim.igs.mha",
) -> TrackedSequence:
    """The recorded part of a simulated capture as a TrackedSequence.

    ``images`` defaults to a blank stack of the right size (tests that give
    dots directly need no pixels), so that ``image_size`` is right.
    """
    n = sim.n_frames
    transforms = {
        "ProbeToTracker": sim.probe_to_tracker,
        "ReferenceToTracker": sim.reference_to_tracker_measured,
    }
    for name in drop:
        transforms.pop(name)
    if images is None:
        w, h = sim.image_size_px
        images = np.zeros((n, h, w), dtype=np.uint8)
    return TrackedSequence(
        timestamps_s=sim.timestamps_s,
        images=images,
        transforms=transforms,
        transform_valid={k: np.ones(n, dtype=bool) for k in transforms},
        source=source,
    )
