"""Temporal calibration: lag recovery on simulated water-tank recordings, refusals, CLI."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from report_checks import assert_figure

from uscal._errors import DegenerateDataError, InputError, TimestampError
from uscal.calib.temporal.lag import SCHEMA, estimate_lag, lag_from_dict, temporal_calibration
from uscal.calib.temporal.report import write_temporal_report
from uscal.calib.temporal.signals import (
    count_reversals,
    fit_lines_robust,
    tracker_position_signal,
    video_line_signal,
)
from uscal.cli import main
from uscal.simulate.water_tank import LineRecording, simulate_line_recording
from uscal.trackers.interpolate import interpolate_poses
from uscal.trackers.io import write_sequence
from uscal.trackers.repository import frame_transforms

# With 180 frames of 96 x 80 px, 0.6 mm/px and 1 ms timestamp jitter, the
# block-bootstrap sd of the lag is 0.3-0.5 ms; 2 ms is the accuracy asked of
# `uscal temporal` and about 5 sd.
LAG_TOL_S = 0.002
N_BOOT = 40


def _record(lag_s: float, seed: int = 1, **kw: object) -> LineRecording:
    opts: dict[str, object] = {"duration_s": 12.0, "video_rate_hz": 15.0, "seed": seed}
    opts.update(kw)
    return simulate_line_recording(tracker_lag_s=lag_s, **opts)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def recording() -> LineRecording:
    return _record(0.137, seed=5, dropout_fraction=0.02)


@pytest.mark.parametrize(("lag_s", "seed"), [(0.010, 2), (0.137, 3), (0.300, 4), (-0.080, 6)])
def test_recovers_known_lag(lag_s: float, seed: int) -> None:
    rec = _record(lag_s, seed=seed)
    res = temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - lag_s) < LAG_TOL_S
    assert 0.0 < res.sd_s < 0.002
    assert res.polarity == 1  # image row grows with depth = with the probe's height
    # residual: tracker noise 0.1 mm (0.06 mm on the principal axis after
    # normalisation) plus line noise of ~0.05 px * 0.6 mm/px
    assert 0.02 < res.residual_rms_mm < 0.3
    assert res.reversals >= 3


def test_sign_convention_matches_pose_interpolation(recording: LineRecording) -> None:
    """Poses interpolated at image time + estimated lag give the true heights."""
    res = temporal_calibration(recording.video, recording.tracker, n_bootstrap=N_BOOT)
    poses, valid = frame_transforms(recording.tracker, "ProbeToReference")
    t_img = recording.video.timestamps_s
    for lag, expect_small in ((res.tracker_lag_s, True), (-res.tracker_lag_s, False)):
        at_img, ok = interpolate_poses(
            recording.tracker.timestamps_s, poses, valid, t_img, lag_s=lag
        )
        err = at_img[ok, 2, 3] - recording.height_mm[ok]
        rms = float(np.sqrt(np.mean(err**2)))
        # heights move at up to ~40 mm/s: a 0.27 s sign error costs several mm
        assert (rms < 0.3) if expect_small else (rms > 2.0)


def test_polarity_follows_the_image(recording: LineRecording) -> None:
    flipped = dataclasses.replace(recording.video, images=recording.video.images[:, ::-1, :].copy())
    res = temporal_calibration(flipped, recording.tracker, n_bootstrap=N_BOOT)
    assert res.polarity == -1
    assert abs(res.tracker_lag_s - recording.tracker_lag_s) < LAG_TOL_S


def test_metrics_share_the_minimiser(recording: LineRecording) -> None:
    ssd = temporal_calibration(recording.video, recording.tracker, n_bootstrap=N_BOOT)
    cor = temporal_calibration(
        recording.video, recording.tracker, metric="correlation", n_bootstrap=N_BOOT
    )
    assert cor.metric == "correlation"
    assert cor.tracker_lag_s == pytest.approx(ssd.tracker_lag_s, abs=1e-6)
    # mean SSD of z-scores = 2 (1 - r): the curves differ by the factor 2 only
    np.testing.assert_allclose(ssd.cost, 2.0 * cor.cost, equal_nan=True)


def test_combined_capture(recording: LineRecording) -> None:
    res = temporal_calibration(recording.combined(), n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - recording.tracker_lag_s) < LAG_TOL_S


def test_short_tracker_stream_is_cropped_not_clamped() -> None:
    """A tracker stream covering only part of the video: the overlap is cropped."""
    rec = _record(0.2, seed=8)
    trk = rec.tracker
    keep = (trk.timestamps_s > 3.0) & (trk.timestamps_s < 9.0)
    short = dataclasses.replace(
        trk,
        timestamps_s=trk.timestamps_s[keep],
        image_valid=trk.image_valid[keep],
        transforms={k: v[keep] for k, v in trk.transforms.items()},
        transform_valid={k: v[keep] for k, v in trk.transform_valid.items()},
    )
    res = temporal_calibration(rec.video, short, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - 0.2) < LAG_TOL_S
    assert res.n_samples < 0.55 * rec.video.n_frames  # only the covered part is compared


def test_static_bright_band_roi_or_median_background() -> None:
    """A static band brighter than the line (ring-down, a fixed reverberation)."""
    rec = _record(0.05, seed=9)
    images = rec.video.images.copy()
    images[:, 2:5, :] = 255  # near the transducer, where ring-down is
    video = dataclasses.replace(rec.video, images=images)
    with pytest.raises(DegenerateDataError, match=r"moves .* px"):  # PLUS's raw signal
        temporal_calibration(video, rec.tracker, background="none", n_bootstrap=N_BOOT)
    res = temporal_calibration(video, rec.tracker, roi_px=(0, 8, 95, 79), background="none",
                               n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - 0.05) < LAG_TOL_S
    # without an ROI, the default removes each pixel's median over time first
    res = temporal_calibration(video, rec.tracker, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - 0.05) < LAG_TOL_S


def test_line_fit_ignores_outlying_scanlines(rng: np.random.Generator) -> None:
    u = np.linspace(0, 95, 40)
    v = 30.0 + 0.1 * u + rng.normal(0.0, 0.2, 40)
    v[[3, 17, 30]] = [5.0, 70.0, 1.0]  # three scanlines caught by speckle
    pts = np.stack([u, v], axis=1)[None]
    a, b, n_in = fit_lines_robust(pts)
    assert a[0] == pytest.approx(30.0, abs=0.3)
    assert b[0] == pytest.approx(0.1, abs=0.01)
    assert n_in[0] == 37


def test_count_reversals() -> None:
    t = np.linspace(0.0, 10.0, 1000)
    # extremes at 0.5, 1.5, ..., 9.5 s
    assert count_reversals(np.sin(2 * np.pi * 0.5 * t), hysteresis=0.2) == 10
    assert count_reversals(t, hysteresis=0.1) == 0
    wiggle = t + 0.01 * np.sin(50 * t)  # noise below the hysteresis is not a reversal
    assert count_reversals(wiggle, hysteresis=0.1) == 0


# ----------------------------------------------------------------------------- refusals


def test_refuses_small_tracker_swing() -> None:
    rec = _record(0.1, amplitude_mm=3.0)
    with pytest.raises(DegenerateDataError, match=r"moves \d+\.\d mm .* at least 8 mm"):
        temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)


def test_refuses_small_video_swing(recording: LineRecording) -> None:
    res_v = video_line_signal(recording.video.images, recording.video.timestamps_s)
    squeezed = dataclasses.replace(res_v, values_px=0.5 * res_v.values_px)
    poses, valid = frame_transforms(recording.tracker, "ProbeToReference")
    trk = tracker_position_signal(recording.tracker.timestamps_s, poses, valid)
    with pytest.raises(DegenerateDataError, match=r"at least 30 px"):
        estimate_lag(squeezed, trk, n_bootstrap=N_BOOT)


def test_refuses_motion_without_reversals() -> None:
    rec = _record(0.1, motion="drift", amplitude_mm=12.0)
    with pytest.raises(DegenerateDataError, match=r"reverses 0 time\(s\).*at least 3"):
        temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)


def test_refuses_periodic_motion() -> None:
    rec = _record(0.1, motion="periodic", period_s=0.8)
    with pytest.raises(DegenerateDataError, match="ambiguous: the cost has a second minimum"):
        temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)


def test_refuses_streams_without_overlap(recording: LineRecording) -> None:
    late = dataclasses.replace(
        recording.tracker, timestamps_s=recording.tracker.timestamps_s + 100.0
    )
    with pytest.raises(DegenerateDataError, match="do not overlap in time"):
        temporal_calibration(recording.video, late, n_bootstrap=N_BOOT)


def test_refuses_too_few_valid_poses() -> None:
    rec = _record(0.1, dropout_fraction=0.995, seed=3)
    with pytest.raises(DegenerateDataError, match="valid poses of 700"):
        temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)


def test_refuses_video_without_line(recording: LineRecording) -> None:
    blank = dataclasses.replace(
        recording.video, images=np.full_like(recording.video.images, 30)
    )
    with pytest.raises(DegenerateDataError, match="a line was found in 0 of 180 frames"):
        temporal_calibration(blank, recording.tracker, n_bootstrap=N_BOOT)


def test_refuses_non_monotonic_timestamps(recording: LineRecording) -> None:
    ts = recording.video.timestamps_s.copy()
    ts[50] = ts[48]
    bad = dataclasses.replace(recording.video, timestamps_s=ts)
    with pytest.raises(TimestampError, match="not increasing at frame 50"):
        temporal_calibration(bad, recording.tracker, n_bootstrap=N_BOOT)


def test_refuses_lag_beyond_the_range() -> None:
    rec = _record(0.45, seed=4)
    with pytest.raises(DegenerateDataError, match="edge of the search range"):
        temporal_calibration(rec.video, rec.tracker, max_lag_s=0.3, n_bootstrap=N_BOOT)


def test_real_nwire_sweep_is_refused_with_the_reason(real_capture_path: Path) -> None:
    """The real fCal 2.0 capture is a single sweep: one reversal cannot fix a lag."""
    from uscal.trackers.io import read_sequence

    seq = read_sequence(real_capture_path)
    poses, valid = frame_transforms(seq, "ProbeToReference")
    trk = tracker_position_signal(seq.timestamps_s, poses, valid)
    assert trk.axis[2] == pytest.approx(0.989, abs=0.01)  # mostly along Reference z
    with pytest.raises(DegenerateDataError, match=r"reverses 1 time\(s\)"):
        temporal_calibration(seq)


# ----------------------------------------------------------------------------- I/O and CLI


def test_to_dict_schema(recording: LineRecording) -> None:
    res = temporal_calibration(recording.video, recording.tracker, n_bootstrap=N_BOOT)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["schema"] == SCHEMA
    assert set(d) >= {"tracker_lag_s", "sd_s", "residual_rms_mm", "metric", "polarity", "search"}
    assert d["search"]["min_s"] == -0.5 and d["search"]["max_s"] == 0.5
    assert lag_from_dict(d) == pytest.approx(res.tracker_lag_s)
    with pytest.raises(InputError, match="schema must be"):
        lag_from_dict({"schema": "uscal.nwire/1", "tracker_lag_s": 0.1})


def test_report_figures(recording: LineRecording, tmp_path: Path) -> None:
    res = temporal_calibration(recording.video, recording.tracker, n_bootstrap=N_BOOT)
    files = write_temporal_report(res, tmp_path / "report")
    assert [f.name for f in files] == ["temporal_cost.png", "temporal_signals.png"]
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == [f.name for f in files]
    for f in files:
        assert_figure(f)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, recording: LineRecording) -> Path:
    d = tmp_path_factory.mktemp("temporal")
    write_sequence(recording.video, d / "video.igs.mha")
    write_sequence(recording.tracker, d / "tracker.igs.mha")
    return d


def test_cli_writes_lag_json(
    files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lag.json"
    code = main([
        "temporal", str(files / "video.igs.mha"), str(files / "tracker.igs.mha"),
        "--bootstrap", "30", "-o", str(out), "--report", str(tmp_path / "rep"),
    ])
    assert code == 0
    d = json.loads(out.read_text())
    assert d["schema"] == "uscal.lag/1"
    assert abs(d["tracker_lag_s"] - 0.137) < LAG_TOL_S
    # the figures printed are the JSON's, at the precision printed
    shown = re.search(
        r"tracker lag (\S+) ms \(sd (\S+) ms\), polarity ([-+]\d), (\w+), r = (\S+), "
        r"residual (\S+) mm RMS over (\d+) frames", capsys.readouterr().out
    )
    assert shown is not None
    assert float(shown[1]) == pytest.approx(1e3 * d["tracker_lag_s"], abs=0.005)
    assert float(shown[2]) == pytest.approx(1e3 * d["sd_s"], abs=0.005)
    assert int(shown[3]) == d["polarity"] and shown[4] == d["metric"]
    assert float(shown[5]) == pytest.approx(d["correlation"], abs=5e-5)
    assert float(shown[6]) == pytest.approx(d["residual_rms_mm"], abs=5e-4)
    assert int(shown[7]) == d["samples"]
    report = tmp_path / "rep"
    assert sorted(p.name for p in report.iterdir()) == ["temporal_cost.png",
                                                       "temporal_signals.png"]
    for figure in report.iterdir():
        assert_figure(figure)


def test_cli_error_leaves_no_output(
    files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lag.json"
    code = main([
        "temporal", str(files / "video.igs.mha"), str(files / "tracker.igs.mha"),
        "--probe-transform", "StylusToReference", "-o", str(out),
    ])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("uscal: error: ") and err.count("\n") == 1
    assert "Stylus" in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_cli_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lag.json"
    assert main(["temporal", str(tmp_path / "nope.igs.mha"), "-o", str(out)]) == 2
    assert "nope.igs.mha" in capsys.readouterr().err
    assert not out.exists()


def test_cli_nwire_signal_needs_config(
    files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lag.json"
    argv = ["temporal", str(files / "video.igs.mha"), "--signal", "nwire", "-o", str(out)]
    assert main(argv) == 2
    assert "needs --config" in capsys.readouterr().err


def test_cli_tracker_table_must_be_converted(
    files: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    table = tmp_path / "tracker.csv"
    table.write_text("timestamp,x,y,z\n0.0,1,2,3\n")
    out = tmp_path / "lag.json"
    assert main(["temporal", str(files / "video.igs.mha"), str(table), "-o", str(out)]) == 2
    assert "uscal convert" in capsys.readouterr().err
    assert not out.exists()


def test_nwire_dots_signal_recovers_the_lag(recording: LineRecording) -> None:
    """Dots that move with the probe's height (as when it moves up and down over the wires)."""
    from uscal.calib.temporal.signals import video_points_signal

    offsets = np.array([[u, dv] for u in (20.0, 48.0, 76.0) for dv in (-6.0, 0.0, 6.0)])
    pts = offsets[None, :, :] + np.stack(
        [np.zeros_like(recording.line_v_px), recording.line_v_px], axis=1
    )[:, None, :]
    pts = pts + np.random.default_rng(4).normal(0.0, 0.2, pts.shape)
    pts[::17, 3] = np.nan  # a lost dot: that frame is left out, not averaged without it
    sig = video_points_signal(pts, recording.video.timestamps_s)
    assert sig.kind == "nwire" and len(sig.values_px) == recording.video.n_frames - 11
    poses, valid = frame_transforms(recording.tracker, "ProbeToReference")
    trk = tracker_position_signal(recording.tracker.timestamps_s, poses, valid)
    res = estimate_lag(sig, trk, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - recording.tracker_lag_s) < LAG_TOL_S


