"""Tests of the simulated N-wire captures (uscal.simulate.nwire)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from uscal._errors import InputError
from uscal.calib.nwire.middle_wire import middle_wire_points
from uscal.phantoms.model import PhantomDefinition
from uscal.phantoms.plus_xml import read_phantom_definition
from uscal.simulate.nwire import (
    MARKER_LAYOUT_MM,
    simulate_nwire_capture,
    simulate_nwire_geometry,
)
from uscal.trackers.se3 import invert

SMALL = {"image_size_px": (400, 300), "spacing_mm_per_px": (0.16, 0.15)}
_SMALL_ARGS = ["--image-size", "400", "300", "--spacing", "0.16", "0.15"]


@pytest.fixture(scope="module")
def fcal20(fcal20_config_path: Path) -> PhantomDefinition:
    return read_phantom_definition(fcal20_config_path)


@pytest.fixture(scope="module")
def fcal3(fcal3_config_path: Path) -> PhantomDefinition:
    return read_phantom_definition(fcal3_config_path)


@pytest.fixture(scope="module", params=["fcal20", "fcal3"])
def phantom(request: pytest.FixtureRequest) -> PhantomDefinition:
    return request.getfixturevalue(request.param)


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, np.ones((*points.shape[:-1], 1))], axis=-1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_middle_wire_points_from_truth_dots_are_the_true_crossings(
    phantom: PhantomDefinition, seed: int
) -> None:
    """Self-validation: truth dots + truth chain give the true diagonal crossings (1e-6 mm)."""
    sim = simulate_nwire_geometry(
        phantom, n_frames=60, seed=seed, tracker_noise_mm=0.0, timestamp_jitter_s=0.0, **SMALL
    )
    assert sim.all_visible.all()
    middle = middle_wire_points(sim.points_px, phantom)
    diagonal = sim.crossings_phantom_mm[:, 1::3]
    np.testing.assert_allclose(middle.phantom_mm, diagonal, atol=1e-6, rtol=0)
    # through the chain: ImageToProbe @ p2 in Reference = PhantomToReference @ middle point
    probe_to_reference = invert(sim.reference_to_tracker_measured) @ sim.probe_to_tracker
    image_px = np.concatenate([middle.image_px, np.zeros((*middle.image_px.shape[:2], 1))], -1)
    in_reference = np.einsum(
        "nij,nkj->nki", probe_to_reference @ sim.image_to_probe, _homogeneous(image_px)
    )
    expected = np.einsum("ij,nkj->nki", sim.phantom_to_reference, _homogeneous(middle.phantom_mm))
    np.testing.assert_allclose(in_reference[..., :3], expected[..., :3], atol=1e-6, rtol=0)


def test_truth_points_lie_on_the_wires(fcal20: PhantomDefinition) -> None:
    sim = simulate_nwire_geometry(fcal20, n_frames=30, seed=5, tracker_noise_mm=0.0, **SMALL)
    uv0 = np.concatenate([sim.points_px, np.zeros((*sim.points_px.shape[:2], 1))], axis=-1)
    in_phantom = np.einsum("nij,nwj->nwi", sim.image_to_phantom, _homogeneous(uv0))[..., :3]
    for k, wire in enumerate(fcal20.wires):
        rel = in_phantom[:, k] - wire.front_mm
        off_line = rel - np.outer(rel @ wire.direction, wire.direction)
        assert np.abs(off_line).max() < 1e-9
        s = rel @ wire.direction / np.linalg.norm(wire.back_mm - wire.front_mm)
        assert np.all((s >= 0.0) & (s <= 1.0))


def test_truth_chain_has_anisotropic_spacing_and_a_generic_rotation(fcal20) -> None:
    sim = simulate_nwire_geometry(
        fcal20, n_frames=10, seed=3, spacing_mm_per_px=(0.12, 0.1), image_size_px=(560, 480)
    )
    c0, c1, c2 = (sim.image_to_probe[:3, k] for k in range(3))
    np.testing.assert_allclose([np.linalg.norm(c0), np.linalg.norm(c1)], [0.12, 0.1], rtol=1e-12)
    np.testing.assert_allclose(c2, np.cross(c0, c1) / np.linalg.norm(np.cross(c0, c1)), atol=1e-12)
    assert abs(c0 @ c1) < 1e-12
    rotation = sim.image_to_probe[:3, :3] / [0.12, 0.1, 1.0]
    assert Rotation.from_matrix(rotation).magnitude() > np.deg2rad(5)
    assert sim.spacing_mm_per_px == pytest.approx((0.12, 0.1))


def test_recorded_poses_follow_the_lag_convention(fcal20: PhantomDefinition) -> None:
    """The pose for an image at t is the recorded pose interpolated at t + lag."""
    lag_s = 0.04
    sim = simulate_nwire_geometry(
        fcal20,
        n_frames=80,
        seed=7,
        tracker_noise_mm=0.0,
        timestamp_jitter_s=0.0,
        tracker_lag_s=lag_s,
        frame_rate_hz=30.0,
        **SMALL,
    )
    from uscal.trackers.interpolate import interpolate_poses

    t = sim.timestamps_s
    inner = (t + lag_s) < t[-1]
    query = t[inner] + lag_s
    translation = np.column_stack(
        [np.interp(query, t, sim.probe_to_tracker[:, i, 3]) for i in range(3)]
    )
    rotation = Slerp(t, Rotation.from_matrix(sim.probe_to_tracker[:, :3, :3]))(query)
    true = sim.probe_to_tracker_true[inner]
    # linear interpolation over 1/30 s of a smooth motion: errors of tens of micrometres
    assert np.abs(translation - true[:, :3, 3]).max() < 0.1
    assert (rotation * Rotation.from_matrix(true[:, :3, :3]).inv()).magnitude().max() < 1e-3
    # the same through the interpolation contract of uscal.trackers (pose at t + lag_s)
    poses, valid = interpolate_poses(
        t, sim.probe_to_tracker, np.ones(len(t), bool), t[inner], lag_s=lag_s
    )
    assert valid.all()
    assert np.abs(poses[:, :3, 3] - true[:, :3, 3]).max() < 0.1
    # without compensation the error is the motion over 40 ms: much larger
    assert np.abs(sim.probe_to_tracker[inner, :3, 3] - true[:, :3, 3]).max() > 0.5


def test_tracker_noise_matches_the_marker_model(fcal20: PhantomDefinition) -> None:
    noise_mm = 0.25
    sim = simulate_nwire_geometry(
        fcal20, n_frames=2000, seed=11, tracker_noise_mm=(noise_mm, 0.1), **SMALL
    )
    markers = _homogeneous(MARKER_LAYOUT_MM)

    def marker_error(measured: np.ndarray, true: np.ndarray) -> np.ndarray:
        return np.einsum("nij,mj->nmi", measured - true, markers)[..., :3]

    probe = marker_error(sim.probe_to_tracker, sim.probe_to_tracker_true)
    # Fitzpatrick: expected squared error of fitted fiducials = (2/M) FLE^2 for 6 DOF, M markers
    rms = np.sqrt(np.mean(np.sum(probe**2, axis=-1)))
    assert rms == pytest.approx(noise_mm * np.sqrt(6.0 / 3.0 / 4.0), rel=0.1)
    reference = marker_error(
        sim.reference_to_tracker_measured, np.broadcast_to(sim.reference_to_tracker, (2000, 4, 4))
    )
    rms_ref = np.sqrt(np.mean(np.sum(reference**2, axis=-1)))
    assert rms_ref == pytest.approx(0.1 * np.sqrt(0.5), rel=0.1)
    # white noise: neighbouring frames uncorrelated
    e = probe[:, 0, 0]
    assert abs(np.corrcoef(e[:-1], e[1:])[0, 1]) < 0.1


def test_correlated_tracker_noise(fcal20: PhantomDefinition) -> None:
    sim = simulate_nwire_geometry(
        fcal20,
        n_frames=1500,
        seed=12,
        tracker_noise_mm=0.2,
        tracker_noise_correlation_s=0.5,
        frame_rate_hz=10.0,
        **SMALL,
    )
    e = (sim.probe_to_tracker - sim.probe_to_tracker_true)[:, 0, 3]
    assert np.corrcoef(e[:-1], e[1:])[0, 1] == pytest.approx(np.exp(-0.1 / 0.5), abs=0.08)


def test_timestamps_jitter_and_increase(fcal20: PhantomDefinition) -> None:
    sim = simulate_nwire_geometry(fcal20, n_frames=500, seed=2, timestamp_jitter_s=0.002, **SMALL)
    assert np.all(np.diff(sim.timestamps_s) > 0)
    jitter = sim.timestamps_s - sim.acquisition_times_s
    assert np.std(jitter) == pytest.approx(0.002, rel=0.15)
    assert np.median(np.diff(sim.acquisition_times_s)) == pytest.approx(0.1, rel=0.03)


def test_motion_is_freehand_like(phantom: PhantomDefinition) -> None:
    """Sweeps along the wires with reversals, tilt and rotation variety."""
    sim = simulate_nwire_geometry(phantom, n_frames=100, seed=4, tracker_noise_mm=0.0, **SMALL)
    along = sim.crossings_phantom_mm[:, 0, 1]  # wire 1 runs along y
    steps = np.sign(np.diff(along))
    assert np.count_nonzero(steps[1:] != steps[:-1]) >= 3  # reversals of the sweep
    assert np.ptp(along) > 15.0  # mm, most of the 40 mm wires
    image_to_phantom = sim.image_to_phantom[:, :3, :3] / [sx for sx in (*sim.spacing_mm_per_px, 1)]
    angles = Rotation.from_matrix(image_to_phantom[0].T @ image_to_phantom).magnitude()
    assert np.rad2deg(angles.max()) > 10.0
    # the diagonal wires sweep across: alpha takes a wide range
    alpha = middle_wire_points(sim.points_px, phantom).alpha
    assert np.all(np.ptp(alpha, axis=0) > 0.3)


def test_lose_wires_option(fcal20: PhantomDefinition) -> None:
    sim = simulate_nwire_geometry(fcal20, n_frames=100, seed=0, lose_wires_fraction=0.3, **SMALL)
    lost = ~sim.all_visible
    assert 0.1 < lost.mean() < 0.5
    assert np.isnan(sim.points_px[~sim.visible]).all()
    assert np.isfinite(sim.points_px[sim.visible]).all()
    truth = sim.truth_dict()
    frame = int(np.flatnonzero(lost)[0])
    assert None in truth["points"][frame]


def test_default_capture_keeps_every_wire_in_view(phantom: PhantomDefinition) -> None:
    for seed in range(4):
        sim = simulate_nwire_geometry(phantom, n_frames=80, seed=seed, **SMALL)
        assert sim.all_visible.all()
        u, v = sim.points_px[..., 0], sim.points_px[..., 1]
        border_px = 3.0 / 0.16
        assert u.min() >= border_px - 1e-6 and u.max() <= 399 - border_px + 1e-6
        assert v.min() >= 3.0 / 0.15 - 1e-6 and v.max() <= 299 - 3.0 / 0.15 + 1e-6


def test_same_seed_same_capture(fcal20: PhantomDefinition) -> None:
    a = simulate_nwire_geometry(fcal20, n_frames=20, seed=9, **SMALL)
    b = simulate_nwire_geometry(fcal20, n_frames=20, seed=9, **SMALL)
    c = simulate_nwire_geometry(fcal20, n_frames=20, seed=10, **SMALL)
    np.testing.assert_array_equal(a.points_px, b.points_px)
    np.testing.assert_array_equal(a.probe_to_tracker, b.probe_to_tracker)
    assert not np.allclose(a.image_to_probe, c.image_to_probe)


def test_flipped_probe_mirrors_the_wire_order(fcal20: PhantomDefinition) -> None:
    normal = simulate_nwire_geometry(fcal20, n_frames=10, seed=1, **SMALL)
    flipped = simulate_nwire_geometry(fcal20, n_frames=10, seed=1, flip_probe=True, **SMALL)
    # PLUS layout: wire 1 of pattern 0 at larger u than wire 3; flipped: smaller
    assert np.all(normal.points_px[:, 0, 0] > normal.points_px[:, 2, 0])
    assert np.all(flipped.points_px[:, 0, 0] < flipped.points_px[:, 2, 0])


def test_truth_dict_schema(fcal20: PhantomDefinition) -> None:
    sim = simulate_nwire_geometry(fcal20, n_frames=5, seed=1, tracker_lag_s=0.02, **SMALL)
    truth = sim.truth_dict()
    assert truth["schema"] == "uscal.truth/1"
    assert truth["image_size"] == [400, 300]
    assert truth["wires"] == list(fcal20.wire_names)
    assert len(truth["points"]) == 5 and len(truth["points"][0]) == 9
    assert truth["tracker_lag_s"] == 0.02
    np.testing.assert_allclose(truth["ImageToProbe"], sim.image_to_probe)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_frames": 1}, "n_frames must be an integer >= 2"),
        ({"image_size_px": (100, 80)}, "too small for the phantom"),
        ({"tracker_noise_mm": -0.1}, "tracker_noise_mm must be >= 0"),
        ({"lose_wires_fraction": 0.9}, "lose_wires_fraction must be within"),
        ({"max_tilt_deg": 60.0}, "max_tilt_deg must be within"),
        ({"image_to_probe": np.diag([0.1, 0.1, 0.5, 1.0])}, "rotation times diag"),
        ({"spacing_mm_per_px": (0.16, -0.15)}, "spacing_mm_per_px must be > 0"),
        ({"phantom_to_reference": np.diag([1.0, 1.0, -1.0, 1.0])}, "not a rigid transform"),
        ({"speed_of_sound_m_per_s": 100.0}, "within 300..3000 m/s"),
    ],
)
def test_bad_options_raise(fcal20: PhantomDefinition, kwargs: dict, match: str) -> None:
    options = {"n_frames": 10, "seed": 0, **SMALL, **kwargs}
    with pytest.raises(InputError, match=match):
        simulate_nwire_geometry(fcal20, **options)


def test_phantom_must_be_a_definition() -> None:
    with pytest.raises(InputError, match="phantom must be a PhantomDefinition"):
        simulate_nwire_geometry("fcal-2.0", n_frames=10)


# ------------------------------------------------------------------ B-mode rendering


@pytest.fixture(scope="module")
def rendered() -> dict:
    """Small rendered captures of both phantoms (rendering is the slow part: once)."""
    from uscal.phantoms.builtin import builtin_phantom

    out = {}
    for name, seed in (("fcal-2.0", 21), ("fcal-3.1", 22)):
        out[name] = simulate_nwire_capture(
            builtin_phantom(name), seed=seed, n_frames=40, tracker_noise_mm=0.1, **SMALL
        )
    return out


def _segmentation(capture):
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import device_set_config

    return segmentation_parameters_from_element(device_set_config(capture).find("Segmentation"))


@pytest.mark.parametrize("name", ["fcal-2.0", "fcal-3.1"])
def test_detected_dots_match_the_truth_dots(rendered: dict, name: str) -> None:
    """The detector tuned on real PLUS frames finds the rendered dots within 0.5 px (median)."""
    from uscal.calib.nwire.capture_detection import detect_sequence

    capture = rendered[name]
    fiducials = detect_sequence(capture.images, capture.geometry.phantom, _segmentation(capture))
    ok = np.array([f.ok for f in fiducials])
    assert ok.mean() >= 0.9
    found = np.array([f.points_px for f in fiducials])[ok]
    distance = np.linalg.norm(found - capture.geometry.points_px[ok], axis=-1)
    assert np.median(distance) <= 0.5
    assert np.percentile(distance, 95) <= 1.0
    # no systematic offset (the echoes are centred on the crossings), px
    assert np.abs(np.mean(found - capture.geometry.points_px[ok], axis=(0, 1))).max() < 0.15


def test_rendered_images_look_like_bmode(rendered: dict) -> None:
    capture = rendered["fcal-2.0"]
    images = capture.images
    assert images.dtype == np.uint8 and images.shape == (40, 300, 400)
    g = capture.geometry
    clean = [i for i, d in enumerate(capture.dropout) if not d]
    frame = clean[0]
    u, v = np.round(g.points_px[frame]).astype(int).T
    # bright wire echoes at the crossings, dark water elsewhere (mid-depth rows)
    assert np.all(images[frame, v, u] > 200)
    assert np.median(images[frame, 100:250]) < 40
    # near-field band at the top, brighter than the water below it
    assert images[frame, :5].mean() > 3 * images[frame, 100:250].mean() + 20
    # speckle: some texture, not a constant background
    assert images[frame, 100:250].std() > 1.0
    # echoes widen with depth: the deepest dot's bright blob is wider than the shallowest
    widths = [
        np.count_nonzero(images[frame, vv, max(0, uu - 40) : uu + 40] > 128)
        for uu, vv in zip(u, v, strict=True)
    ]
    assert widths[int(np.argmax(v))] > widths[int(np.argmin(v))]


def test_dropouts_are_flagged_and_dark() -> None:
    from uscal.phantoms.builtin import builtin_phantom
    from uscal.simulate.nwire import BModeParameters

    capture = simulate_nwire_capture(
        builtin_phantom("fcal-2.0"),
        seed=1,
        n_frames=30,
        bmode=BModeParameters(dropout_probability=0.5),
        **SMALL,
    )
    kinds = set(capture.dropout)
    assert {"dark frame", "dark side"} <= kinds
    dark = [i for i, d in enumerate(capture.dropout) if d == "dark frame"]
    clean = [i for i, d in enumerate(capture.dropout) if not d]
    assert capture.images[dark].max() < capture.images[clean].max() / 2
    assert capture.truth_dict()["dropout"] == list(capture.dropout)


def test_rendering_is_fast_enough() -> None:
    import time

    from uscal.phantoms.builtin import builtin_phantom

    start = time.process_time()  # CPU time: robust to a busy machine
    simulate_nwire_capture(builtin_phantom("fcal-2.0"), seed=0, n_frames=100)  # 640 x 480
    assert time.process_time() - start < 8.0  # ~1.5 s on an idle core


# ------------------------------------------------------------------- files and CLI


def test_written_capture_reads_back(rendered: dict, tmp_path: Path) -> None:
    from uscal.calib.nwire.config import read_calibration_config
    from uscal.calib.validation import read_truth_json
    from uscal.simulate.nwire import write_simulated_capture
    from uscal.trackers.io import read_sequence
    from uscal.trackers.repository import frame_transforms

    capture = rendered["fcal-3.1"]
    files = write_simulated_capture(capture, tmp_path / "sim")
    sequence = read_sequence(files.capture)
    np.testing.assert_array_equal(sequence.images, capture.images)
    np.testing.assert_allclose(sequence.timestamps_s, capture.geometry.timestamps_s, atol=1e-6)
    p2r, valid = frame_transforms(sequence, "ProbeToReference")
    assert valid.all()
    expected = invert(capture.geometry.reference_to_tracker_measured) @ (
        capture.geometry.probe_to_tracker
    )
    np.testing.assert_allclose(p2r, expected, atol=1e-6)
    config = read_calibration_config(files.config)
    assert config.phantom == capture.geometry.phantom
    np.testing.assert_allclose(config.phantom_to_reference, capture.geometry.phantom_to_reference)
    assert config.segmentation.approximate_spacing_mm_per_pixel == pytest.approx(0.155)
    truth = read_truth_json(files.truth)
    np.testing.assert_allclose(truth.image_to_probe, capture.geometry.image_to_probe)


def test_writing_leaves_no_partial_set(rendered: dict, tmp_path: Path, monkeypatch) -> None:
    import uscal.simulate.nwire as simulate

    def fail(path, data):
        raise OSError("disk full")

    monkeypatch.setattr(simulate, "write_json", fail)
    with pytest.raises(OSError, match="disk full"):
        simulate.write_simulated_capture(rendered["fcal-2.0"], tmp_path / "sim")
    assert not (tmp_path / "sim").exists()  # the folder this call created went too


def test_phantom_registration_error_is_as_asked(fcal20: PhantomDefinition) -> None:
    from uscal.simulate.nwire import perturbed_phantom_to_reference

    sim = simulate_nwire_geometry(fcal20, n_frames=5, seed=0, **SMALL)
    stated = perturbed_phantom_to_reference(sim, error_mm=0.5, seed=1)
    ends = np.array([p for w in fcal20.wires for p in (w.front_mm, w.back_mm)])
    h = _homogeneous(ends)
    moved = (h @ stated.T - h @ sim.phantom_to_reference.T)[:, :3]
    assert np.sqrt(np.mean(np.sum(moved**2, axis=1))) == pytest.approx(0.5, rel=1e-9)


def test_cli_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uscal.cli import main

    out = tmp_path / "sim"
    code = main(
        [
            "simulate",
            "nwire",
            "-o",
            str(out),
            "--phantom",
            "fcal-3.1",
            "--frames",
            "12",
            "--seed",
            "3",
            "--image-size",
            "400",
            "300",
            "--spacing",
            "0.16",
            "0.15",
            "--tracker-noise-mm",
            "0.2",
            "0.1",
            "--lag-s",
            "0.02",
            "--lose-wires",
            "0.2",
            "--phantom-registration-error-mm",
            "0.3",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "simulated 12 frames of 400x300 px" in printed
    assert sorted(p.name for p in out.iterdir()) == ["capture.igs.mha", "config.xml", "truth.json"]
    truth = json.loads((out / "truth.json").read_text(encoding="utf-8"))
    assert truth["tracker_lag_s"] == 0.02 and truth["parameters"]["tracker_noise_mm"] == [0.2, 0.1]
    assert truth["parameters"]["seed"] == 3


def test_cli_simulate_with_a_plus_phantom_file(tmp_path: Path, fcal20_config_path: Path) -> None:
    from uscal.cli import main

    code = main(
        [
            "simulate",
            "nwire",
            "-o",
            str(tmp_path / "s"),
            "--phantom",
            str(fcal20_config_path),
            "--frames",
            "3",
            "--image-size",
            "400",
            "300",
            "--spacing",
            "0.16",
            "0.15",
        ]
    )
    assert code == 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--image-size", "100", "80"], "too small for the phantom"),
        (["--phantom", "fcal-9"], "not a built-in phantom"),
        (["--frames", "1"], "argument --frames: need at least 2 frames"),
        (["--dropout-probability", "5"], "argument --dropout-probability: must be within 0..1"),
        (["--frames", "100000000"], "100000000 frames of 640x480 px would need about 92.4 TB"),
        (["--frames", "1000000", "--image-size", "100000", "100000"], "would need about 30 PB"),
        (["--seed", "-1"], "argument --seed: need at least 0"),
        (["--tracker-noise-mm", "0.1", "0.1", "0.1"], "takes one or two values"),
    ],
)
def test_cli_simulate_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    from uscal.cli import main

    out = tmp_path / "sim"
    try:
        code = main(["simulate", "nwire", "-o", str(out), "--frames", "5", *extra])
    except SystemExit as exc:  # a usage error, refused by the parser
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_cli_simulate_needs_a_kind(capsys: pytest.CaptureFixture[str]) -> None:
    from uscal.cli import main

    assert main(["simulate"]) == 2
    assert "choose what to simulate" in capsys.readouterr().err


def test_cli_simulate_output_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uscal.cli import main

    target = tmp_path / "taken"
    target.write_text("x", encoding="utf-8")
    assert main(["simulate", "nwire", "-o", str(target), "--frames", "3", *_SMALL_ARGS]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert target.read_text(encoding="utf-8") == "x"


def test_cli_simulate_with_a_phantom_spec(tmp_path: Path, fcal20_spec: dict) -> None:
    from uscal.cli import main
    from uscal.phantoms.builtin import builtin_phantom

    spec = tmp_path / "phantom.json"
    spec.write_text(json.dumps(fcal20_spec), encoding="utf-8")
    out = tmp_path / "s"
    code = main(
        ["simulate", "nwire", "-o", str(out), "--phantom", str(spec), "--frames", "3", *_SMALL_ARGS]
    )
    assert code == 0
    truth = json.loads((out / "truth.json").read_text(encoding="utf-8"))
    assert truth["wires"] == list(builtin_phantom("fcal-2.0").definition.wire_names)
