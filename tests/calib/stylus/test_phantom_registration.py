"""Phantom registration: the stylus tip kept by leave-one-landmark-out error; JSON; CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.stylus.landmarks import DetectionParameters
from uscal.calib.stylus.phantom_registration import RegistrationOptions, register_phantom
from uscal.calib.validation import phantom_to_reference_error as volume_error
from uscal.cli import main
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.stylus import DivotWander, simulate_landmark_recording
from uscal.trackers.io import read_sequence, write_sequence


@pytest.fixture(scope="module")
def fcal20():
    return builtin_phantom("fcal-2.0").definition


def _session(phantom, seed: int, **kwargs):
    """A simulated session as in benchmarks/bench_landmark_placement.py (4 s, 40 degrees)."""
    options = {"lean_deg": 30.0, "wander": DivotWander(0.2), "position_noise_mm": 0.1}
    options.update(kwargs)
    return simulate_landmark_recording(phantom, seed=seed, swing_deg=40.0, dwell_s=4.0, **options)


def _off(rec, offset_mm: float, seed: int) -> np.ndarray:
    direction = np.random.default_rng(10_000 + seed).normal(size=3)
    return rec.tip_mm + offset_mm * direction / np.linalg.norm(direction)


def _register(rec, phantom, tip, **options):
    n = rec.sequence.n_frames
    return register_phantom(
        rec.stylus_to_reference,
        np.ones(n, bool),
        rec.sequence.timestamps_s,
        phantom,
        tip_mm=tip,
        options=RegistrationOptions(**options),
    )


def _errors(res, rec, phantom) -> dict[str, float]:
    truth = rec.phantom_to_reference
    return {
        c.source: volume_error(phantom, c.registration.phantom_to_reference, truth)[0]
        for c in res.candidates
    }


# ------------------------------------------------------------------ the choice of tip


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize(
    "wander",
    [DivotWander(0.2), DivotWander(0.3, tilt_coupling=0.7)],
    ids=["random", "tilt-coupled"],
)
def test_correct_given_tip_is_kept(fcal20, seed, wander):
    rec = _session(fcal20, seed, wander=wander, position_noise_mm=0.2)
    res = _register(rec, fcal20, rec.tip_mm)
    assert res.tip_source == "given"
    np.testing.assert_array_equal(res.tip_mm, rec.tip_mm)
    assert [c.source for c in res.candidates] == ["given", "refined"]
    assert res.decision.loo_improvement < 0.2  # the margin the refined tip must clear
    assert res.decision.reason.startswith("kept the given tip: LOO ")
    # over the 96 sessions with a correct given tip of bench_landmark_placement.py (table 2)
    # the refined tip lowered the LOO RMS by at most 8 %
    assert res.decision.loo_improvement < 0.1


def test_a_slide_that_fits_the_swings_better_is_rejected(fcal20):
    # the tip slides with the tilt: the touches' own tip explains the swings better
    # (in-sample) and predicts left-out landmarks worse; it must not be kept
    rec = _session(fcal20, 6, wander=DivotWander(0.3, tilt_coupling=1.0), position_noise_mm=0.1)
    res = _register(rec, fcal20, rec.tip_mm)
    given, refined = res.candidates
    assert (given.source, refined.source) == ("given", "refined")
    assert refined.points.spread_rms_mm.mean() < given.points.spread_rms_mm.mean()
    assert refined.loo_summary_mm()["rms"] > given.loo_summary_mm()["rms"]
    assert res.tip_source == "given"
    err = _errors(res, rec, fcal20)
    assert err["refined"] > err["given"]  # the truth agrees with the held-out figure


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_given_tip_1mm_off_is_replaced(fcal20, seed):
    rec = _session(fcal20, seed)
    res = _register(rec, fcal20, _off(rec, 1.0, seed))
    assert res.tip_source == "refined"
    assert res.decision.loo_improvement >= 0.2
    assert res.decision.reason.startswith("kept the refined tip: LOO ")
    assert 0.7 < res.decision.tip_change_mm < 1.3
    err = _errors(res, rec, fcal20)
    kept = volume_error(fcal20, res.phantom_to_reference, rec.phantom_to_reference)[0]
    assert kept == err["refined"] and err["given"] > 0.8
    # the benchmark's 12 sessions of this kind: at most 0.34 mm, 9 of 12 within 0.3 mm
    assert kept < 0.4
    assert np.linalg.norm(res.tip_mm - rec.tip_mm) < 0.25


def test_held_alike_the_landmarks_cannot_tell_the_tips_apart(fcal20):
    # the stylus swings about the same axis at every divot: a tip error shifts every
    # touched point alike, which no landmark sees; the given tip stays, with a warning
    rec = _session(fcal20, 1, lean_deg=0.0, position_noise_mm=0.2)
    res = _register(rec, fcal20, _off(rec, 1.0, 1))
    assert res.tip_source == "given"
    assert res.decision.shape_change_mm < 0.1 < 0.5 < res.decision.tip_change_mm
    assert any("held alike at every divot" in w for w in res.warnings)
    assert _errors(res, rec, fcal20)["given"] > 0.8  # what the warning is about


def test_refinement_turned_off_keeps_the_given_tip(fcal20):
    rec = _session(fcal20, 0)
    res = _register(rec, fcal20, _off(rec, 1.0, 0), refine_tip=False)
    assert res.tip_source == "given"
    assert res.decision.loo_improvement >= 0.2  # the refined tip would have won
    assert "refinement turned off" in res.decision.reason


def test_without_a_given_tip_the_touches_tip_is_estimated(fcal20):
    rec = _session(fcal20, 2)
    n = rec.sequence.n_frames
    res = register_phantom(rec.stylus_to_reference, np.ones(n, bool), rec.sequence.timestamps_s,
                           fcal20)  # fmt: skip
    assert res.tip_source == "estimated" and len(res.candidates) == 1
    assert res.decision.reason.startswith("estimated the tip from the touches' swings")
    assert np.isfinite(res.candidates[0].loo_errors_mm).sum() == 8
    assert volume_error(fcal20, res.phantom_to_reference, rec.phantom_to_reference)[0] < 0.4


# -------------------------------------------------------------------- rotation defects


def test_tracker_rotation_defects_change_nothing(fcal20, tmp_path):
    # real trackers write rotations orthonormal only to ~5e-4: the reader projects each
    # tool's matrices to the nearest rotation, and the registration is that of exact ones
    from uscal.calib.stylus.io import stylus_poses

    clean = _session(fcal20, 3)
    rough = _session(fcal20, 3, rotation_defect=5e-4)
    ref = rough.sequence.transforms["ReferenceToTracker"][:, :3, :3]
    gram = np.einsum("nji,njk->nik", ref, ref) - np.eye(3)
    assert np.abs(gram).max() > 2e-4  # the matrices really are off
    write_sequence(rough.sequence, tmp_path / "rough.igs.mha")
    sequence = read_sequence(tmp_path / "rough.igs.mha")
    poses, valid = stylus_poses(sequence)
    assert valid.all()
    b = register_phantom(poses, valid, sequence.timestamps_s, fcal20, tip_mm=rough.tip_mm)
    a = _register(clean, fcal20, clean.tip_mm)
    # R (I + E) with E symmetric has the polar factor R: exact up to rounding
    np.testing.assert_allclose(b.phantom_to_reference, a.phantom_to_reference, atol=1e-6)
    # composed before projecting (inv(ReferenceToTracker) @ StylusToTracker of the raw
    # matrices) the defects mix to first order; the workflow projects the composite
    c = _register(rough, fcal20, rough.tip_mm)
    assert c.n_valid == c.n_frames
    np.testing.assert_allclose(c.phantom_to_reference, a.phantom_to_reference, atol=0.01)


# ------------------------------------------------------------------------- the result


def test_result_json_follows_the_design(fcal20):
    rec = _session(fcal20, 0)
    res = _register(rec, fcal20, _off(rec, 1.0, 0))
    data = json.loads(json.dumps(res.to_dict()))  # plain JSON types only
    assert data["schema"] == "uscal.phantom_registration/1"
    assert {"PhantomToReference", "error_mm", "fre_mm", "landmarks", "touches", "stylus",
            "tre_mm"} <= set(data)  # fmt: skip
    assert data["error_mm"] == data["fre_mm"]["mean"]
    assert set(data["fre_mm"]) == {"mean", "rms", "max"}
    for lm in data["landmarks"]:
        assert {"name", "phantom_mm", "reference_mm", "fre_mm", "loo_error_mm", "used",
                "flagged"} <= set(lm)  # fmt: skip
    for touch in data["touches"]:
        assert {"start_s", "end_s", "frames", "landmark"} <= set(touch)
    stylus = data["stylus"]
    assert stylus["StylusTipToStylus_source"] == "refined"
    assert stylus["tip_mm"] == res.tip_mm.tolist()
    kept, other = stylus["candidates"]
    assert (kept["source"], kept["kept"], other["source"], other["kept"]) == (
        "refined", True, "given", False,
    )  # fmt: skip
    for cand in (kept, other):
        assert set(cand["fre_mm"]) == {"mean", "rms", "max"}
        assert set(cand["loo_error_mm"]) == {"rms", "mean", "max"}
    # fre_mm is the kept tip's, and its LOO is lower than the given one's
    assert data["fre_mm"] == kept["fre_mm"]
    assert kept["loo_error_mm"]["rms"] < 0.8 * other["loo_error_mm"]["rms"]
    assert stylus["decision"]["kept"] == "refined"
    assert data["landmark_placement"] == "robust"
    # each landmark's point is the kept tip's
    points = np.array([lm["reference_mm"] for lm in data["landmarks"]])
    np.testing.assert_allclose(points, res.kept.points.points_mm)


def test_options_are_checked():
    with pytest.raises(InputError, match="placement must be one of pivot, steady, robust"):
        RegistrationOptions(placement="median")
    with pytest.raises(InputError, match="min_loo_improvement must be in"):
        RegistrationOptions(min_loo_improvement=1.0)
    with pytest.raises(InputError, match="steady_window_s must be positive"):
        RegistrationOptions(steady_window_s=0.0)


def test_refusals(fcal20):
    rec = _session(fcal20, 4)
    n = rec.sequence.n_frames
    poses, times = rec.stylus_to_reference, rec.sequence.timestamps_s
    with pytest.raises(DegenerateDataError, match=r"none of the \d+ frames has a valid"):
        register_phantom(poses, np.zeros(n, bool), times, fcal20, tip_mm=rec.tip_mm)
    gross = poses.copy()
    gross[:, :3, :3] *= 1.05  # a 5 % scale is no rounding: every frame invalid
    with pytest.raises(DegenerateDataError, match=r"none of the \d+ frames has a valid"):
        register_phantom(gross, np.ones(n, bool), times, fcal20, tip_mm=rec.tip_mm)
    with pytest.raises(InputError, match="tip_mm must be a finite, non-zero"):
        register_phantom(poses, np.ones(n, bool), times, fcal20, tip_mm=[0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="valid and times_s of"):
        register_phantom(poses, np.ones(3, bool), times, fcal20, tip_mm=rec.tip_mm)
    # no tip given and swings of 5 degrees: the touches cannot give a tip of their own
    still = simulate_landmark_recording(fcal20, swing_deg=5.0, dwell_s=3.0, seed=4)
    m = still.sequence.n_frames
    with pytest.raises(DegenerateDataError, match=r"no stylus calibration given .* give --stylus"):
        register_phantom(still.stylus_to_reference, np.ones(m, bool),
                         still.sequence.timestamps_s, fcal20,
                         options=RegistrationOptions(detection=DetectionParameters(
                             shaft_motion_mm=3.0)))  # fmt: skip


# ------------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def off_tip_files(tmp_path_factory, fcal20):
    """A session with 5e-4 rotation defects in its file and a stylus.json 1 mm off."""
    from uscal.calib.stylus.pivot import stylus_tip_to_stylus

    rec = _session(fcal20, 1, rotation_defect=5e-4)
    folder = tmp_path_factory.mktemp("touches")
    path = folder / "touches.igs.mha"
    write_sequence(rec.sequence, path)
    stylus = folder / "stylus.json"
    stylus.write_text(json.dumps({
        "schema": "uscal.pivot/1",
        "StylusTipToStylus": stylus_tip_to_stylus(_off(rec, 1.0, 1)).tolist(),
        "error_mm": 0.3,
    }))  # fmt: skip
    return rec, path, stylus


def test_cli_prints_the_tip_kept_and_why(off_tip_files, fcal20, tmp_path, capsys):
    rec, path, stylus = off_tip_files
    read = read_sequence(path)
    assert read.transform_valid["StylusToTracker"].all()  # defects projected, not refused
    assert read.rotation_defects["StylusToTracker"].max() > 2e-4
    out = tmp_path / "phantom.json"
    argv = ["register-phantom", str(path), "--phantom", "fcal-2.0",
            "--stylus-calibration", str(stylus), "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("8 touches, 8 landmarks used, FRE ")
    assert lines[1].startswith("stylus tip: kept the refined tip: LOO ")
    assert "mm with the given tip" in lines[1]  # both figures
    data = json.loads(out.read_text())
    assert data["stylus"]["StylusTipToStylus_source"] == "refined"
    assert data["stylus"]["calibration_file"] == str(stylus)
    err, _ = volume_error(fcal20, np.array(data["PhantomToReference"]), rec.phantom_to_reference)
    assert err < 0.4


def test_cli_landmark_placement_and_no_refine(off_tip_files, tmp_path, capsys):
    _, path, stylus = off_tip_files
    out = tmp_path / "phantom.json"
    argv = ["register-phantom", str(path), "--phantom", "fcal-2.0", "--stylus-calibration",
            str(stylus), "-o", str(out), "--landmark-placement", "steady",
            "--no-refine-tip"]  # fmt: skip
    assert main(argv) == 0
    assert "kept the given tip (refinement turned off)" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["landmark_placement"] == "steady"
    assert data["stylus"]["StylusTipToStylus_source"] == "given"
    with pytest.raises(SystemExit) as exc:
        main([*argv[:-3], "--landmark-placement", "median"])
    assert exc.value.code == 2
    assert "invalid choice: 'median'" in capsys.readouterr().err


def test_cli_register_phantom_with_tracker_rotation_defects(fcal20, tmp_path, capsys):
    # the same session written exactly and with 5e-4 rotation defects (as real trackers
    # write them): uscal register-phantom reads every frame and registers the same
    results = []
    for defect in (0.0, 5e-4):
        rec = _session(fcal20, 5, rotation_defect=defect)
        path = tmp_path / f"touches-{defect:g}.igs.mha"
        write_sequence(rec.sequence, path)
        out = tmp_path / f"phantom-{defect:g}.json"
        argv = ["register-phantom", str(path), "--phantom", "fcal-2.0", "-o", str(out)]
        assert main(argv) == 0, capsys.readouterr().err
        results.append(json.loads(out.read_text()))
    exact, rough = results
    assert rough["frames"]["valid"] == rough["frames"]["total"]
    np.testing.assert_allclose(rough["PhantomToReference"], exact["PhantomToReference"], atol=1e-6)
    assert rough["stylus"]["StylusTipToStylus_source"] == "estimated"
