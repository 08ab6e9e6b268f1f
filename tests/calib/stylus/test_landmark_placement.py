"""Divot wander in the stylus simulator, and the ways of placing a landmark from a touch."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.calib.stylus._placement import PLACEMENT_METHODS
from uscal.calib.stylus.landmark_placement import (
    place_touch_points,
    robust_location,
    steadiest_window,
)
from uscal.calib.stylus.pivot import calibrate_pivot, calibrate_pivots
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.stylus import (
    DivotWander,
    simulate_landmark_recording,
    simulate_pivot_recording,
)


@pytest.fixture(scope="module")
def fcal20():
    return builtin_phantom("fcal-2.0").definition


def _tips(rec) -> np.ndarray:
    poses = rec.stylus_to_reference
    return poses[:, :3, :3] @ rec.tip_mm + poses[:, :3, 3]


# ---------------------------------------------------------------------- simulator


def test_wander_stays_on_the_cone_wall():
    # noise-free: the true tip's positions are the wander itself, on the 90-degree cone
    wander = DivotWander(wall_rms_mm=0.3, correlation_s=0.5, half_angle_deg=45.0)
    rec = simulate_pivot_recording(
        position_noise_mm=0.0, wander=wander, duration_s=60.0, seed=4
    )
    offset = _tips(rec) - rec.touch_points_mm[0]  # from the apex, Reference frame
    dist = np.linalg.norm(offset, axis=1)
    # RMS distance along the wall as asked (60 s = 120 correlation times: ~7 % spread)
    assert np.sqrt(np.mean(dist**2)) == pytest.approx(0.3, rel=0.2)
    # on the wall: the climb along the axis equals the distance from the axis (45 degrees)
    axis = rec.reference_to_tracker[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    climb = offset @ axis
    radial = np.linalg.norm(offset - np.outer(climb, axis), axis=1)
    np.testing.assert_allclose(climb, radial, atol=1e-9)
    assert np.all(climb >= -1e-12)  # never below the apex
    # correlated in time: lag-one autocorrelation of the radial part is exp(-dt / tau)
    lateral = offset - np.outer(climb, axis)
    r1 = np.sum(lateral[1:] * lateral[:-1]) / np.sum(lateral * lateral)
    assert r1 == pytest.approx(np.exp(-0.05 / 0.5), abs=0.05)


def test_tilt_coupled_slide_moves_the_pivot_fit_along_the_shaft():
    # a tip that slides with the tilt turns about a point off the tip: the swing fit
    # (in-sample, residual smaller) puts the tip there, the bias the held-out check must catch
    wander = DivotWander(wall_rms_mm=0.3, tilt_coupling=1.0)
    rec = simulate_pivot_recording(position_noise_mm=0.0, wander=wander, swing_deg=40.0, seed=2)
    cal = calibrate_pivot(rec.stylus_to_reference)
    shaft = rec.tip_mm / np.linalg.norm(rec.tip_mm)
    error = cal.tip_mm - rec.tip_mm
    # the lateral slide sin(45) * 0.3 mm per unit RMS tilt (~0.2 rad): ~1 mm along the shaft
    assert 0.6 < error @ shaft < 1.4
    assert np.linalg.norm(error - (error @ shaft) * shaft) < 0.25 * abs(error @ shaft)
    # the fitted (wrong) tip explains the swings better than the true one
    true_spread = np.linalg.norm(_tips(rec) - _tips(rec).mean(axis=0), axis=1)
    assert cal.rms_mm < 0.5 * np.sqrt(np.mean(true_spread**2))


def test_lean_varies_the_shaft_and_keeps_the_rest(fcal20):
    plain = simulate_landmark_recording(fcal20, order=[0, 1, 2, 4, 5], seed=7)
    leaned = simulate_landmark_recording(fcal20, order=[0, 1, 2, 4, 5], lean_deg=30.0, seed=7)
    # the child generator leaves the scene, the touches and the reference noise unchanged
    np.testing.assert_array_equal(plain.touch_points_mm, leaned.touch_points_mm)
    np.testing.assert_array_equal(
        plain.sequence.transforms["ReferenceToTracker"],
        leaned.sequence.transforms["ReferenceToTracker"],
    )
    shafts = []
    for rec in (plain, leaned):
        sty = rec.sequence.transforms["StylusToTracker"]
        per_touch = []
        for a, b in rec.touch_frames:
            d = -sty[a:b, :3, :3] @ rec.tip_mm
            per_touch.append(d.mean(axis=0) / np.linalg.norm(d.mean(axis=0)))
        shafts.append(np.array(per_touch))
    up = np.array([0.0, 0.0, 1.0])
    assert np.all(np.degrees(np.arccos(shafts[0] @ up)) < 3.0)  # always about the line of sight
    lean = np.degrees(np.arccos(np.clip(shafts[1] @ up, -1, 1)))
    np.testing.assert_allclose(lean, 30.0, atol=3.0)  # the swing averages about the axis
    # the tip still rests on each touched point (no wander): tip positions centred on it
    tips = _tips(leaned)
    for (a, b), point in zip(leaned.touch_frames, leaned.touch_points_mm):
        assert np.linalg.norm(tips[a:b].mean(axis=0) - point) < 0.15


def test_divot_wander_checks_its_values():
    with pytest.raises(InputError, match="tilt_coupling must be in"):
        DivotWander(tilt_coupling=1.5)
    with pytest.raises(InputError, match="half_angle_deg"):
        DivotWander(half_angle_deg=90.0)
    with pytest.raises(InputError, match="wall_rms_mm"):
        DivotWander(wall_rms_mm=-0.1)
    with pytest.raises(InputError, match="settle_s"):
        DivotWander(settle_s=0.0)


# ---------------------------------------------------------------------- placement


def test_steadiest_window_finds_the_still_second(rng):
    times = np.arange(100) * 0.05
    tips = rng.normal(0.0, 0.5, (100, 3))
    tips[40:60] = rng.normal(0.0, 0.05, (20, 3))  # 1 s of a still tip
    assert steadiest_window(tips, times, 1.0) == (40, 60)
    # a touch shorter than the window is used whole
    assert steadiest_window(tips[:10], times[:10], 1.0) == (0, 10)
    with pytest.raises(InputError, match="window_s"):
        steadiest_window(tips, times, 0.0)


def test_robust_location_ignores_a_slide(rng):
    # 70 % of the frames in the apex, 30 % slid 1.5 mm up the wall
    points = rng.normal(0.0, 0.2, (200, 3))
    points[140:] += [1.5, 0.0, 1.5]
    location, weights = robust_location(points, points[:20].mean(axis=0))
    assert np.linalg.norm(location) < 0.06  # the plain mean is 0.64 mm off
    assert np.linalg.norm(points.mean(axis=0)) > 0.6
    assert weights[140:].max() < 0.05 and weights[:140].mean() > 0.8


@pytest.mark.parametrize("method", PLACEMENT_METHODS)
def test_every_placement_is_exact_without_noise(fcal20, method):
    rec = simulate_landmark_recording(
        fcal20, order=[0, 3, 5, 6], position_noise_mm=0.0, divot_error_mm=0.0, seed=3
    )
    frames = [np.arange(a, b) for a, b in rec.touch_frames]
    points = place_touch_points(
        rec.stylus_to_reference, rec.sequence.timestamps_s, frames, rec.tip_mm, method=method
    )
    np.testing.assert_allclose(points.points_mm, rec.touch_points_mm, atol=1e-9)
    assert points.method == method
    assert np.all(points.windows_s[:, 1] > points.windows_s[:, 0])
    if method == "steady":  # about 1 s of the 4 s touch
        np.testing.assert_allclose(np.diff(points.windows_s, axis=1), 0.95, atol=0.06)


def test_placements_with_a_settling_tip(fcal20):
    # the tip lands and leaves 0.8 mm up the wall, with little tracker noise: the pivot
    # point (mean of the whole touch) takes some of it, the steadiest second little
    # (0.45-0.65 of it over seeds 5-8), the biweight a little less than the mean
    wander = DivotWander(wall_rms_mm=0.05, settle_mm=0.8, settle_s=0.5)
    rec = simulate_landmark_recording(
        fcal20, position_noise_mm=0.05, divot_error_mm=0.0, wander=wander, seed=5
    )
    frames = [np.arange(a, b) for a, b in rec.touch_frames]
    err = {}
    for method in PLACEMENT_METHODS:
        pts = place_touch_points(
            rec.stylus_to_reference, rec.sequence.timestamps_s, frames, rec.tip_mm, method=method
        )
        err[method] = np.sqrt(np.mean(np.sum((pts.points_mm - rec.touch_points_mm) ** 2, 1)))
    assert err["steady"] < 0.75 * err["pivot"]
    assert err["robust"] < err["pivot"]


def test_place_touch_points_refusals(fcal20):
    rec = simulate_landmark_recording(fcal20, order=[0, 1, 2, 3], seed=1)
    poses, times = rec.stylus_to_reference, rec.sequence.timestamps_s
    with pytest.raises(InputError, match="method must be one of pivot, steady, robust"):
        place_touch_points(poses, times, [np.arange(10)], rec.tip_mm, method="mean")
    with pytest.raises(InputError, match="at least 3 frames"):
        place_touch_points(poses, times, [np.arange(2)], rec.tip_mm)
    with pytest.raises(InputError, match="tip_mm must be a finite"):
        place_touch_points(poses, times, [np.arange(10)], [1.0, 2.0])


def test_pivot_placement_is_the_multi_pivot_fit(fcal20):
    # with the tip fixed, "pivot" is exactly calibrate_pivots' pivot points
    rec = simulate_landmark_recording(fcal20, order=[0, 2, 4, 6], seed=9)
    frames = [np.arange(a, b) for a, b in rec.touch_frames]
    pts = place_touch_points(
        rec.stylus_to_reference, rec.sequence.timestamps_s, frames, rec.tip_mm, method="pivot"
    )
    labels = np.concatenate([np.full(len(f), k) for k, f in enumerate(frames)])
    multi = calibrate_pivots(
        rec.stylus_to_reference[np.concatenate(frames)], labels, tip_mm=rec.tip_mm
    )
    np.testing.assert_array_equal(pts.points_mm, multi.pivots_mm)
