"""The N-wire workflow (calibrate_nwire): simulated captures with known truth, real PLUS data."""

from __future__ import annotations

import json

import numpy as np
import pytest
from calib_helpers import sequence_of

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire.calibrate import calibrate_nwire
from uscal.calib.nwire.config import read_calibration_config
from uscal.calib.nwire.metrics import mapped_point_errors
from uscal.calib.nwire.options import NWireOptions
from uscal.calib.nwire.uncertainty import UncertaintyOptions
from uscal.simulate.nwire import SimulatedNWire, simulate_nwire_geometry
from uscal.trackers.io import read_sequence

CONFIG = "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml"


def noisy_points(sim: SimulatedNWire, sigma_px: float, seed: int = 0) -> np.ndarray:
    """The simulated dots with Gaussian localisation noise (NaN kept)."""
    rng = np.random.default_rng(seed)
    return sim.points_px + rng.normal(0.0, sigma_px, sim.points_px.shape)


@pytest.fixture(scope="module")
def phantom(fcal20_definition):
    return fcal20_definition


@pytest.fixture(scope="module")
def sim(phantom):
    return simulate_nwire_geometry(
        phantom, n_frames=100, seed=31, tracker_noise_mm=0.1,
        image_size_px=(720, 540), spacing_mm_per_px=(0.085, 0.078),
    )


@pytest.fixture(scope="module")
def real(plus_dir):
    """The shared capture, its config and the default (nonlinear) calibration, computed once."""
    config = read_calibration_config(plus_dir / "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml")
    sequence = read_sequence(plus_dir / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha")
    result = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        options=NWireOptions(segmentation=config.segmentation),
    )
    return config, sequence, result


@pytest.mark.parametrize("method", ["nonlinear", "linear", "besl"])
def test_methods_recover_the_truth(sim, phantom, method):
    seq = sequence_of(sim)
    pts = noisy_points(sim, 1.0)  # ~0.08 mm dot noise
    res = calibrate_nwire(
        seq,
        phantom,
        sim.phantom_to_reference,
        options=NWireOptions(method=method),
        fiducials=pts,
    )
    err = mapped_point_errors(res.image_to_probe, sim.image_to_probe, sim.image_size_px)
    # nonlinear meets the 0.1 mm target; the middle-wire fits amplify the dot noise
    assert err["mean_mm"] < (0.1 if method == "nonlinear" else 0.3)
    assert res.calibration.segmented == int(sim.all_visible.sum())
    assert res.image_size == sim.image_size_px
    if method != "linear":
        rot = res.image_to_probe[:3, :3] / np.r_[res.spacing_mm_per_px, 1.0]
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    assert (res.solution is not None) == (method == "nonlinear")
    if res.solution is not None:  # the solver's frames are the segmented ones
        seg = np.flatnonzero(res.segmented)
        assert res.solution.used.shape == seg.shape
        assert set(np.unique(res.residual_capture_frame)) == set(np.flatnonzero(res.used))
        np.testing.assert_array_equal(seg[res.solution.residual_frame], res.residual_capture_frame)


def test_result_json_follows_the_schema(sim, phantom):
    seq = sequence_of(sim)
    res = calibrate_nwire(seq, phantom, sim.phantom_to_reference, fiducials=noisy_points(sim, 1.0))
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d["schema"] == "uscal.nwire/1"
    assert set(d) >= {"ImageToProbe", "spacing_mm_per_px", "image_size", "speed_of_sound_m_per_s",
                      "PhantomToReference", "tracker_lag_s", "calibration", "validation",
                      "cross_validation", "uncertainty", "frames"}
    assert np.linalg.norm(np.array(d["ImageToProbe"])[:3, 2]) == pytest.approx(1.0)
    cal = d["calibration"]
    assert set(cal["pre3d_mm"]) >= {"mean", "std", "median", "max", "mean_untrimmed",
                                    "along_wire_rms", "across_wire_rms"}
    assert set(cal["per_wire"]) == set(phantom.wire_names)
    assert len(d["frames"]) == sim.n_frames
    frame = d["frames"][int(np.flatnonzero(sim.all_visible)[0])]
    assert frame["set"] == "calibration" and frame["status"] == "ok"
    assert set(frame["points"]) == set(phantom.wire_names)
    lost = [f for f in d["frames"] if f["status"] != "ok"]
    assert all(not f["used"] for f in lost)


