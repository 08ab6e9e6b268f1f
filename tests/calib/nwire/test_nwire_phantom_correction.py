"""``refine_phantom="auto"``: the PhantomToReference correction kept only when it predicts.

Seeded simulations with known truth: with the exact PhantomToReference the correction
can only fit noise, so its held-out figures are not lower by the decision margin and the
uncorrected fit is kept; with the PhantomToReference off by the shared config's stated
error (0.66 mm) the uncorrected fit carries it into ImageToProbe and the correction
predicts held-out blocks far better (by 15-50 % on simulations; benchmarks/bench_estimators.py).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from calib_helpers import sequence_of

from uscal._errors import DegenerateDataError, InputError
from uscal.calib.nwire.calibrate import (
    DECISION_MARGIN,
    MAX_CORRECTION_RATIO,
    MIN_DECISION_FRAMES,
    calibrate_nwire,
)
from uscal.calib.nwire.metrics import mapped_point_errors
from uscal.calib.nwire.options import NWireOptions
from uscal.cli import main
from uscal.simulate.nwire import perturbed_phantom_to_reference, simulate_nwire_geometry
from uscal.trackers.io import write_sequence

STATED_ERROR_MM = 0.66
"""The shared config's PhantomToReference Error (0.660751 mm)."""


@pytest.fixture(scope="module")
def sim(fcal20_definition):
    # 0.15 mm marker noise per tool, 100 frames: the middle of the benchmark's range
    return simulate_nwire_geometry(
        fcal20_definition, n_frames=100, seed=41, tracker_noise_mm=0.15,
        image_size_px=(820, 616), spacing_mm_per_px=(0.08, 0.075),
    )


def _points(sim) -> np.ndarray:
    """The dots with 0.5 px (0.04 mm) localisation noise, about uscal's detection on renders."""
    return sim.points_px + np.random.default_rng(5).normal(0.0, 0.5, sim.points_px.shape)


def _truth_mm(result, sim) -> float:
    return mapped_point_errors(result.image_to_probe, sim.image_to_probe,
                               sim.image_size_px)["mean_mm"]


def test_auto_keeps_the_uncorrected_fit_when_the_phantom_is_exact(sim, fcal20_definition):
    seq, pts = sequence_of(sim), _points(sim)
    auto = calibrate_nwire(
        seq,
        fcal20_definition,
        sim.phantom_to_reference,
        fiducials=pts,
        options=NWireOptions(refine_phantom="auto"),
    )
    off = calibrate_nwire(
        seq,
        fcal20_definition,
        sim.phantom_to_reference,
        fiducials=pts,
        options=NWireOptions(refine_phantom="off"),
    )
    d = auto.refinement["phantom_correction"]
    assert d["mode"] == "auto" and d["kept"] == "uncorrected", d["reason"]
    # the kept fit is the uncorrected one, bit for bit
    np.testing.assert_array_equal(auto.image_to_probe, off.image_to_probe)
    np.testing.assert_array_equal(auto.phantom_to_reference, sim.phantom_to_reference)
    on, plain = d["candidates"]["corrected"], d["candidates"]["uncorrected"]
    gain = 1.0 - on["pre3d_mean_mm"] / plain["pre3d_mean_mm"]
    assert gain <= DECISION_MARGIN or 1.0 - (
        on["reprojection2d_rms_mm"] / plain["reprojection2d_rms_mm"]) <= DECISION_MARGIN
    # and it is the accurate one: the correction trades with ImageToProbe
    always = calibrate_nwire(
        seq,
        fcal20_definition,
        sim.phantom_to_reference,
        fiducials=pts,
        options=NWireOptions(refine_phantom="on"),
    )
    assert _truth_mm(auto, sim) < 0.06 < _truth_mm(always, sim)


