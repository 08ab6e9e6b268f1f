"""CMM comparison: spline through sparse points, directed distance, coverage, raw Hausdorff."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.shape.cmm import (
    THESIS_CATHETERS,
    cmm_curve,
    compare,
    hausdorff,
    read_cmm_csv,
    thesis_cmm_points,
)


def circle_points(n, radius=50.0, span=np.pi / 2):
    a = np.linspace(0, span, n)
    return np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(n)]


def test_thesis_cmm_points_are_package_data():
    counts = {name: len(thesis_cmm_points(name)) for name in THESIS_CATHETERS}
    assert counts == {"straight": 5, "curvy": 13, "planar": 6, "unplanar": 14}
    straight = thesis_cmm_points("straight")
    np.testing.assert_allclose(straight[0], [122.176, 95.811, -201.166 - 1.5])  # z offset
    with pytest.raises(InputError, match="catheter must be one of"):
        thesis_cmm_points("spiral")


def test_spline_through_sparse_points_follows_a_circle():
    cmm = circle_points(8)  # 11 mm apart on a 50 mm radius
    curve = cmm_curve(cmm)
    radius = np.linalg.norm(curve[:, :2], axis=1)
    assert np.max(np.abs(radius - 50.0)) < 0.05
    # the curve passes through every CMM point
    d = np.min(np.linalg.norm(curve[:, None] - cmm[None], axis=2), axis=0)
    assert d.max() < 0.03


def test_a_perfect_centreline_scores_zero_but_its_raw_hausdorff_is_the_spacing():
    cmm = circle_points(8)
    estimate = circle_points(400)
    r = compare(estimate, cmm)
    assert r.directed_max_mm < 0.05 and r.coverage_mm < 0.05
    gap = np.linalg.norm(cmm[1] - cmm[0])
    assert r.half_largest_gap_mm == pytest.approx(gap / 2)
    # the arc's midpoint is 2 R sin(delta / 4) from both ends; the estimate's samples are
    # 0.2 mm apart and straddle it, so up to 0.1 mm less
    delta = np.pi / 2 / 7
    assert r.hausdorff_raw_mm == pytest.approx(2 * 50 * np.sin(delta / 4) - 0.05, abs=0.06)
    assert r.swept_length_mm == pytest.approx(50 * np.pi / 2, rel=1e-3)


def test_offset_and_partial_coverage_are_seen():
    cmm = np.c_[np.linspace(0, 100, 6), np.zeros(6), np.zeros(6)]
    est = np.c_[np.linspace(10, 90, 161), np.full(161, 0.3), np.zeros(161)]
    est[80:100] = np.nan  # a lost stretch of 10 mm: the polyline breaks there
    r = compare(est, cmm)
    assert r.directed_max_mm == pytest.approx(0.3, abs=1e-9)
    assert r.directed_mean_mm == pytest.approx(0.3, abs=1e-9)
    assert r.swept_length_mm == pytest.approx(80.0, abs=1e-6)
    # coverage: the middle of the 10.5 mm hole is 5.25 mm from the estimate (plus the offset)
    assert r.coverage_mm == pytest.approx(np.hypot(5.25, 0.3), abs=0.03)
    assert r.n_points == 141
    with pytest.raises(InputError, match="need at least 2 estimated points"):
        compare(np.full((5, 3), np.nan), cmm)


def test_hausdorff():
    a = np.array([[0.0, 0], [1, 0]])
    b = np.array([[0.0, 0], [1, 0], [4, 0]])
    assert hausdorff(a, b) == 3.0


def test_read_cmm_csv(tmp_path):
    good = tmp_path / "cmm.csv"
    good.write_text("# comment\nx,y,z\n1,2,3\n4;5;6\n7\t8\t9\n")
    np.testing.assert_allclose(read_cmm_csv(good), [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    two = tmp_path / "two.csv"
    two.write_text("x,y\n1,2\n3,4\n")
    with pytest.raises(InputError, match=r"two.csv: line 2 has 2 columns, need three numeric"):
        read_cmm_csv(two)
    text = tmp_path / "text.csv"
    text.write_text("x,y,z\n1,2,3\na,b,c\n")
    with pytest.raises(InputError, match=r"text.csv: line 3 is not numeric"):
        read_cmm_csv(text)
    one = tmp_path / "one.csv"
    one.write_text("1,2,3\n")
    with pytest.raises(InputError, match="need at least 2 CMM points"):
        read_cmm_csv(one)
    with pytest.raises(InputError, match="no such file"):
        read_cmm_csv(tmp_path / "missing.csv")