def test_validation_cross_validation_and_speed_of_sound(sim, phantom):
    other = simulate_nwire_geometry(
        phantom, n_frames=50, seed=32, tracker_noise_mm=0.1,
        image_to_probe=sim.image_to_probe, phantom_to_reference=sim.phantom_to_reference,
        image_size_px=(720, 540),
    )
    res = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=noisy_points(sim, 1.0),
        validation=sequence_of(other),
        validation_fiducials=noisy_points(other, 1.0, seed=1),
        options=NWireOptions(cross_validate=4, speed_of_sound_m_per_s=1480.0),
    )
    assert res.validation is not None
    assert res.validation.segmented == int(other.all_visible.sum())
    # held-out figures are no better than the calibration set's, and of the same size
    assert res.validation.reprojection.rms_mm < 2 * res.calibration.reprojection.rms_mm + 0.05
    cv = res.cross_validation
    assert cv["blocks"] == 4 and len(cv["per_block"]) == 4
    assert cv["reprojection2d_mm"]["rms"] >= 0.9 * res.calibration.reprojection.rms_mm
    # the axial column is scaled by scanner / medium speed, nothing else changes
    np.testing.assert_allclose(res.image_to_probe[:3, 1],
                               res.fitted_image_to_probe[:3, 1] * 1540 / 1480)
    np.testing.assert_array_equal(res.image_to_probe[:3, [0, 2, 3]],
                                  res.fitted_image_to_probe[:3, [0, 2, 3]])
    assert res.to_dict()["speed_of_sound_m_per_s"] == {"scanner": 1540.0, "assumed": 1480.0}
    frames = res.to_dict()["frames"]
    assert sum(f["set"] == "validation" for f in frames) == 50


def test_estimate_lag_fills_tracker_lag(phantom):
    sim = simulate_nwire_geometry(phantom, n_frames=150, seed=33, tracker_lag_s=0.09,
                                  tracker_noise_mm=0.05)
    res = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=noisy_points(sim, 0.5),
        options=NWireOptions(estimate_lag=True),
    )
    assert res.tracker_lag_s == pytest.approx(0.09, abs=0.01)
    assert res.to_dict()["tracker_lag_s"] == res.tracker_lag_s
    err = mapped_point_errors(res.image_to_probe, sim.image_to_probe, sim.image_size_px)
    assert err["mean_mm"] < 0.1



def test_a_lag_estimate_can_be_bootstrapped_from_the_result_alone(phantom):
    """``uscal nwire --estimate-lag --bootstrap N``: the result keeps its pose track.

    The block bootstrap refits the lag on each resample against the tracker's pose
    samples; calibrate_nwire keeps them on the result (not in its JSON), so
    add_uncertainty needs nothing else.
    """
    from uscal.calib.nwire.uncertainty import add_uncertainty

    sim = simulate_nwire_geometry(phantom, n_frames=80, seed=34, tracker_lag_s=0.05,
                                  tracker_noise_mm=0.05)
    res = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=noisy_points(sim, 0.5),
        options=NWireOptions(estimate_lag=True),
    )
    assert res.pose_track is not None and "pose_track" not in res.to_dict()
    boot = add_uncertainty(res, n_bootstrap=20).uncertainty["bootstrap"]
    assert boot["resamples"] - boot["failures"] >= 15
    sd = np.asarray(boot["sd"], dtype=float)
    assert sd.size and np.all(np.isfinite(sd)) and np.all(sd >= 0)

def test_estimate_lag_weights_by_the_frame_pose_noise(phantom):
    """Polaris-like marker noise: the GLS lag (pose noise model, the default) beats plain LS.

    A late tracker (+50 ms, DESIGN.md's sign) is recovered as +50 ms. Per-frame
    pose errors move all of a frame's wires together, as velocity x lag does; the
    frame-clustered model weights them and its sandwich sd covers the error.
    """
    from uscal.calib.nwire.uncertainty import nwire_uncertainty

    sim = simulate_nwire_geometry(phantom, n_frames=160, seed=35, tracker_lag_s=0.05,
                                  tracker_noise_mm=0.2, timestamp_jitter_s=0.001)
    pts = noisy_points(sim, 0.3, seed=35)
    errors, sds = {}, {}
    for model in ("pose", "independent"):
        res = calibrate_nwire(
            sequence_of(sim),
            phantom,
            sim.phantom_to_reference,
            fiducials=pts,
            options=NWireOptions(estimate_lag=True, noise_model=model),
        )
        unc = nwire_uncertainty(res, options=UncertaintyOptions(grid=(2, 2)))
        errors[model] = res.tracker_lag_s - 0.05
        sds[model] = float(unc.sd[list(unc.parameter_names).index("tracker_lag_s")])
        assert (res.solution.noise is not None) == (model == "pose")
    default = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=pts,
        options=NWireOptions(estimate_lag=True),
    )
    assert default.tracker_lag_s == errors["pose"] + 0.05
    assert abs(errors["pose"]) < 0.004  # the 5 ms target, with margin
    assert abs(errors["pose"]) < 3.0 * sds["pose"]
    assert sds["pose"] < 0.7 * sds["independent"]  # more efficient (1.1 vs 2.5 ms), and says so


