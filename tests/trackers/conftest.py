"""Fixtures of the tracker tests: small simulated sequences and the real capture, read once."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal.trackers.io import read_sequence
from uscal.trackers.sequence import TrackedSequence


@pytest.fixture(scope="session")
def real_sequence(real_capture_path: Path) -> TrackedSequence:
    """The shared 190-frame capture (read once per session: 96 MB of pixels)."""
    return read_sequence(real_capture_path)


@pytest.fixture
def make_sequence(rng: np.random.Generator) -> Callable[..., TrackedSequence]:
    """Factory of small simulated sequences with generic rigid transforms and noisy images."""

    def make(
        n_frames: int = 6,
        width: int = 7,
        height: int = 5,
        *,
        images: bool = True,
        names: tuple[str, ...] = ("ProbeToTracker", "ReferenceToTracker"),
    ) -> TrackedSequence:
        transforms = {}
        valid = {}
        for name in names:
            stack = np.tile(np.eye(4), (n_frames, 1, 1))
            stack[:, :3, :3] = Rotation.random(n_frames, random_state=rng).as_matrix()
            stack[:, :3, 3] = rng.normal(0.0, 200.0, (n_frames, 3))
            transforms[name] = stack
            ok = np.ones(n_frames, dtype=bool)
            ok[-1] = False
            valid[name] = ok
        pixels = rng.integers(0, 256, (n_frames, height, width), dtype=np.uint8) if images else None
        image_valid = np.ones(n_frames, dtype=bool) if images else None
        if images:
            image_valid[1] = False
        return TrackedSequence(
            timestamps_s=1000.0 + np.cumsum(rng.uniform(0.02, 0.05, n_frames)),
            images=pixels,
            image_valid=image_valid,
            transforms=transforms,
            transform_valid=valid,
            frame_fields={
                "FrameNumber": tuple(str(i) for i in range(n_frames)),
                "UnfilteredTimestamp": tuple(f"{1000.5 + i:.6f}" for i in range(n_frames)),
            },
            header_fields={"UltrasoundImageType": "BRIGHTNESS", "MyLabNote": "probe 3 = C5-2"},
        )

    return make
