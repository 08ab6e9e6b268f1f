"""Tracker CSV/TSV exports: named quaternion orders and Euler conventions, bad values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal._errors import InputError, SequenceFormatError
from uscal.trackers.se3 import pose_from_euler
from uscal.trackers.tracker_csv import read_tracker_csv


def _write(path: Path, rows: list[list[object]], header: list[str], sep: str = ",") -> Path:
    lines = [sep.join(header)] + [sep.join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_quaternion_wxyz_and_xyzw_give_the_same_poses(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    rot = Rotation.random(5, random_state=rng)
    q_xyzw = rot.as_quat()
    pos = rng.normal(0, 100, (5, 3))
    t = np.arange(5) * 0.02
    a = _write(
        tmp_path / "a.csv",
        [[t[i], *pos[i], q_xyzw[i, 3], *q_xyzw[i, :3]] for i in range(5)],
        ["Time", "Tx", "Ty", "Tz", "Q0", "Qx", "Qy", "Qz"],
    )
    b = _write(
        tmp_path / "b.tsv",
        [[t[i], *pos[i], *q_xyzw[i]] for i in range(5)],
        ["time", "x", "y", "z", "qx", "qy", "qz", "qw"],
        sep="\t",
    )
    sa = read_tracker_csv(
        a,
        time_column="time",
        position_columns=("tx", "ty", "tz"),
        quaternion_columns=("Q0", "Qx", "Qy", "Qz"),
        quaternion_order="wxyz",
    )
    sb = read_tracker_csv(
        b, time_column="time", quaternion_columns=("qx", "qy", "qz", "qw"), quaternion_order="xyzw"
    )
    expected = np.tile(np.eye(4), (5, 1, 1))
    expected[:, :3, :3] = rot.as_matrix()
    expected[:, :3, 3] = pos
    for seq in (sa, sb):
        assert seq.images is None
        np.testing.assert_allclose(seq.transforms["ProbeToTracker"], expected, atol=1e-12)
        assert seq.transform_valid["ProbeToTracker"].all()
        np.testing.assert_allclose(seq.timestamps_s, t)


@pytest.mark.parametrize("convention", ["rz_ry_rx", "rx_ry_rz"])
def test_euler_columns_in_degrees(tmp_path: Path, convention: str) -> None:
    # the seed thesis's Figure 44 layout: probe Rz, Ry, Rx, x, y, z (degrees, mm)
    rows = [[-50.891876, -1.402806, -1.7601378, 170.676743, 146.246323, -1.9619325],
            [-52.143525, -1.2905273, -1.3039753, 169.548523, 144.237595, -3.4560287]]  # fmt: skip
    path = _write(
        tmp_path / "p.csv",
        rows,
        ["probe Rz", "probe Ry", "probe Rx", "probe x", "probe y", "probe z"],
    )
    seq = read_tracker_csv(
        path, name="ProbeToReference", time_column=None, frame_rate_hz=33.0,
        position_columns=("probe x", "probe y", "probe z"),
        euler_columns=("probe Rx", "probe Ry", "probe Rz"), euler_convention=convention,
    )  # fmt: skip
    np.testing.assert_allclose(seq.timestamps_s, [0.0, 1 / 33])
    for i, row in enumerate(rows):
        rz, ry, rx, *xyz = row
        expected = pose_from_euler(np.deg2rad([rx, ry, rz]), xyz, convention=convention)
        np.testing.assert_allclose(seq.transforms["ProbeToReference"][i], expected, atol=1e-12)


def test_missing_and_non_numeric_values_mark_frames_invalid(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text(
        "t,x,y,z,rx,ry,rz,comment\n"
        "0.0,1,2,3,0,0,0,first\n"
        "0.1,1,,3,0,0,0,gap\n"
        "0.2,1,2,3,abc,0,0,text\n"
        ",1,2,3,0,0,0,no time\n"
        "0.3,1,2,3,0,0,0,\n"
    )
    seq = read_tracker_csv(path, time_column="t", euler_columns=("rx", "ry", "rz"),
                           euler_convention="rz_ry_rx", angle_unit="rad")  # fmt: skip
    assert seq.n_frames == 4
    assert seq.transform_valid["ProbeToTracker"].tolist() == [True, False, False, True]
    assert seq.frame_fields["comment"] == ("first", "gap", "text", "")
    assert any("1 rows without a numeric time" in n for n in seq.notes)


def test_the_rotation_form_must_be_named(tmp_path: Path) -> None:
    path = _write(
        tmp_path / "e.csv", [[0, 1, 2, 3, 0, 0, 0]], ["timestamp", "x", "y", "z", "rx", "ry", "rz"]
    )
    with pytest.raises(InputError, match="euler_convention is required"):
        read_tracker_csv(path, euler_columns=("rx", "ry", "rz"))
    with pytest.raises(InputError, match="quaternion_order is required"):
        read_tracker_csv(path, quaternion_columns=("rx", "ry", "rz", "x"))
    with pytest.raises(InputError, match="either quaternion_columns"):
        read_tracker_csv(path)
    with pytest.raises(SequenceFormatError, match=r"e\.csv: no rotation column 'alpha'"):
        read_tracker_csv(path, euler_columns=("alpha", "ry", "rz"), euler_convention="rx_ry_rz")


def test_unreadable_tables(tmp_path: Path) -> None:
    with pytest.raises(SequenceFormatError, match="no such file"):
        read_tracker_csv(
            tmp_path / "none.csv", euler_columns=("a", "b", "c"), euler_convention="rz_ry_rx"
        )
    empty = tmp_path / "empty.csv"
    empty.write_text("timestamp,x,y,z,rx,ry,rz\n")
    with pytest.raises(SequenceFormatError, match="no rows"):
        read_tracker_csv(empty, euler_columns=("rx", "ry", "rz"), euler_convention="rz_ry_rx")