def test_estimate_lag_combines_with_the_rigid_model(phantom):
    """``--estimate-lag --noise-model rigid``: the lag is recovered and its sd covers the error."""
    from uscal.calib.nwire.uncertainty import nwire_uncertainty

    sim = simulate_nwire_geometry(phantom, n_frames=160, seed=35, tracker_lag_s=0.05,
                                  tracker_noise_mm=0.2, timestamp_jitter_s=0.001)
    res = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=noisy_points(sim, 0.3, seed=35),
        options=NWireOptions(estimate_lag=True, noise_model="rigid"),
    )
    assert res.noise_model == "rigid"
    sd = float(nwire_uncertainty(res, options=UncertaintyOptions(grid=(2, 2))).sd[-1])
    assert abs(res.tracker_lag_s - 0.05) < max(3.0 * sd, 0.002) < 0.005
    err = mapped_point_errors(res.image_to_probe, sim.image_to_probe, sim.image_size_px)
    assert err["mean_mm"] < 0.1


def test_few_frames_fall_back_to_plain_least_squares(sim, phantom):
    """A per-frame error model cannot be estimated on a handful of frames."""
    pts = noisy_points(sim, 1.0)
    few = np.full_like(pts, np.nan)
    keep = np.flatnonzero(sim.all_visible)
    few[keep[:5]] = pts[keep[:5]]
    res = calibrate_nwire(sequence_of(sim), phantom, sim.phantom_to_reference, fiducials=few)
    assert res.noise_model == "independent"
    asked = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=few,
        options=NWireOptions(noise_model="rigid"),
    )
    assert asked.noise_model == "rigid"
    more = np.full_like(pts, np.nan)
    more[keep[:10]] = pts[keep[:10]]
    assert calibrate_nwire(sequence_of(sim), phantom, sim.phantom_to_reference,
                           fiducials=more).noise_model == "rigid"


def test_refine_phantom_corrects_a_perturbed_registration(phantom):
    from uscal.trackers.se3 import pose_from_rotvec

    sim = simulate_nwire_geometry(phantom, n_frames=120, seed=34, tracker_noise_mm=0.05)
    wrong = sim.phantom_to_reference @ pose_from_rotvec([0.01, -0.008, 0.012], [0.6, -0.4, 0.5])
    pts = noisy_points(sim, 0.5)
    plain = calibrate_nwire(sequence_of(sim), phantom, wrong, fiducials=pts)
    refined = calibrate_nwire(
        sequence_of(sim),
        phantom,
        wrong,
        fiducials=pts,
        options=NWireOptions(refine_phantom=True),
    )
    assert refined.noise_model == plain.noise_model == "rigid"  # the default model, combined
    assert refined.calibration.reprojection.rms_mm < 0.7 * plain.calibration.reprojection.rms_mm
    assert np.abs(refined.phantom_to_reference[:3, 3] - sim.phantom_to_reference[:3, 3]).max() < 0.3