def test_refuses_signals_that_do_not_match() -> None:
    """An N-wire sweep along the wires barely moves the mean dot position."""
    from uscal.calib.temporal.signals import video_points_signal
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.nwire import simulate_nwire_geometry
    from uscal.trackers.se3 import invert

    sim = simulate_nwire_geometry(builtin_phantom("fcal-2.0").definition, n_frames=200, seed=3,
                                  tracker_lag_s=0.1, tracker_noise_mm=0.1)
    sig = video_points_signal(sim.points_px, sim.timestamps_s)
    p2r = invert(sim.reference_to_tracker_measured) @ sim.probe_to_tracker
    trk = tracker_position_signal(sim.timestamps_s, p2r, np.ones(sim.n_frames, dtype=bool))
    with pytest.raises(DegenerateDataError, match=r"does not follow the probe's motion"):
        estimate_lag(sig, trk, n_bootstrap=N_BOOT)


def test_tracker_without_reference_tool_uses_the_tracker_frame(
    recording: LineRecording, caplog: pytest.LogCaptureFixture
) -> None:
    trk = recording.tracker
    probe_only = dataclasses.replace(
        trk,
        transforms={"ProbeToTracker": trk.transforms["ProbeToTracker"]},
        transform_valid={"ProbeToTracker": trk.transform_valid["ProbeToTracker"]},
    )
    res = temporal_calibration(recording.video, probe_only, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - recording.tracker_lag_s) < LAG_TOL_S
    assert "using ProbeToTracker" in caplog.text


