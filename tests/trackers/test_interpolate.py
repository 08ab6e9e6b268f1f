"""Pose interpolation at image times: slerp + linear, max gap, validity, lag, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError, TimestampError
from uscal.trackers.interpolate import check_increasing, interpolate_poses
from uscal.trackers.se3 import invert, pose_from_rotvec, rotvec_from_pose

AXIS = np.array([0.48, -0.6, 0.64])  # unit axis
OMEGA_RAD_S = 0.9
VELOCITY_MM_S = np.array([12.0, -30.0, 5.0])
START = pose_from_rotvec([0.3, -1.2, 2.0], [100.0, -40.0, 250.0])


def motion(t: np.ndarray) -> np.ndarray:
    """Constant angular velocity about a fixed axis and constant velocity: slerp is exact."""
    local = pose_from_rotvec(np.outer(t, AXIS) * OMEGA_RAD_S, np.outer(t, VELOCITY_MM_S))
    out = np.einsum("ij,njk->nik", START, local)
    out[:, :3, 3] = START[:3, 3] + np.outer(t, VELOCITY_MM_S)
    return out


def test_interpolation_reproduces_uniform_motion(rng: np.random.Generator) -> None:
    times = np.cumsum(rng.uniform(0.02, 0.04, 60))
    poses = motion(times)
    queries = rng.uniform(times[0], times[-1], 200)
    got, ok = interpolate_poses(times, poses, np.ones(60, bool), queries)
    assert ok.all()
    np.testing.assert_allclose(got, motion(queries), atol=1e-9)


def test_lag_means_pose_at_t_plus_lag(rng: np.random.Generator) -> None:
    times = np.arange(0.0, 3.0, 0.03)
    poses = motion(times)
    queries = np.linspace(0.5, 2.0, 17)
    lag = 0.0123
    got, ok = interpolate_poses(times, poses, np.ones(len(times), bool), queries, lag_s=lag)
    assert ok.all()
    np.testing.assert_allclose(got, motion(queries + lag), atol=1e-9)
    shifted, _ = interpolate_poses(times, poses, np.ones(len(times), bool), queries + lag)
    np.testing.assert_allclose(got, shifted, atol=1e-12)


def test_exact_samples_are_returned_as_recorded() -> None:
    times = np.array([0.0, 1.0, 2.0])
    poses = motion(times)
    poses[1, 0, 0] += 1e-6  # a PLUS-rounded matrix: returned unchanged, not re-orthonormalised
    got, ok = interpolate_poses(times, poses, [True, True, True], [1.0])
    assert ok[0]
    np.testing.assert_array_equal(got[0], poses[1])


def test_max_gap_invalid_samples_and_no_extrapolation() -> None:
    times = np.arange(10) * 0.1
    poses = motion(times)
    valid = np.ones(10, bool)
    valid[4:7] = False  # valid neighbours 0.3 and 0.7: gap 0.4 s
    queries = np.array([-0.05, 0.05, 0.45, 0.65, 0.95, 1.2, np.nan])
    got, ok = interpolate_poses(times, poses, valid, queries, max_gap_s=0.35)
    assert ok.tolist() == [False, True, False, False, False, False, False]
    assert np.isnan(got[~ok]).all()
    _, ok2 = interpolate_poses(times, poses, valid, queries, max_gap_s=0.5)
    assert ok2.tolist() == [False, True, True, True, False, False, False]
    # 0.95 lies between 0.9 and the end: beyond the last sample nothing is invented
    _, ok3 = interpolate_poses(times, poses, valid, [0.9], max_gap_s=0.0)
    assert ok3.tolist() == [True]


def test_rotation_is_slerped_not_averaged_entrywise() -> None:
    times = np.array([0.0, 1.0])
    a = pose_from_rotvec([0, 0, 0], [0, 0, 0])
    b = pose_from_rotvec([0, 0, np.pi * 0.9], [0, 0, 0])
    got, ok = interpolate_poses(times, np.stack([a, b]), [True, True], [0.5], max_gap_s=1.0)
    assert ok[0]
    np.testing.assert_allclose(
        rotvec_from_pose(invert(a) @ got[0]), [0, 0, np.pi * 0.45], atol=1e-12
    )


@pytest.mark.parametrize(
    ("times", "message"),
    [
        ([0.0, 1.0, 1.0, 2.0], "the first repeated at index 2"),
        ([0.0, 1.0, 0.5, 2.0], "the first decreasing at index 2"),
        ([0.0, np.nan, 2.0, 3.0], "non-finite"),
    ],
)
def test_non_increasing_times_are_refused(times: list[float], message: str) -> None:
    with pytest.raises(TimestampError, match=message):
        interpolate_poses(times, motion(np.arange(4.0)), np.ones(4, bool), [0.5])


def test_argument_checks() -> None:
    poses = motion(np.arange(3.0))
    with pytest.raises(InputError, match=r"poses must have shape \(3, 4, 4\)"):
        interpolate_poses([0, 1, 2], poses[:2], [True] * 3, [0.5])
    with pytest.raises(InputError, match="max_gap_s"):
        interpolate_poses([0, 1, 2], poses, [True] * 3, [0.5], max_gap_s=-1)
    assert check_increasing([1.0, 2.0]).tolist() == [1.0, 2.0]


def test_frame_transforms_at_applies_the_lag_to_every_stream(rng: np.random.Generator) -> None:
    from uscal.trackers.interpolate import frame_transforms_at
    from uscal.trackers.repository import TransformRepository
    from uscal.trackers.sequence import TrackedSequence

    times = np.arange(0.0, 2.0, 0.025)

    reference_start = pose_from_rotvec([0.1, 0.0, 0.0], [5.0, -3.0, 40.0])

    def reference(t: np.ndarray) -> np.ndarray:
        out = np.einsum(
            "ij,njk->nik",
            reference_start,
            pose_from_rotvec(np.outer(t, [0, 0.2, 0.1]), np.zeros((len(t), 3))),
        )
        out[:, :3, 3] = reference_start[:3, 3] + np.outer(t, [3.0, 1.0, -2.0])
        return out

    valid = np.ones(len(times), bool)
    valid[30] = False
    seq = TrackedSequence(
        timestamps_s=times,
        transforms={"ProbeToTracker": motion(times), "ReferenceToTracker": reference(times)},
        transform_valid={"ProbeToTracker": valid, "ReferenceToTracker": np.ones(len(times), bool)},
    )
    phantom_to_reference = pose_from_rotvec([0.3, 0.2, 0.1], [10, 20, 30])
    static = TransformRepository().set_transform("PhantomToReference", phantom_to_reference)
    lag = 0.031
    q = rng.uniform(0.2, 1.7, 25)
    got, ok = frame_transforms_at(
        seq, "ProbeToPhantom", q, static=static, lag_s=lag, max_gap_s=0.06
    )
    assert ok.all()  # the invalid sample widens one gap to 0.05 s < 0.06 s
    expected = invert(phantom_to_reference) @ invert(reference(q + lag)) @ motion(q + lag)
    # the reference's axis is fixed too, so slerp is exact: only rounding remains
    np.testing.assert_allclose(got, expected, atol=1e-9)
    _, ok_tight = frame_transforms_at(
        seq, "ProbeToPhantom", q, static=static, lag_s=lag, max_gap_s=0.03
    )
    gap_queries = (q + lag > times[29]) & (q + lag < times[31])
    np.testing.assert_array_equal(ok_tight, ~gap_queries)
    # default queries: the sequence's own timestamps
    own, own_ok = frame_transforms_at(seq, "ProbeToReference")
    np.testing.assert_allclose(
        own[own_ok], (invert(reference(times)) @ motion(times))[own_ok], atol=1e-9
    )