def test_auto_keeps_the_correction_when_the_phantom_is_off(sim, fcal20_definition):
    wrong = perturbed_phantom_to_reference(sim, error_mm=STATED_ERROR_MM, seed=3)
    seq, pts = sequence_of(sim), _points(sim)
    auto = calibrate_nwire(
        seq,
        fcal20_definition,
        wrong,
        fiducials=pts,
        options=NWireOptions(refine_phantom="auto", phantom_to_reference_error_mm=STATED_ERROR_MM),
    )
    off = calibrate_nwire(
        seq,
        fcal20_definition,
        wrong,
        fiducials=pts,
        options=NWireOptions(refine_phantom="off"),
    )
    d = auto.refinement["phantom_correction"]
    assert d["kept"] == "corrected", d["reason"]
    on, plain = d["candidates"]["corrected"], d["candidates"]["uncorrected"]
    for figure in ("reprojection2d_rms_mm", "pre3d_mean_mm"):
        assert on[figure] < (1.0 - DECISION_MARGIN) * plain[figure]
    # the uncorrected fit carries the 0.66 mm registration error (benchmark: 0.56-0.70 mm),
    # the corrected one removes most of it (0.08-0.41 mm)
    assert _truth_mm(off, sim) > 0.4
    assert _truth_mm(auto, sim) < 0.6 * _truth_mm(off, sim)
    assert not np.allclose(auto.phantom_to_reference, wrong)
    # the JSON records the decision with both candidates' held-out figures
    block = json.loads(json.dumps(auto.to_dict()))["refinement"]["phantom_correction"]
    assert block["kept"] == "corrected" and block["blocks"] == 5
    assert set(block["candidates"]) == {"uncorrected", "corrected"}
    assert len(block["candidates"]["corrected"]["per_block_pre3d_mean_mm"]) == 5
    # the correction it found is of the size of the simulated error, within the 3x bound
    size = block["candidates"]["corrected"]["correction_rms_mm"]
    assert 0.3 < size < MAX_CORRECTION_RATIO * STATED_ERROR_MM
    assert block["stated_error_mm"] == STATED_ERROR_MM
    # stated 10x smaller, the same correction is not a registration error the config could have
    strict = calibrate_nwire(
        seq,
        fcal20_definition,
        wrong,
        fiducials=pts,
        options=NWireOptions(
            refine_phantom="auto",
            phantom_to_reference_error_mm=size / (MAX_CORRECTION_RATIO + 1),
        ),
    )
    d = strict.refinement["phantom_correction"]
    assert d["kept"] == "uncorrected" and "trades with ImageToProbe" in d["reason"]
    np.testing.assert_array_equal(strict.image_to_probe, off.image_to_probe)


def test_auto_on_the_real_capture_refuses_an_implausible_correction(plus_dir):
    # held out, the correction lowers both figures (0.497 -> 0.398 mm 2D, 0.600 -> 0.451 mm
    # PRE3D), but only by moving PhantomToReference ~7 mm against 0.66 mm stated, and
    # ImageToProbe with it (docs/nwire.md): auto keeps the uncorrected fit, and says why
    from uscal.calib.nwire.config import read_calibration_config
    from uscal.trackers.io import read_sequence

    config = read_calibration_config(plus_dir / "PlusDeviceSet_fCal_Sim_SpatialCalibration_2.0.xml")
    sequence = read_sequence(plus_dir / "fCal_Test_Calibration_3NWires_fCal2.0.igs.mha")
    res = calibrate_nwire(
        sequence,
        config.phantom,
        config.phantom_to_reference,
        options=NWireOptions(
            segmentation=config.segmentation,
            refine_phantom="auto",
            phantom_to_reference_error_mm=config.phantom_to_reference_error_mm,
        ),
    )
    d = res.refinement["phantom_correction"]
    assert d["kept"] == "uncorrected" and "trades with ImageToProbe" in d["reason"]
    on, off = d["candidates"]["corrected"], d["candidates"]["uncorrected"]
    assert on["correction_rms_mm"] > MAX_CORRECTION_RATIO * config.phantom_to_reference_error_mm
    for figure in ("reprojection2d_rms_mm", "pre3d_mean_mm"):  # what the held-out test alone sees
        assert on[figure] < (1.0 - DECISION_MARGIN) * off[figure]
    np.testing.assert_array_equal(res.phantom_to_reference, config.phantom_to_reference)


def test_nested_cross_validation_decides_in_each_fold(sim, fcal20_definition):
    wrong = perturbed_phantom_to_reference(sim, error_mm=STATED_ERROR_MM, seed=3)
    res = calibrate_nwire(
        sequence_of(sim),
        fcal20_definition,
        wrong,
        fiducials=_points(sim),
        options=NWireOptions(refine_phantom="auto", cross_validate=3),
    )
    cv = res.cross_validation
    assert cv["nested"] is True
    assert [b["phantom_correction"] for b in cv["per_block"]] == ["corrected"] * 3
    plain = calibrate_nwire(
        sequence_of(sim),
        fcal20_definition,
        wrong,
        fiducials=_points(sim),
        options=NWireOptions(refine_phantom="on", cross_validate=3),
    )
    assert "nested" not in plain.cross_validation


