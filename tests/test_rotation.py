"""The one rotation builder (pipeline.geometry.rotation): orthogonality, the derivative against
finite differences, the sense, and the sign cases one by one (±0, ±π/2, ±π, large angles, NaN)."""
import numpy as np
import pytest

from pipeline.geometry.rotation import elementary


@pytest.mark.parametrize("axis", ["x", "y", "z"])
@pytest.mark.parametrize("sense", [1, -1])
def test_orthogonal_and_derivative(axis, sense):
    a = np.array([-2.9, -0.3, 0.0, 1e-9, 0.7, 3.1])
    R, dR = elementary(axis, a, sense)
    assert R.shape == dR.shape == (6, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-15)
    h = 1e-6
    fd = (elementary(axis, a + h, sense)[0] - elementary(axis, a - h, sense)[0]) / (2 * h)
    np.testing.assert_allclose(dR, fd, atol=1e-9)       # central difference: error ~ h²/6


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_sense_minus_is_the_rotation_by_minus_angle(axis):
    a = np.array([0.0, 0.25, -1.3, 2.0])
    np.testing.assert_array_equal(elementary(axis, a, -1)[0], elementary(axis, -a)[0])
    # its derivative with respect to the angle is minus the derivative at −angle
    np.testing.assert_array_equal(elementary(axis, a, -1)[1], -elementary(axis, -a)[1] + 0.0)


def test_signs_one_by_one():
    # a positive rotation about z turns the x axis towards +y in the passive sense: R e_y has +x
    R, _ = elementary("z", np.pi / 2)
    np.testing.assert_allclose(R @ [0, 1, 0], [1, 0, 0], atol=1e-16)
    R, _ = elementary("x", np.pi / 2)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 1, 0], atol=1e-16)
    R, _ = elementary("y", np.pi / 2)          # Kenefick's R₂: +s in the first row's z column
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-16)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 0, -1], atol=1e-16)
    for zero in (0.0, -0.0):                  # ±0: the identity, no −0 on the diagonal
        R, dR = elementary("y", zero)
        np.testing.assert_array_equal(R, np.eye(3))
        assert not np.signbit(np.diag(R)).any()
    # ±π: both the same half turn
    np.testing.assert_allclose(elementary("z", np.pi)[0], elementary("z", -np.pi)[0], atol=1e-15)
    np.testing.assert_allclose(elementary("x", 1e6 * 2 * np.pi)[0], np.eye(3), atol=1e-9)
    assert np.isnan(elementary("z", np.nan)[0][0, 0])
    with pytest.raises(ValueError):
        elementary("w", 0.0)
