"""Error figures: PRE3D exactly as PLUS, 2D reprojection, truth errors, time blocks."""

from __future__ import annotations

import numpy as np
import pytest

from uscal._errors import InputError
from uscal.calib.nwire.metrics import (
    contiguous_blocks,
    evaluate_set,
    mapped_point_errors,
    pre3d_statistics,
    reprojection_2d_statistics,
)
from uscal.simulate.nwire import simulate_nwire_geometry
from uscal.trackers.se3 import invert


def test_pre3d_keeps_the_lowest_95_percent_with_cpp_rounding():
    along = np.tile([1.0, 0.0, 0.0], (30, 1))
    dist = np.arange(1.0, 31.0)
    errors = np.column_stack([np.zeros(30), dist, np.zeros(30)])  # across the wire
    stats = pre3d_statistics(errors, along)
    kept = dist[:29]  # round(0.95 * 30) = round(28.5) = 29 in C++ (Python's round gives 28)
    assert stats.mean_mm == pytest.approx(kept.mean())
    assert stats.std_mm == pytest.approx(kept.std(ddof=0))  # population SD, as PLUS
    assert stats.mean_untrimmed_mm == pytest.approx(dist.mean())
    assert stats.max_mm == 30.0 and stats.median_mm == pytest.approx(15.5)
    assert stats.along_wire_rms_mm == 0.0
    assert stats.across_wire_rms_mm == pytest.approx(np.sqrt(np.mean(dist**2)))
    assert stats.n == 30


def test_pre3d_splits_along_and_across_the_wire(rng):
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    along_part = rng.normal(0, 0.4, 50)
    perp = np.cross(d, rng.normal(size=(50, 3)))
    perp *= 0.1 / np.linalg.norm(perp, axis=1, keepdims=True)
    stats = pre3d_statistics(along_part[:, None] * d + perp, d)
    assert stats.along_wire_rms_mm == pytest.approx(np.sqrt(np.mean(along_part**2)))
    assert stats.across_wire_rms_mm == pytest.approx(0.1)


def test_reprojection_splits_the_common_shift(rng):
    m = np.diag([0.1, 0.2, 1.0, 1.0])
    shift = rng.normal(0, 2.0, (40, 1, 2))
    rest = rng.normal(0, 1.0, (40, 9, 2))
    rest -= rest.mean(axis=1, keepdims=True)
    res = shift + rest
    names = tuple(f"w{i}" for i in range(9))
    stats = reprojection_2d_statistics(res, m, names)
    mm = res * [0.1, 0.2]
    assert stats.rms_mm == pytest.approx(np.sqrt(np.mean(np.sum(mm**2, axis=-1))))
    assert stats.rms_px == pytest.approx(np.sqrt(np.mean(np.sum(res**2, axis=-1))))
    assert stats.common_shift_rms_mm**2 + stats.rest_rms_mm**2 == pytest.approx(stats.rms_mm**2)
    assert stats.common_shift_rms_mm == pytest.approx(
        np.sqrt(np.mean(np.sum((shift[:, 0] * [0.1, 0.2]) ** 2, axis=-1)))
    )
    assert stats.per_wire["w3"]["n"] == 40
    assert stats.to_dict()["per_wire"]["w0"]["rms_mm"] > 0


def test_evaluate_set_is_zero_on_exact_data_and_sees_a_shift(fcal20_definition):
    phantom = fcal20_definition
    sim = simulate_nwire_geometry(phantom, n_frames=30, seed=3, tracker_noise_mm=0.0)
    seg = sim.all_visible
    p2p = invert(sim.probe_to_reference_true) @ sim.phantom_to_reference
    m = evaluate_set(sim.image_to_probe, p2p, sim.points_px, phantom, segmented=seg)
    assert m.segmented == m.used == int(seg.sum()) and m.frames == 30
    assert m.pre3d.max_mm < 1e-9 and m.reprojection.rms_mm < 1e-9
    shifted = sim.image_to_probe.copy()
    shifted[:3, 3] += 0.5 * sim.image_to_probe[:3, 0] / np.linalg.norm(sim.image_to_probe[:3, 0])
    m = evaluate_set(shifted, p2p, sim.points_px, phantom, segmented=seg, used=seg & (
        np.arange(30) < 20))
    # a 0.5 mm in-plane shift of the calibration moves every predicted dot by 0.5 mm
    assert m.reprojection.rms_mm == pytest.approx(0.5, abs=1e-6)
    assert m.reprojection.common_shift_rms_mm == pytest.approx(0.5, abs=1e-6)
    assert m.pre3d.mean_untrimmed_mm == pytest.approx(0.5, abs=1e-6)
    assert m.used < m.segmented
    d = m.to_dict()
    assert set(d) >= {"frames", "segmented", "used", "pre3d_mm", "reprojection2d_px",
                      "reprojection2d_mm", "per_wire", "used_frames"}


def test_contiguous_blocks_and_mapped_errors():
    blocks = contiguous_blocks(11, 3)
    assert [b.tolist() for b in blocks] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10]]
    with pytest.raises(InputError, match="2 <= K <= 11"):
        contiguous_blocks(11, 1)
    m = np.diag([0.1, 0.1, 1.0, 1.0])
    t = m.copy()
    t[:3, 3] = [0.0, 0.0, 0.3]  # elevation offset: every point 0.3 mm off
    err = mapped_point_errors(m, t, (640, 480))
    assert err == pytest.approx({"mean_mm": 0.3, "p95_mm": 0.3, "max_mm": 0.3})
