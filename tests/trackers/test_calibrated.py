"""Calibrated sequences: ImageToProbe and ImageToReference per frame, against the chain."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from uscal._errors import InputError
from uscal.trackers.calibrated import image_to_reference, with_calibration
from uscal.trackers.io import read_sequence, write_sequence
from uscal.trackers.sequence import TrackedSequence

I2P = np.eye(4)  # ImageToProbe: a rotation times the spacings, px -> mm
I2P[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix() @ np.diag([0.08, 0.075, 1.0])
I2P[:3, 3] = [12.5, -30.25, 4.0]


def _expected(seq: TrackedSequence, lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The chain computed here: inv(ReferenceToTracker) ProbeToTracker, slerped by hand."""
    p2t, r2t = seq.transforms["ProbeToTracker"], seq.transforms["ReferenceToTracker"]
    ok = seq.transform_valid["ProbeToTracker"] & seq.transform_valid["ReferenceToTracker"]
    p2r = np.linalg.inv(r2t) @ p2t
    t = seq.timestamps_s
    keys = np.flatnonzero(ok)
    out = np.full((seq.n_frames, 4, 4), np.nan)
    valid = np.zeros(seq.n_frames, dtype=bool)
    for i, q in enumerate(t + lag_s):
        if lag_s == 0.0:
            if ok[i]:
                out[i], valid[i] = p2r[i] @ I2P, True
            continue
        right = keys[t[keys] > q]
        left = keys[t[keys] <= q]
        if not len(left) or not len(right):
            continue
        j0, j1 = left[-1], right[0]
        s = (q - t[j0]) / (t[j1] - t[j0])
        pose = np.eye(4)
        rot = Slerp([0.0, 1.0], Rotation.from_matrix(p2r[[j0, j1], :3, :3]))
        pose[:3, :3] = rot([s]).as_matrix()[0]
        pose[:3, 3] = (1 - s) * p2r[j0, :3, 3] + s * p2r[j1, :3, 3]
        out[i], valid[i] = pose @ I2P, True
    return out, valid


@pytest.mark.parametrize("lag_s", [0.0, 0.013, -0.021])
def test_image_to_reference_is_the_chain(lag_s, make_sequence):
    seq = make_sequence(n_frames=12)
    got, valid = image_to_reference(seq, I2P, lag_s)
    want, want_valid = _expected(seq, lag_s)
    np.testing.assert_array_equal(valid, want_valid)
    assert valid.sum() >= 9 and not valid[-1]
    np.testing.assert_allclose(got[valid], want[valid], rtol=0, atol=1e-9)
    assert np.all(np.isnan(got[~valid]))


def test_with_calibration_adds_two_fields_and_keeps_the_rest(make_sequence):
    seq = make_sequence(n_frames=10)
    out = with_calibration(seq, I2P, 0.01)
    assert out.transform_names == ("ProbeToTracker", "ReferenceToTracker", "ImageToProbe",
                                   "ImageToReference")
    assert out.images is seq.images and out.image_valid is seq.image_valid
    for name in seq.transforms:
        assert out.transforms[name] is seq.transforms[name]
    assert out.frame_fields == seq.frame_fields and out.header_fields == seq.header_fields
    np.testing.assert_array_equal(out.transforms["ImageToProbe"], np.broadcast_to(I2P, (10, 4, 4)))
    assert out.transform_valid["ImageToProbe"].all()
    chain, valid = _expected(seq, 0.01)
    np.testing.assert_array_equal(out.transform_valid["ImageToReference"], valid)
    np.testing.assert_allclose(out.transforms["ImageToReference"][valid], chain[valid], atol=1e-9)
    np.testing.assert_array_equal(out.transforms["ImageToReference"][~valid],
                                  np.broadcast_to(np.eye(4), ((~valid).sum(), 4, 4)))