def test_bad_inputs_are_refused(sim, phantom):
    pts = noisy_points(sim, 1.0)
    with pytest.raises(InputError, match=r"compute ProbeToReference.*it has: ProbeToTracker"):
        calibrate_nwire(sequence_of(sim, drop=("ReferenceToTracker",)), phantom,
                        sim.phantom_to_reference, fiducials=pts)
    few = np.full_like(pts, np.nan)
    few[:3] = sim.points_px[np.flatnonzero(sim.all_visible)[:3]]
    with pytest.raises(DegenerateDataError, match=r"only 3 of 100 frames segmented.*"
                       r"needs at least 10; top failure reasons: '9 of 9 dots missing' x97"):
        calibrate_nwire(
            sequence_of(sim),
            phantom,
            sim.phantom_to_reference,
            fiducials=few,
            options=NWireOptions(method="linear"),
        )
    with pytest.raises(InputError, match="method must be one of nonlinear, linear, besl"):
        calibrate_nwire(
            sequence_of(sim),
            phantom,
            sim.phantom_to_reference,
            fiducials=pts,
            options=NWireOptions(method="powell"),
        )
    with pytest.raises(InputError, match="need the nonlinear method"):
        calibrate_nwire(
            sequence_of(sim),
            phantom,
            sim.phantom_to_reference,
            fiducials=pts,
            options=NWireOptions(method="besl", estimate_lag=True),
        )


def test_single_image_besl_takes_the_spacing_of_its_all_wire_fit(sim, phantom):
    k = int(np.flatnonzero(sim.all_visible)[10])
    one = np.full_like(sim.points_px, np.nan)
    one[k] = sim.points_px[k]
    res = calibrate_nwire(
        sequence_of(sim),
        phantom,
        sim.phantom_to_reference,
        fiducials=one,
        options=NWireOptions(method="besl"),
    )
    assert res.affine is None and res.besl is not None
    assert res.used.sum() == 1
    # three middle-wire points fix the rigid part; the spacing is the frame's all-wire fit
    np.testing.assert_allclose(res.spacing_mm_per_px, sim.spacing_mm_per_px, rtol=0.02)


def _tilt_deg(image_to_probe: np.ndarray) -> float:
    """Angle between the image plane's normal and the probe's z axis, degrees."""
    normal = image_to_probe[:3, 2] / np.linalg.norm(image_to_probe[:3, 2])
    return float(np.degrees(np.arccos(abs(normal[2]))))


def test_real_capture_default_method(real):
    """The default (GLS, one rigid pose error per frame) on the shared capture.

    In-sample figures are reported, not targeted (docs/nwire.md). What the
    model must do: keep the image plane near the probe's z axis instead of
    tilting it to absorb the phantom registration error (the all-wire least
    squares tilts it 6.6 deg; PLUS's affine fit and every fit that models the
    per-frame error stay within 1.5 deg), and keep the spacing of PLUS.
    """
    _, _, res = real
    cal = res.calibration
    assert res.noise_model == "rigid" and res.to_dict()["noise_model"] == "rigid"
    assert cal.frames == 190
    assert cal.segmented >= 184  # PLUS: 184
    assert cal.used >= 0.9 * cal.segmented
    assert _tilt_deg(res.image_to_probe) < 2.0
    rot = res.image_to_probe[:3, :3] / np.r_[res.spacing_mm_per_px, 1.0]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    # PLUS's spacing on this capture: 0.0803 x 0.0745 mm/px
    np.testing.assert_allclose(res.spacing_mm_per_px, [0.0803, 0.0745], rtol=0.03)


def test_real_capture_default_predicts_held_out_2d_better_than_linear(real):
    """Block cross-validation (K = 5): the default's held-out 2D beats PLUS's linear fit.

    Measured (benchmarks/bench_estimators.py): 0.497 mm against 0.558 mm. Its
    held-out PRE3D is not better (0.600 against 0.557 mm): PRE3D is what the
    affine fit minimises, and on this capture both figures are dominated by the
    session's phantom registration error (docs/nwire.md), so it is not asserted.
    """
    config, sequence, default = real
    args = (sequence, config.phantom, config.phantom_to_reference)
    ours = calibrate_nwire(*args, NWireOptions(cross_validate=5), fiducials=default.fiducials)
    linear = calibrate_nwire(*args, NWireOptions(method="linear", cross_validate=5),
                             fiducials=default.fiducials)
    held = ours.cross_validation["reprojection2d_mm"]["rms"]
    assert held < linear.cross_validation["reprojection2d_mm"]["rms"] - 0.03
    # held-out PRE3D within 10 % of linear's (0.600 vs 0.557 mm)
    assert ours.cross_validation["pre3d_mm"]["mean"] < 1.1 * linear.cross_validation[
        "pre3d_mm"]["mean"]


