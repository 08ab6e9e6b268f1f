"""Sequence summaries: frame rate, jitter, monotonicity warnings, transform validity."""

from __future__ import annotations

import numpy as np

from uscal.trackers.sequence import TrackedSequence
from uscal.trackers.summary import summarize_sequence


def _seq(times: np.ndarray, valid: np.ndarray | None = None) -> TrackedSequence:
    n = len(times)
    return TrackedSequence(
        timestamps_s=times,
        images=np.zeros((n, 3, 4), np.uint8),
        transforms={"ProbeToTracker": np.tile(np.eye(4), (n, 1, 1))},
        transform_valid={"ProbeToTracker": np.ones(n, bool) if valid is None else valid},
    )


def test_rate_and_jitter_of_a_jittered_clock(rng: np.random.Generator) -> None:
    # 30 Hz with 2 ms (sd) jitter per interval, 3001 frames
    steps = 1 / 30 + rng.normal(0, 0.002, 3000)
    times = np.concatenate([[10.0], 10.0 + np.cumsum(steps)])
    s = summarize_sequence(_seq(times))
    assert s.frames == 3001 and s.image_size_px == (4, 3)
    assert s.timestamps_increasing and s.warnings == ()
    # the sd of 3000 samples is within ~4 % (3 sd) of the truth; the mean within 3 x 2ms/sqrt(3000)
    assert abs(s.interval_sd_s - 0.002) < 0.002 * 0.04  # type: ignore[operator]
    assert abs(s.interval_mean_s - 1 / 30) < 3 * 0.002 / np.sqrt(3000)  # type: ignore[operator]
    assert abs(s.frame_rate_hz - 1 / s.interval_mean_s) < 1e-9  # type: ignore[operator]
    assert s.duration_s == times[-1] - times[0]
    d = s.to_dict()
    assert d["schema"] == "uscal.info/1" and d["jitter_s"] == s.interval_sd_s


def test_non_monotonic_timestamps_are_warnings() -> None:
    times = np.array([0.0, 0.1, 0.1, 0.3, 0.25, 0.5])
    valid = np.array([True, False, False, True, True, True])
    s = summarize_sequence(_seq(times, valid))
    assert not s.timestamps_increasing
    assert (s.repeated_timestamps, s.decreasing_timestamps) == (1, 1)
    assert s.first_bad_timestamp_frame == 2
    text = s.to_text()
    assert "NOT strictly increasing" in text
    assert "1 repeated timestamps (first at frame 2)" in text
    assert "go back in time (first at frame 4)" in text
    assert "ProbeToTracker  4/6 valid (66.7 %)" in text


def test_tracker_only_and_single_frame() -> None:
    seq = TrackedSequence(timestamps_s=np.array([5.0]))
    s = summarize_sequence(seq)
    assert s.image_size_px is None and s.duration_s is None and s.frame_rate_hz is None
    assert "tracker-only" in s.to_text() and "transforms:  none" in s.to_text()


def test_probe_to_reference_is_derived_with_combined_validity() -> None:
    n = 4
    eye = np.tile(np.eye(4), (n, 1, 1))
    seq = TrackedSequence(
        timestamps_s=np.arange(n, dtype=float),
        transforms={"ProbeToTracker": eye, "ReferenceToTracker": eye.copy()},
        transform_valid={
            "ProbeToTracker": np.array([True, False, True, True]),
            "ReferenceToTracker": np.array([True, True, True, False]),
        },
    )
    s = summarize_sequence(seq)
    assert [(d.name, d.valid_frames) for d in s.derived] == [("ProbeToReference", 2)]
    assert s.to_dict()["derived_transforms"] == {
        "ProbeToReference": {"valid_frames": 2, "fraction_valid": 0.5}
    }
