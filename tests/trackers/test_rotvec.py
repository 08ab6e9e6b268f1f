"""Rotation vectors <-> matrices: SciPy's results to the last bit, without scipy.spatial."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uscal._errors import InputError
from uscal.trackers._rotvec import matrix_to_rotvec, rotvec_to_matrix


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-4, 1e-3, 0.02, 0.7, 2.0, 3.1])
def test_rotvec_to_matrix_is_scipys_to_the_bit(scale: float):
    rng = np.random.default_rng(5)
    w = rng.normal(size=(500, 3)) * scale
    np.testing.assert_array_equal(rotvec_to_matrix(w), Rotation.from_rotvec(w).as_matrix())
    for v in w[:50]:
        np.testing.assert_array_equal(rotvec_to_matrix(v), Rotation.from_rotvec(v).as_matrix())


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-4, 1e-3, 0.02, 0.7, 2.0, 3.1])
def test_matrix_to_rotvec_is_scipys_to_the_bit(scale: float):
    rng = np.random.default_rng(6)
    for i, v in enumerate(rng.normal(size=(300, 3)) * scale):
        m = Rotation.from_rotvec(v).as_matrix()
        if i % 3 == 0:  # not quite orthogonal: projected first, as SciPy does
            m = m + rng.normal(size=(3, 3)) * 1e-9
        np.testing.assert_array_equal(matrix_to_rotvec(m), Rotation.from_matrix(m).as_rotvec())


def test_a_half_turn_and_the_identity():
    half = np.diag([1.0, -1.0, -1.0])  # pi about x
    np.testing.assert_allclose(matrix_to_rotvec(half), [np.pi, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(matrix_to_rotvec(np.eye(3)), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_reflections_and_bad_shapes_are_refused():
    with pytest.raises(InputError, match="positive determinant"):
        matrix_to_rotvec(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="shape"):
        matrix_to_rotvec(np.eye(4))
    with pytest.raises(InputError, match="shape"):
        rotvec_to_matrix(np.zeros(4))