def test_fast_irregular_motion_is_not_ambiguous() -> None:
    """Up and down every 0.8 s, but irregular: false minima exist, yet none can win."""
    rec = _record(0.1, seed=2, period_s=0.8)
    res = temporal_calibration(rec.video, rec.tracker, n_bootstrap=N_BOOT)
    assert abs(res.tracker_lag_s - 0.1) < LAG_TOL_S


def test_cli_on_a_tracker_with_real_rotation_defects(
    recording: LineRecording, files: Path, tmp_path: Path
) -> None:
    # real trackers write rotations orthonormal only to ~5e-4 (determinants 1.0001-1.0005):
    # the recording must be read whole and give the same lag as the exact one
    from uscal.simulate.nwire import with_rotation_defects

    rng = np.random.default_rng(11)
    rounded = dataclasses.replace(
        recording.tracker,
        transforms={
            name: with_rotation_defects(stack, 5e-4, rng)
            for name, stack in recording.tracker.transforms.items()
        },
    )
    write_sequence(rounded, tmp_path / "tracker.igs.mha")
    out = tmp_path / "lag.json"
    video = str(files / "video.igs.mha")
    exact_out = tmp_path / "e.json"
    runs = ((tmp_path / "tracker.igs.mha", out), (files / "tracker.igs.mha", exact_out))
    for tracker, result in runs:
        assert main(["temporal", video, str(tracker), "--bootstrap", "20", "-o", str(result)]) == 0
    lag = json.loads(out.read_text())["tracker_lag_s"]
    exact = json.loads(exact_out.read_text())["tracker_lag_s"]
    assert abs(lag - 0.137) < LAG_TOL_S
    # the projection removes the defects; what is left moves the lag by far less than its sd
    assert abs(lag - exact) < 2e-4


def test_nwire_video_signal_is_the_same_for_any_number_of_workers(
    real_capture_path: Path, fcal20_config_path: Path
) -> None:
    from uscal.calib.nwire.config import read_calibration_config
    from uscal.calib.temporal.lag import LagOptions, _video_signal
    from uscal.trackers.io import read_sequence

    config = read_calibration_config(fcal20_config_path)
    video = read_sequence(real_capture_path).select_frames(slice(0, 60))
    phantom, segmentation = config.phantom, config.segmentation
    signals = [
        _video_signal(video, LagOptions(signal="nwire", n_jobs=jobs), phantom, segmentation)
        for jobs in (1, 2)
    ]
    assert signals[0].values_px.tobytes() == signals[1].values_px.tobytes()
    assert np.isfinite(signals[0].values_px).sum() >= 50  # the dots were found