def test_real_capture_linear_matches_plus(real):
    config, sequence, default = real
    res = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        options=NWireOptions(method="linear"),
        fiducials=default.fiducials,
    )
    # PLUS baseline (FreehandCalibration3NWires_fCal2.0): PRE3D 0.4791 +- 0.2266 mm, 2D 6.3 px
    assert res.calibration.pre3d.mean_mm == pytest.approx(0.479, abs=0.03)
    assert res.calibration.pre3d.std_mm == pytest.approx(0.227, abs=0.03)
    assert res.calibration.reprojection.rms_px == pytest.approx(6.3, abs=0.4)
    np.testing.assert_allclose(res.spacing_mm_per_px, [0.0803, 0.0745], atol=0.0005)


def test_read_calibration_config(plus_dir):
    config = read_calibration_config(plus_dir / CONFIG)
    assert len(config.phantom.wire_names) == 9 and config.phantom.wire_names[0] == "7:G1_g1"
    assert config.phantom_to_reference[0, 3] == pytest.approx(15.6642)
    assert config.phantom_to_reference[2, 1] == pytest.approx(0.999854)
    assert config.phantom_to_reference_error_mm == pytest.approx(0.660751)
    assert config.segmentation.approximate_spacing_mm_per_pixel == pytest.approx(0.078)
    assert "ImageToTransducerOriginPixel" in {r.name for r in config.coordinate_definitions}


def test_plus_export_takes_the_validation_error(sim, phantom, tmp_path, plus_dir):
    import xml.etree.ElementTree as ET

    from uscal.calib.nwire.plus_export import plus_image_to_probe, write_plus_config

    other = simulate_nwire_geometry(
        phantom, n_frames=40, seed=35, image_to_probe=sim.image_to_probe,
        phantom_to_reference=sim.phantom_to_reference, image_size_px=(720, 540),
    )
    res = calibrate_nwire(
        sequence_of(sim), phantom, sim.phantom_to_reference, fiducials=noisy_points(sim, 1.0),
        validation=sequence_of(other), validation_fiducials=noisy_points(other, 1.0, seed=2),
    )
    config = read_calibration_config(plus_dir / CONFIG)
    out = tmp_path / "plus.xml"
    write_plus_config(res, config, out)
    item = [t for t in ET.parse(out).getroot().iter("Transform")
            if (t.get("From"), t.get("To")) == ("Image", "Probe")]
    assert len(item) == 1
    assert float(item[0].get("Error")) == pytest.approx(res.validation.pre3d.mean_mm, rel=1e-5)
    m = np.array(item[0].get("Matrix").split(), dtype=float).reshape(4, 4)
    np.testing.assert_allclose(m, plus_image_to_probe(res.image_to_probe), rtol=1e-9, atol=1e-12)


def test_default_truth_error_is_what_the_tracker_noise_allows(phantom):
    """Polaris-like marker noise (0.15 mm on both tools), 120 frames, 0.5 px dot noise.

    Every frame carries one pose error (both tools' noise, levered to the
    wires), seen in the residuals as the per-frame common shift. No estimator
    can do better than averaging it over the frames: with a common shift of
    ``c`` mm RMS (in-plane, two axes) over N frames the calibration's error has
    about ``c / sqrt(2 N)`` sd per axis, i.e. a mean 3D error of
    ``sqrt(8 / pi) c / sqrt(2 N)``. The default must reach that within a factor
    of 1.5, beat the all-wire least squares (the old default, which tilts the
    plane to fit the shifts) and keep the plane's rotation within 0.25 deg.
    """
    from uscal.calib.validation import validate_against_truth

    sim = simulate_nwire_geometry(phantom, n_frames=120, seed=3, tracker_noise_mm=0.15)
    pts = noisy_points(sim, 0.5, seed=3)
    results = {
        model: calibrate_nwire(
            sequence_of(sim),
            phantom,
            sim.phantom_to_reference,
            fiducials=pts,
            options=NWireOptions(noise_model=model),
        )
        for model in (None, "independent")
    }
    default = results[None]
    assert default.noise_model == "rigid"
    check = {m: validate_against_truth(r.image_to_probe, sim.image_to_probe, sim.image_size_px)
             for m, r in results.items()}
    shift = default.calibration.reprojection.common_shift_rms_mm
    expected = np.sqrt(8.0 / np.pi) * shift / np.sqrt(2.0 * default.calibration.used)
    assert 0.2 < shift < 0.6  # the simulated tracker noise is there
    assert check[None].mapped_mean_mm < 1.5 * expected
    assert check[None].mapped_mean_mm < check["independent"].mapped_mean_mm
    assert check[None].rotation_error_deg < 0.25
