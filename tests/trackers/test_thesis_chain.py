"""The seed thesis's calibration chain as a test vector (eqs. 4.6, 4.7, 4.21, 4.22, 5.2).

The thesis writes ``T_{B}^{A}`` for the pose of frame B in frame A, i.e. ``BToA``
here, with frames PH (Phantom), R (Reference), P (Probe) and I (Image, in mm).
Its matrices are printed with 4 decimals, so a product of them reproduces the
printed eq. 4.22 only to about that precision: rotation entries are compared
within 0.002 and translations within 0.05 mm (the issue's tolerances; the
rounding of three 4-decimal factors with translations of ~100-260 mm gives
errors of a few 1e-4 in rotation and a few 1e-3 mm in translation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uscal.trackers.repository import TransformRepository
from uscal.trackers.se3 import invert

SEED = "000_947ac3e4a852e7bb.txt"

# T_PH^R, printed just before eq. 4.7: PhantomToReference
PHANTOM_TO_REFERENCE = np.array(
    [
        [0.5526, 0.8335, -0.0031, 142.2180],
        [-0.8142, 0.5406, 0.2116, 115.8248],
        [0.1781, -0.1144, 0.9773, -35.9345],
        [0, 0, 0, 1],
    ]
)
# T_R^P, eq. 4.7: ReferenceToProbe
REFERENCE_TO_PROBE = np.array(
    [
        [0.5153, -0.8403, 0.1686, 1.0532],
        [0.8488, 0.4732, -0.2361, -258.9608],
        [0.1186, 0.2647, 0.9570, 5.8358],
        [0, 0, 0, 1],
    ]
)
# T_PH^I, eq. 4.21: PhantomToImage (image frame in mm)
PHANTOM_TO_IMAGE = np.array(
    [
        [-0.4082, -0.9125, -0.0252, 102.0074],
        [-0.0581, 0.0535, -0.9969, -128.7426],
        [0.9110, -0.4055, -0.0749, -15.9775],
        [0, 0, 0, 1],
    ]
)
# T_P^I, eq. 4.22: ProbeToImage
PROBE_TO_IMAGE_EQ_4_22 = np.array(
    [
        [-0.3672, -0.9172, -0.1542, 25.5202],
        [-0.0457, 0.1834, -0.9820, -97.6940],
        [0.9290, -0.3535, -0.1094, -13.4112],
        [0, 0, 0, 1],
    ]
)


def _numbers_in(text: str) -> list[float]:
    return [float(v) for v in text.replace("&", " ").replace("\\\\", " ").split() if _is_number(v)]


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def test_matrices_are_the_ones_printed_in_the_thesis(shared_dir: Path) -> None:
    """The constants above are those of the seed thesis text (guards against typos)."""
    text = (shared_dir / "seeds" / SEED).read_text(encoding="utf-8")
    for matrix in (
        PHANTOM_TO_REFERENCE,
        REFERENCE_TO_PROBE,
        PHANTOM_TO_IMAGE,
        PROBE_TO_IMAGE_EQ_4_22,
    ):
        first_row = " & ".join(f"{v:.4f}" for v in matrix[0])
        start = text.find(first_row)
        assert start >= 0, first_row
        block = text[start : text.find("\\end{bmatrix}", start)]
        np.testing.assert_array_equal(np.array(_numbers_in(block)[:16]).reshape(4, 4), matrix)


def _thesis_repository() -> TransformRepository:
    repo = TransformRepository()
    repo.set_transform("PhantomToReference", PHANTOM_TO_REFERENCE)
    repo.set_transform("ReferenceToProbe", REFERENCE_TO_PROBE)
    repo.set_transform("PhantomToImage", PHANTOM_TO_IMAGE)
    return repo


def test_eq_4_6_reproduces_eq_4_22() -> None:
    # T_P^I = T_PH^I (T_R^P T_PH^R)^-1, by hand and through the repository
    by_hand = PHANTOM_TO_IMAGE @ invert(REFERENCE_TO_PROBE @ PHANTOM_TO_REFERENCE)
    probe_to_image, valid = _thesis_repository().get_transform("ProbeToImage")
    assert valid
    np.testing.assert_allclose(probe_to_image, by_hand, atol=1e-12)
    assert _thesis_repository().path("Probe", "Image") == ["Probe", "Reference", "Phantom", "Image"]
    np.testing.assert_allclose(probe_to_image[:3, :3], PROBE_TO_IMAGE_EQ_4_22[:3, :3], atol=0.002)
    np.testing.assert_allclose(probe_to_image[:3, 3], PROBE_TO_IMAGE_EQ_4_22[:3, 3], atol=0.05)


def test_a_wrong_chain_order_does_not_reproduce_eq_4_22() -> None:
    """The test can fail: composing in the other order is far from eq. 4.22."""
    wrong = PHANTOM_TO_IMAGE @ invert(PHANTOM_TO_REFERENCE @ REFERENCE_TO_PROBE)
    assert np.abs(wrong[:3, 3] - PROBE_TO_IMAGE_EQ_4_22[:3, 3]).max() > 1.0


@pytest.mark.parametrize("p_image_mm", [[0.0, 0.0, 0.0], [12.5, 30.0, 0.0], [-20.0, 45.0, 0.0]])
def test_eq_5_2_maps_an_image_point_to_the_reference(p_image_mm: list[float]) -> None:
    # p_R = T_P^R T_I^P p_I with T_I^P = inv(eq. 4.22) and T_P^R = inv(T_R^P)
    p_image = np.array([*p_image_mm, 1.0])
    repo = TransformRepository()
    repo.set_transform("ProbeToImage", PROBE_TO_IMAGE_EQ_4_22)
    repo.set_transform("ReferenceToProbe", REFERENCE_TO_PROBE)
    image_to_reference, valid = repo.get_transform("ImageToReference")
    assert valid
    p_reference = image_to_reference @ p_image
    expected = invert(REFERENCE_TO_PROBE) @ invert(PROBE_TO_IMAGE_EQ_4_22) @ p_image
    np.testing.assert_allclose(p_reference, expected, atol=1e-9)
    # the chain closes: the same point reached through the phantom (eq. 4.21 and T_PH^R)
    through_phantom = PHANTOM_TO_REFERENCE @ invert(PHANTOM_TO_IMAGE) @ p_image
    # 4-decimal rounding of eq. 4.22 (<= 5e-5 per entry) over lever arms of ~100-300 mm gives
    # up to ~0.015 mm; the printed factors agree to ~0.005 mm
    np.testing.assert_allclose(p_reference[:3], through_phantom[:3], atol=0.02)
