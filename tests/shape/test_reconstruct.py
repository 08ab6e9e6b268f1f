"""Reconstruction through the calibrated chain on simulated tracked sweeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from shape_helpers import small_sweep

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire.result_io import CalibrationChain
from uscal.shape.cmm import compare
from uscal.shape.reconstruct import (
    CSV_COLUMNS,
    read_centreline_csv,
    reconstruct,
    write_centreline_csv,
)


def chain(truth, lag=None):
    return CalibrationChain(truth.image_to_probe, truth.image_size,
                            truth.tracker_lag_s if lag is None else lag)


@pytest.mark.parametrize("method", ["akf", "pf"])
def test_centreline_on_the_true_catheter(sweep, method):
    c = reconstruct(sweep.sequence, chain(sweep.truth), method)
    assert c.counts() == {"measured": 60, "bridged": 0, "lost": 0}
    r = compare(c, sweep.truth.centreline_mm[::200], reference_curve_mm=sweep.truth.centreline_mm)
    # 0.2 mm pixels, anti-aliased tube: the centroid is within a tenth of a pixel
    assert r.directed_max_mm < 0.1
    assert r.coverage_mm < 0.3  # up to 0.5 mm between frames
    cov = c.covariances_mm2[10]
    assert np.all(np.linalg.eigvalsh(cov) > -1e-12)
    # in-plane covariance: the image normal is a null direction
    normal = c.image_to_reference[10, :3, 2]
    assert abs(normal @ cov @ normal) < 1e-9 * np.trace(cov)


def test_tracker_lag_is_applied():
    sim = small_sweep(tracker_lag_s=0.06, seed=4)
    good = reconstruct(sim.sequence, chain(sim.truth), "akf")
    bad = reconstruct(sim.sequence, chain(sim.truth, lag=0.0), "akf")
    err_good = np.linalg.norm(good.points_mm - sim.truth.points_mm, axis=1)
    err_bad = np.linalg.norm(bad.points_mm - sim.truth.points_mm, axis=1)
    assert np.nanmax(err_good) < 0.1
    assert np.nanmax(err_bad) > 3 * np.nanmax(err_good)
    # no extrapolation: the last frames' poses at t + 60 ms are outside the stream
    assert good.status[-1] == "lost" and any("tracker lag" in n for n in good.notes)


def blank(sequence, frames):
    images = sequence.images.copy()
    images[frames] = 10
    return dataclasses.replace(sequence, images=images)


def test_short_gaps_are_bridged_long_ones_lost(sweep):
    seq = blank(sweep.sequence, list(range(10, 14)) + list(range(30, 42)))
    c = reconstruct(seq, chain(sweep.truth), "akf", max_gap_frames=5)
    assert (c.status[10:14] == "bridged").all()
    assert (c.status[30:42] == "lost").all()
    assert np.isnan(c.points_mm[30:42]).all()
    assert (c.status[42:] == "measured").all()  # re-acquired after the gap
    err = np.linalg.norm(c.points_mm - sweep.truth.points_mm, axis=1)
    assert np.nanmax(err[10:14]) < 0.5


def test_refuses_a_sweep_lost_for_too_many_frames(sweep):
    seq = blank(sweep.sequence, list(range(5, 45)))
    with pytest.raises(DegenerateDataError, match=r"catheter lost in 40 of 60 frames \(5-44\)"):
        reconstruct(seq, chain(sweep.truth), "kf")
    with pytest.raises(DegenerateDataError, match="no catheter cross-section found in any"):
        reconstruct(blank(sweep.sequence, slice(None)), chain(sweep.truth), "akf")


def test_refuses_another_image_size_and_pf_smoothing(sweep):
    other = CalibrationChain(sweep.truth.image_to_probe, (640, 480), 0.0, source="cal.json")
    with pytest.raises(InputError, match=r"cal.json: image_size is 640x480 px but .* 240x200"):
        reconstruct(sweep.sequence, other, "akf")
    with pytest.raises(InputError, match="smoothing"):
        reconstruct(sweep.sequence, chain(sweep.truth), "pf", smooth=True)
    with pytest.raises(InputError, match="method must be one of kf, akf, pf"):
        reconstruct(sweep.sequence, chain(sweep.truth), "ukf")


def test_csv_round_trip(tmp_path, sweep):
    seq = blank(sweep.sequence, list(range(30, 45)))
    c = reconstruct(seq, chain(sweep.truth), "akf", smooth=True)
    path = tmp_path / "centreline.csv"
    write_centreline_csv(path, c)
    header = path.read_text().splitlines()[0]
    assert header == ",".join(CSV_COLUMNS) == "frame,timestamp_s,u_px,v_px,x_mm,y_mm,z_mm,status"
    back = read_centreline_csv(path)
    np.testing.assert_allclose(back["x_mm"], c.points_mm[:, 0], atol=1e-4)
    assert (back["status"] == c.status).all()
    lost_row = path.read_text().splitlines()[1 + 35]
    assert lost_row.endswith(",,,,,lost")


def test_calibration_covariance_is_propagated(sweep):
    names = ("rot_x_rad", "rot_y_rad", "rot_z_rad", "tx_mm", "ty_mm", "tz_mm")
    sd = np.array([1e-3, 1e-3, 1e-3, 0.2, 0.2, 0.2])
    cal = dataclasses.replace(chain(sweep.truth), parameter_names=names,
                              parameter_covariance=np.diag(sd**2))
    with_cal = reconstruct(sweep.sequence, cal, "akf")
    without = reconstruct(sweep.sequence, chain(sweep.truth), "akf")
    extra = with_cal.covariances_mm2[20] - without.covariances_mm2[20]
    # translation sd 0.2 mm per axis: at least 0.04 mm^2 in every direction
    assert np.all(np.linalg.eigvalsh(extra) > 0.04 - 1e-9)
    assert any("parameter covariance" in n for n in with_cal.notes)


def test_initial_point_picks_the_catheter_next_to_a_larger_blob(sweep):
    images = sweep.sequence.images.copy()
    vv, uu = np.mgrid[: images.shape[1], : images.shape[2]]
    u0, v0 = sweep.truth.centres_px[0]
    far = (uu - (u0 + 70)) ** 2 + (vv - v0) ** 2 <= 15**2  # twice the catheter's radius
    images[0][far] = 220
    seq = dataclasses.replace(sweep.sequence, images=images)
    lost = reconstruct(seq, chain(sweep.truth), "akf")  # the largest blob: the wrong one
    assert np.linalg.norm(lost.points_px[0] - sweep.truth.centres_px[0]) > 20
    found = reconstruct(seq, chain(sweep.truth), "akf", initial_px=(u0 + 2, v0 - 2))
    err = np.linalg.norm(found.points_mm - sweep.truth.points_mm, axis=1)
    assert np.nanmax(err) < 0.2
