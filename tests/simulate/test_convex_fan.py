"""Convex (curvilinear) probe captures: the fan geometry, its mask, and detection in it."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.phantoms.builtin import builtin_phantom
from uscal.simulate.nwire import FanGeometry, simulate_nwire_capture, simulate_nwire_geometry

FAN = {"image_size_px": (640, 480), "spacing_mm_per_px": (0.15, 0.14),
       "fan_radius_mm": 50.0, "fan_angle_deg": 60.0}


@pytest.fixture(scope="module")
def phantom():
    return builtin_phantom("fcal-2.0").definition


@pytest.fixture(scope="module")
def capture(phantom):
    return simulate_nwire_capture(phantom, seed=7, n_frames=30, tracker_noise_mm=0.1, **FAN)


def test_fan_polar_coordinates_and_inside() -> None:
    fan = FanGeometry.centred(40.0, 70.0, (95.0, 66.0))
    assert fan.apex_mm == (47.5, -40.0) and fan.depth_mm == 66.0
    # the middle of the first row is on the face, the middle of the last at full depth
    depth, theta = fan.polar(np.array([47.5, 47.5]), np.array([0.0, 66.0]))
    np.testing.assert_allclose(depth, [0.0, 66.0])
    np.testing.assert_allclose(theta, [0.0, 0.0])
    # a point on the side edge: its scan line is at half the opening angle
    edge = 60.0 * np.array([np.sin(np.radians(35.0)), np.cos(np.radians(35.0))])
    depth, theta = fan.polar(np.array(47.5 + edge[0]), np.array(-40.0 + edge[1]))
    assert float(theta) == pytest.approx(np.radians(35.0))
    assert float(depth) == pytest.approx(20.0)
    assert fan.inside(np.array(47.5 + 0.99 * edge[0]), np.array(-40.0 + edge[1]))
    assert not fan.inside(np.array(47.5 + 1.01 * edge[0]), np.array(-40.0 + edge[1]))
    # the top corners of the image lie outside the fan, the bottom middle inside
    assert not fan.inside(np.array([0.0, 95.0]), np.array([0.0, 0.0])).any()
    assert fan.inside(np.array(47.5), np.array(60.0))


def test_inscribed_rectangle_lies_in_the_fan() -> None:
    fan = FanGeometry.centred(40.0, 70.0, (95.0, 66.0))
    x0, y0, x1, y1 = fan.inscribed_rectangle(95.0)
    assert 0.0 <= x0 < x1 <= 95.0 and 0.0 <= y0 < y1 <= 66.0
    xs, ys = np.meshgrid(np.linspace(x0, x1, 21), np.linspace(y0, y1, 21))
    assert fan.inside(xs, ys, margin_mm=-1e-9).all()
    assert (x1 - x0) * (y1 - y0) > 0.4 * 95.0 * 66.0  # not a degenerate sliver


def test_convex_geometry_keeps_the_dots_in_the_fan(phantom) -> None:
    sim = simulate_nwire_geometry(phantom, n_frames=80, seed=3, **FAN)
    fan = sim.fan
    assert fan is not None and fan.radius_mm == 50.0 and fan.angle_deg == 60.0
    assert sim.parameters["fan_radius_mm"] == 50.0
    assert sim.truth_dict()["parameters"]["fan_angle_deg"] == 60.0
    assert sim.all_visible.mean() >= 0.95
    pts = sim.points_px[sim.visible]
    sx, sy = sim.imaging_spacing_mm_per_px
    assert fan.inside(pts[:, 0] * sx, pts[:, 1] * sy).all()
    # the truth chain is a linear map of the pixels, as for a linear probe
    linear = simulate_nwire_geometry(phantom, n_frames=80, seed=3, **{
        k: v for k, v in FAN.items() if not k.startswith("fan")})
    assert linear.fan is None
    np.testing.assert_allclose(sim.image_to_probe, linear.image_to_probe)


def test_convex_frames_are_black_outside_the_fan(capture) -> None:
    g = capture.geometry
    w, h = g.image_size_px
    sx, sy = g.imaging_spacing_mm_per_px
    uu, vv = np.meshgrid(np.arange(w) * sx, np.arange(h) * sy)
    outside = ~g.fan.inside(uu, vv)
    assert 0.05 < outside.mean() < 0.6  # the top corners and the sides
    assert capture.images[:, outside].max() == 0
    clean = [i for i, d in enumerate(capture.dropout) if not d]
    frame = clean[0]
    u, v = np.round(g.points_px[frame]).astype(int).T
    assert np.all(capture.images[frame, v, u] > 200)  # the echoes are there


def test_detected_dots_match_the_truth_in_a_convex_fan(capture) -> None:
    """The PSF and its tail follow the fan's scan lines; the centroids stay on the crossings."""
    from uscal.calib.nwire.capture_detection import detect_sequence
    from uscal.calib.nwire.segmentation import segmentation_parameters_from_element
    from uscal.simulate.nwire import device_set_config

    params = segmentation_parameters_from_element(device_set_config(capture).find("Segmentation"))
    fiducials = detect_sequence(capture.images, capture.geometry.phantom, params)
    ok = np.array([f.ok for f in fiducials])
    assert ok.mean() >= 0.9
    found = np.array([f.points_px for f in fiducials])[ok]
    distance = np.linalg.norm(found - capture.geometry.points_px[ok], axis=-1)
    assert np.median(distance) <= 0.5
    assert np.percentile(distance, 95) <= 1.0
    assert np.abs(np.mean(found - capture.geometry.points_px[ok], axis=(0, 1))).max() < 0.15


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"fan_radius_mm": 0.0}, "convex fan.s radius must be > 0 mm"),
    ({"fan_radius_mm": 40.0, "fan_angle_deg": 170.0}, "opening angle must be within 10..150"),
    ({"fan_radius_mm": 40.0, "fan_angle_deg": 12.0}, "too small for the phantom"),
])
def test_bad_fan_options_raise(phantom, kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        simulate_nwire_geometry(phantom, n_frames=10, seed=0, **kwargs)
