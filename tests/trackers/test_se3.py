"""SE(3) maths: inverses, quaternion orders, named Euler conventions, orthonormalisation, means."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uscal._errors import InputError
from uscal.trackers.se3 import (
    as_rigid_transform,
    average_poses,
    check_rigid,
    euler_from_pose,
    invert,
    orthonormalize,
    pose_from_euler,
    pose_from_quaternion,
    pose_from_rotvec,
    project_rigid,
    quaternion_from_pose,
    rotation_defect,
    rotvec_from_pose,
)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _thesis_eq_4_1(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """The matrix of the seed thesis's eq. 4.1, entry by entry."""
    ca, sa, cb, sb, cg, sg = (np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta),
                              np.cos(gamma), np.sin(gamma))  # fmt: skip
    return np.array(
        [
            [cg * cb, -sg * ca + cg * sb * sa, sg * sa + cg * sb * ca],
            [sg * cb, cg * ca + sg * sb * sa, -cg * sa + sg * sb * ca],
            [-sb, cb * sa, cb * ca],
        ]
    )


angles = st.tuples(*[st.floats(-3.0, 3.0) for _ in range(3)])


@settings(max_examples=100, deadline=None)
@given(angles)
def test_euler_rz_ry_rx_is_thesis_eq_4_1(abc: tuple[float, float, float]) -> None:
    t = pose_from_euler(np.array(abc), [1.0, 2.0, 3.0], convention="rz_ry_rx")
    np.testing.assert_allclose(t[:3, :3], _thesis_eq_4_1(*abc), atol=1e-12)
    np.testing.assert_allclose(t[:3, :3], _rz(abc[2]) @ _ry(abc[1]) @ _rx(abc[0]), atol=1e-12)
    np.testing.assert_array_equal(t[:3, 3], [1.0, 2.0, 3.0])


@settings(max_examples=100, deadline=None)
@given(angles)
def test_euler_rx_ry_rz_is_the_appendix_composition(abc: tuple[float, float, float]) -> None:
    # transl(x, y, z) * trotx(a) * troty(b) * trotz(c) of the thesis's appendix B code
    expected = np.eye(4)
    expected[:3, :3] = _rx(abc[0]) @ _ry(abc[1]) @ _rz(abc[2])
    expected[:3, 3] = [4.0, 5.0, 6.0]
    t = pose_from_euler(np.array(abc), [4.0, 5.0, 6.0], convention="rx_ry_rz")
    np.testing.assert_allclose(t, expected, atol=1e-12)


def test_the_two_conventions_differ_and_round_trip() -> None:
    abc = np.array([0.3, -0.4, 1.1])
    a = pose_from_euler(abc, np.zeros(3), convention="rz_ry_rx")
    b = pose_from_euler(abc, np.zeros(3), convention="rx_ry_rz")
    assert np.abs(a - b).max() > 0.1
    np.testing.assert_allclose(euler_from_pose(a, convention="rz_ry_rx"), abc, atol=1e-12)
    np.testing.assert_allclose(euler_from_pose(b, convention="rx_ry_rz"), abc, atol=1e-12)


def test_unknown_convention_lists_the_allowed_ones() -> None:
    with pytest.raises(InputError, match="rz_ry_rx, rx_ry_rz"):
        pose_from_euler([0, 0, 0], [0, 0, 0], convention="xyz")


def test_quaternion_orders() -> None:
    # 90 degrees about z: w = cos 45, z = sin 45
    h = np.sqrt(0.5)
    t1 = pose_from_quaternion([h, 0, 0, h], [1, 2, 3], order="wxyz")
    t2 = pose_from_quaternion([0, 0, h, h], [1, 2, 3], order="xyzw")
    np.testing.assert_allclose(t1, t2, atol=1e-15)
    np.testing.assert_allclose(t1[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quaternion_from_pose(t1, order="wxyz"), [h, 0, 0, h], atol=1e-15)
    np.testing.assert_allclose(quaternion_from_pose(t1, order="xyzw"), [0, 0, h, h], atol=1e-15)
    # an unnormalised quaternion (rounded export) is normalised
    t3 = pose_from_quaternion([2 * h, 0, 0, 2 * h], [1, 2, 3], order="wxyz")
    np.testing.assert_allclose(t3, t1, atol=1e-15)
    with pytest.raises(InputError, match="quaternion order"):
        pose_from_quaternion([1, 0, 0, 0], [0, 0, 0], order="wzyx")
    with pytest.raises(InputError, match="non-zero"):
        pose_from_quaternion([0, 0, 0, 0], [0, 0, 0], order="wxyz")


def test_invert_single_and_stack(random_rigid: Callable[..., np.ndarray]) -> None:
    stack = np.stack([random_rigid() for _ in range(5)])
    inv = invert(stack)
    np.testing.assert_allclose(inv @ stack, np.broadcast_to(np.eye(4), stack.shape), atol=1e-12)
    np.testing.assert_allclose(invert(stack[2]), inv[2])
    # an affine map with pixel spacing (ImageToProbe-like) is inverted too
    scaled = stack[0].copy()
    scaled[:3, :2] *= [0.08, 0.09]
    np.testing.assert_allclose(invert(scaled) @ scaled, np.eye(4), atol=1e-12)
    with pytest.raises(InputError, match="shape"):
        invert(np.eye(3))


def test_rotvec_round_trip(rng: np.random.Generator) -> None:
    v = rng.normal(0, 1, (10, 3))
    v = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0.1, 3.0, (10, 1))
    t = pose_from_rotvec(v, rng.normal(0, 10, (10, 3)))
    np.testing.assert_allclose(rotvec_from_pose(t), v, atol=1e-12)