def test_auto_keeps_the_uncorrected_fit_when_the_correction_is_not_determined(
    fcal20_definition,
):
    # translation only: the PhantomToReference correction trades with ImageToProbe
    still = simulate_nwire_geometry(fcal20_definition, n_frames=MIN_DECISION_FRAMES + 10, seed=2,
                                    max_tilt_deg=0, max_yaw_deg=0, max_roll_deg=0,
                                    tracker_noise_mm=0.0)
    args = (sequence_of(still), fcal20_definition, still.phantom_to_reference)
    pts = still.points_px + np.random.default_rng(1).normal(0.0, 0.3, still.points_px.shape)
    with pytest.raises(DegenerateDataError, match="ill-conditioned"):
        calibrate_nwire(*args, fiducials=pts, options=NWireOptions(refine_phantom="on"))
    auto = calibrate_nwire(*args, fiducials=pts, options=NWireOptions(refine_phantom="auto"))
    d = auto.refinement["phantom_correction"]
    assert d["kept"] == "uncorrected"
    assert "not determined" in d["reason"] and "ill-conditioned" in d["reason"]
    assert "ill-conditioned" in d["candidates"]["corrected"]["refused"]
    first = np.arange(len(pts))[:, None, None] < MIN_DECISION_FRAMES - 1
    few = calibrate_nwire(
        *args,
        fiducials=np.where(first, pts, np.nan),
        options=NWireOptions(refine_phantom="auto"),
    )
    assert "too few to cross-validate" in few.refinement["phantom_correction"]["reason"]


def test_modes_and_other_methods(sim, fcal20_definition):
    args = (sequence_of(sim), fcal20_definition, sim.phantom_to_reference)
    with pytest.raises(InputError, match="refine_phantom must be one of auto, on, off"):
        calibrate_nwire(
            *args,
            fiducials=sim.points_px,
            options=NWireOptions(refine_phantom="maybe"),
        )
    linear = calibrate_nwire(
        *args,
        fiducials=sim.points_px,
        options=NWireOptions(method="linear", refine_phantom="auto"),
    )
    assert linear.refinement is None and linear.to_dict()["refinement"] is None
    with pytest.raises(InputError, match="need the nonlinear method"):
        calibrate_nwire(
            *args,
            fiducials=sim.points_px,
            options=NWireOptions(method="linear", refine_phantom="on"),
        )
    with pytest.raises(InputError, match="phantom_to_reference_error_mm must be > 0"):
        calibrate_nwire(
            *args,
            fiducials=sim.points_px,
            options=NWireOptions(phantom_to_reference_error_mm=-1.0),
        )
    legacy = calibrate_nwire(
        *args,
        fiducials=sim.points_px,
        options=NWireOptions(refine_phantom=True),
    )
    assert legacy.refinement["phantom_correction"]["mode"] == "on"


def test_cli_prints_the_decision(fcal20_definition, fcal20_config_path, tmp_path, capsys):
    from test_nwire_cli import render_dots

    from uscal.calib.nwire.config import read_calibration_config

    # rendered dots, uscal's detection, the config's PhantomToReference exact
    sim = simulate_nwire_geometry(
        fcal20_definition, n_frames=60, seed=43, tracker_noise_mm=0.15,
        image_size_px=(820, 616), spacing_mm_per_px=(0.08, 0.075),
        phantom_to_reference=read_calibration_config(fcal20_config_path).phantom_to_reference,
    )
    capture = tmp_path / "sim.igs.mha"
    write_sequence(sequence_of(sim, images=render_dots(sim.points_px, sim.image_size_px)),
                   capture)
    out = tmp_path / "r.json"
    base = ["nwire", str(capture), "--config", str(fcal20_config_path), "-o", str(out)]
    assert main([*base, "--phantom-correction", "auto"]) == 0
    text = capsys.readouterr().out
    lines = [x for x in text.splitlines() if x.startswith("phantom correction auto: kept the ")]
    assert len(lines) == 1 and "held-out 2D" in lines[0], text
    d = json.loads(out.read_text())["refinement"]["phantom_correction"]
    assert d["mode"] == "auto" and d["kept"] == "uncorrected" and "uncorrected" in lines[0]
    assert main([*base, "--refine-phantom", "--phantom-correction", "off"]) == 2
    assert "--refine-phantom means --phantom-correction on" in capsys.readouterr().err