@pytest.mark.parametrize("suffix", [".igs.mha", ".igs.nrrd"])
def test_written_file_reads_back_with_the_fields_and_every_other_byte(suffix, make_sequence,
                                                                      tmp_path):
    seq = make_sequence(n_frames=8)
    plain, calibrated = tmp_path / f"plain{suffix}", tmp_path / f"calibrated{suffix}"
    write_sequence(seq, plain)
    write_sequence(with_calibration(seq, I2P, 0.0), calibrated)
    back = read_sequence(calibrated)
    chain, valid = _expected(seq, 0.0)
    np.testing.assert_array_equal(back.transform_valid["ImageToReference"], valid)
    np.testing.assert_allclose(back.transforms["ImageToReference"][valid], chain[valid],
                               rtol=0, atol=1e-9)
    # ImageToProbe carries the spacing: read as valid, as written, in every frame
    assert back.transform_valid["ImageToProbe"].all()
    np.testing.assert_array_equal(back.transforms["ImageToProbe"], np.broadcast_to(I2P, (8, 4, 4)))
    # every other line of the header is the one the uncalibrated file has, in order
    mine = ("ImageToProbeTransform", "ImageToReferenceTransform")

    def lines(path):
        text = path.read_bytes()
        head, _, data = text.partition(b"ElementDataFile" if "mha" in suffix else b"\n\n")
        return [ln for ln in head.split(b"\n") if not any(m.encode() in ln for m in mine)], data

    plain_lines, plain_data = lines(plain)
    cal_lines, cal_data = lines(calibrated)
    assert cal_lines == plain_lines
    assert cal_data.split(b"\n", 1)[-1] == plain_data.split(b"\n", 1)[-1]  # the pixels
    status = [ln for ln in calibrated.read_bytes().split(b"\n")
              if b"ImageToReferenceTransformStatus" in ln]
    assert [ln.endswith(b"= OK") or ln.endswith(b":=OK") for ln in status] == valid.tolist()


def test_a_calibrated_capture_is_recalibrated_from_its_tracker_poses(make_sequence):
    """Its old ImageToProbe / ImageToReference are replaced and never route the pose."""
    seq = make_sequence(n_frames=8)
    other = I2P.copy()
    other[:3, 3] += 40.0
    twice = with_calibration(with_calibration(seq, other, 0.0), I2P, 0.0)
    once = with_calibration(seq, I2P, 0.0)
    for name in once.transforms:
        np.testing.assert_array_equal(twice.transforms[name], once.transforms[name])
        np.testing.assert_array_equal(twice.transform_valid[name], once.transform_valid[name])


def test_no_probe_to_reference_is_one_clear_error(make_sequence):
    seq = make_sequence(names=("ProbeToTracker",))
    with pytest.raises(InputError, match=r"ProbeToReference.*it has: ProbeToTracker"):
        with_calibration(seq, I2P)
    with pytest.raises(InputError, match="last row"):
        with_calibration(make_sequence(), np.ones((4, 4)))


def test_a_transform_from_the_image_frame_reads_as_rotation_times_spacing(make_sequence,
                                                                        tmp_path):
    """Read back, a per-frame ImageToX keeps its spacing; a shear or NaN is invalid."""
    seq = make_sequence(n_frames=4)
    stack = np.broadcast_to(I2P, (4, 4, 4)).copy()
    stack[1, :3, :3] = (np.eye(3) + np.diag([0.0, 1e-4, 0.0])) @ stack[1, :3, :3]  # rounding
    stack[2, 0, 1] += 0.05  # a shear: not a rotation times the spacings
    stack[3, 1, 1] = np.nan
    path = tmp_path / "image_to_tracker.igs.mha"
    write_sequence(TrackedSequence(
        timestamps_s=seq.timestamps_s, images=seq.images,
        transforms={"ImageToTracker": stack},
        transform_valid={"ImageToTracker": np.ones(4, dtype=bool)},
    ), path)
    back = read_sequence(path)
    assert back.transform_valid["ImageToTracker"].tolist() == [True, True, False, False]
    got = back.transforms["ImageToTracker"]
    np.testing.assert_array_equal(got[0], I2P)  # exact stays bit for bit
    # the rounding is projected away, the column lengths (spacings) kept
    np.testing.assert_allclose(np.linalg.norm(got[1, :3, :3], axis=0),
                               np.linalg.norm(stack[1, :3, :3], axis=0), rtol=1e-15)
    unscaled = got[1, :3, :3] / np.linalg.norm(got[1, :3, :3], axis=0)
    np.testing.assert_allclose(unscaled.T @ unscaled, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(back.raw_transforms["ImageToTracker"][1], stack[1])
    assert any("ImageToTracker: 2 frames marked invalid" in note for note in back.notes)