def test_check_rigid_reasons() -> None:
    good = np.eye(4)
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    shear = np.eye(4)
    shear[0, 1] = 3e-2
    scaled = np.diag([1.02, 1.0, 1.0, 1.0])
    nan = np.full((4, 4), np.nan)
    last_row = np.eye(4)
    last_row[3, 0] = 0.5
    ok, reasons = check_rigid(np.stack([good, reflection, shear, scaled, nan, last_row]))
    assert ok.tolist() == [True, False, False, False, False, False]
    assert reasons[0] == ""
    assert "improper" in reasons[1]
    assert "not orthonormal" in reasons[2]
    assert "determinant" in reasons[3]
    assert "non-finite" in reasons[4]
    assert "last row" in reasons[5]


def test_rounding_defects_of_real_trackers_pass_and_are_projected(
    rng: np.random.Generator, random_rigid: Callable[..., np.ndarray]
) -> None:
    # determinants 1.0001-1.0005 and |R^T R - I| ~ 5e-4, as EM trackers write them
    exact = np.stack([random_rigid() for _ in range(20)])
    sym = rng.uniform(-2.5e-4, 2.5e-4, (20, 3, 3))
    noisy = exact.copy()
    noisy[:, :3, :3] = exact[:, :3, :3] @ (np.eye(3) + (sym + sym.transpose(0, 2, 1)) / 2)
    noisy[0, :3, :3] *= 1.00015  # det 1.00045
    projected, defect, ok, reasons = project_rigid(noisy)
    assert ok.all() and reasons == [""] * 20
    assert 1e-4 < defect.max() < 1e-3
    # the projection is rigid to machine precision and removes only the symmetric part
    assert rotation_defect(projected).max() < 1e-14
    np.testing.assert_allclose(projected[:, :3, :3], exact[:, :3, :3], atol=1e-6)
    np.testing.assert_array_equal(projected[:, :3, 3], noisy[:, :3, 3])


def test_gross_defects_are_invalid_and_left_unchanged() -> None:
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    projected, defect, ok, reasons = project_rigid(np.stack([np.eye(4), scaled]))
    assert ok.tolist() == [True, False]
    assert "determinant" in reasons[1]
    np.testing.assert_array_equal(projected[1], scaled)
    assert defect[1] == pytest.approx(7.0)


def test_as_rigid_transform_refuses_scale_zero_and_reflection() -> None:
    nearly = np.eye(4)
    nearly[0, 1] = 4e-4
    fixed = as_rigid_transform(nearly, "PhantomToReference")
    assert rotation_defect(fixed)[0] < 1e-14
    for bad, word in (
        (np.diag([1.0, 1.0, 77.0, 1.0]), "determinant"),
        (np.zeros((4, 4)), "last row"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
    ):
        with pytest.raises(InputError, match=f"PhantomToReference is not a rigid.*{word}"):
            as_rigid_transform(bad, "PhantomToReference")


def test_orthonormalize_gives_the_nearest_rotation(random_rigid: Callable[..., np.ndarray]) -> None:
    t = random_rigid()
    noisy = t.copy()
    noisy[:3, :3] += 1e-3 * np.array([[0.3, -0.2, 0.1], [0.5, 0.1, -0.4], [0.2, 0.2, 0.3]])
    fixed = orthonormalize(noisy)
    assert check_rigid(fixed[None], tolerance=1e-12)[0].all()
    np.testing.assert_allclose(fixed[:3, :3], t[:3, :3], atol=2e-3)
    np.testing.assert_array_equal(fixed[:3, 3], t[:3, 3])


def test_average_poses(rng: np.random.Generator, random_rigid: Callable[..., np.ndarray]) -> None:
    centre = random_rigid()
    small = pose_from_rotvec(rng.normal(0, 0.01, (200, 3)), rng.normal(0, 0.5, (200, 3)))
    samples = centre @ small
    mean = average_poses(samples)
    # rotation noise 0.01 rad per axis over 200 samples: the mean is within ~5 sd of the mean
    angle = np.linalg.norm(rotvec_from_pose(invert(centre) @ mean))
    assert angle < 5 * 0.01 / np.sqrt(200) * np.sqrt(3)
    np.testing.assert_allclose(mean[:3, 3], samples[:, :3, 3].mean(axis=0), atol=1e-12)
    with pytest.raises(InputError, match="zero"):
        average_poses(np.zeros((0, 4, 4)))


def test_rotation_from_quaternion_is_the_one_conversion(rng):
    from scipy.spatial.transform import Rotation

    from uscal.calib.rigid import quaternion_to_matrix
    from uscal.trackers.se3 import rotation_from_quaternion

    q_xyzw = rng.normal(size=(50, 4))  # not unit: normalised first
    q_wxyz = q_xyzw[:, [3, 0, 1, 2]]
    stack = rotation_from_quaternion(q_xyzw, order="xyzw")
    np.testing.assert_array_equal(stack, rotation_from_quaternion(q_wxyz, order="wxyz"))
    np.testing.assert_allclose(stack, Rotation.from_quat(q_xyzw).as_matrix(), atol=1e-14)
    # the old name of rigid registration is the same function of one quaternion
    np.testing.assert_allclose(quaternion_to_matrix(q_wxyz[0]), stack[0], atol=1e-15)
    with pytest.raises(InputError, match="finite and non-zero"):
        rotation_from_quaternion([0.0, 0.0, 0.0, 0.0], order="wxyz")
    with pytest.raises(InputError, match="quaternion order"):
        rotation_from_quaternion([1.0, 0.0, 0.0, 0.0], order="wzyx")
