"""Every sign and wrap-around convention, one by one (in the manner of GeographicLib's test_sign)."""
import math

import numpy as np
import pytest

from pipeline.geometry.camera import jones_angles, jones_angles_jacobian, project, rotation, rotation_derivatives
from pipeline.geometry.frames import (latlon_radius, moon_stabilized_matrix, wrap_lon_deg, xyz_from_latlon)

F = 80.0


def test_zero_attitude_is_identity():
    assert np.array_equal(rotation(0.0, 0.0, 0.0), np.eye(3))
    assert np.array_equal(rotation(-0.0, -0.0, -0.0), np.eye(3))


def test_nadir_images_at_principal_point():
    a, b = project(np.array([0.0, 0.0, -50.0]), np.eye(3), F)
    assert a == 0.0 and b == 0.0


def test_positive_print_axes():
    # a feature ahead (+Y, direction of motion) images at +b; to the right (+X) at +a, on the positive
    a, b = project(np.array([0.0, 1.0, -50.0]), np.eye(3), F)
    assert b > 0 and a == 0
    a, b = project(np.array([1.0, 0.0, -50.0]), np.eye(3), F)
    assert a > 0 and b == 0


def test_swing_sense():
    # eq. 9: u = a cosθ + b sinθ — a point on +a, swung by +θ, moves toward −b in the normal frame
    ap = rotation(0.1, 0.0, 0.0) @ np.array([1.0, 0.0, -F])
    assert ap[0] == pytest.approx(math.cos(0.1)) and ap[1] == pytest.approx(-math.sin(0.1))


def test_tilt_sense():
    # eq. 9: b' = v cosτ + f' sinτ with f < 0: positive tilt moves the principal point toward −b'
    p = rotation(0.0, 0.01, 0.0) @ np.array([0.0, 0.0, -F])
    assert p[1] == pytest.approx(-F * math.sin(0.01)) and p[0] == 0.0


def test_roll_sense():
    # eq. 9: a' = u cosφ − f sinφ with f < 0: positive roll moves the principal point toward +a'
    p = rotation(0.0, 0.0, 0.01) @ np.array([0.0, 0.0, -F])
    assert p[0] == pytest.approx(F * math.sin(0.01)) and p[1] == 0.0


def test_order_of_application_theta_phi_tau():
    th, ta, ph = 0.3, 0.2, 0.1
    v = np.array([3.0, -7.0, -F])
    a, b, f = v
    u = a * math.cos(th) + b * math.sin(th)
    w = b * math.cos(th) - a * math.sin(th)
    ap = u * math.cos(ph) - f * math.sin(ph)
    zz = f * math.cos(ph) + u * math.sin(ph)
    bp = w * math.cos(ta) + zz * math.sin(ta)
    fp = zz * math.cos(ta) - w * math.sin(ta)
    np.testing.assert_allclose(rotation(th, ta, ph) @ v, [ap, bp, fp], rtol=0, atol=1e-12)
    # the other order gives a different answer: the two orders must not be confused
    assert not np.allclose(rotation(th, ta, ph) @ v, rotation(th, ph, ta) @ v)


@pytest.mark.parametrize("lon,expect", [(0.0, 0.0), (-0.0, 0.0), (180.0, 180.0), (-180.0, 180.0),
                                        (540.0, 180.0), (-540.0, 180.0), (360.0, 0.0), (190.0, -170.0),
                                        (-190.0, 170.0), (179.999, 179.999)])
def test_wrap_lon(lon, expect):
    assert wrap_lon_deg(lon) == pytest.approx(expect, abs=1e-12)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_wrap_lon_non_finite_is_nan(bad):
    assert math.isnan(wrap_lon_deg(bad))


@pytest.mark.parametrize("lon", [-180.0, -179.5, -90.0, -0.0, 0.0, 45.0, 90.0, 179.5, 180.0])
def test_latlon_roundtrip(lon):
    lat, lo, r = latlon_radius(xyz_from_latlon(12.5, lon, 1737.0))
    assert lat == pytest.approx(12.5, abs=1e-12) and r == pytest.approx(1737.0, rel=1e-15)
    assert wrap_lon_deg(lo - lon) == pytest.approx(0.0, abs=1e-9) or abs(abs(lo - lon) - 360) < 1e-9


def test_longitude_180_is_east_positive():
    _, lo, _ = latlon_radius(np.array([-1737.0, -0.0, 0.0]))
    assert lo == 180.0    # atan2(−0, −x) = −180 is folded to +180
    _, lo, _ = latlon_radius(np.array([-1737.0, 0.0, 0.0]))
    assert lo == 180.0


@pytest.mark.parametrize("z,lat", [(1.0, 90.0), (-1.0, -90.0), (0.0, 0.0), (-0.0, 0.0)])
def test_poles_and_equator(z, lat):
    la, lo, r = latlon_radius(np.array([0.0, 0.0, z]) if z else np.array([1.0, 0.0, z]))
    assert la == lat


def test_moon_stabilized_axes():
    r0 = np.array([1788.6865, -48.4444, 3.6554])
    v0 = np.array([0.0152789, 1.8681966, -0.4135784])
    M = moon_stabilized_matrix(r0, v0)
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(M) == pytest.approx(1.0)
    assert (M @ r0)[2] == pytest.approx(np.linalg.norm(r0))       # Z along R0, outward
    assert (M @ v0)[1] > 0 and abs((M @ v0)[0]) < 1e-12            # Y with the motion, X ⟂ plane
    np.testing.assert_allclose(np.cross(M[1], M[2]), M[0], atol=1e-15)   # X = Y × Z


def test_moon_stabilized_rejects_radial_velocity():
    with pytest.raises(ValueError, match="parallel"):
        moon_stabilized_matrix([1.0, 0.0, 0.0], [2.0, 0.0, 0.0])


@pytest.mark.parametrize("a, b", [(0.0, 0.0), (-0.0, 0.0), (12.5, -30.0), (-27.5, 32.5)])
def test_image_vector_is_a_b_minus_focal(a, b):
    """The camera frame's one convention: (a, b, −focal), the positive on the object side."""
    from pipeline.geometry.camera import image_vector, project
    v = image_vector(a, b, 80.0)
    assert v.shape == (3,) and v[2] == -80.0 and v[0] == a and v[1] == b
    assert np.copysign(1.0, v[0]) == np.copysign(1.0, a)          # −0 stays −0
    # and it is the inverse of project: the ray through (a, b) projects back onto (a, b)
    pa, pb = project(image_vector(a, b, 80.0) * 7.0, np.eye(3), 80.0)
    assert np.allclose([pa, pb], [a, b], atol=1e-12)
    assert image_vector(np.zeros((4, 2)), 1.0, 610.0).shape == (4, 2, 3)


# jones_angles: the inverse of rotation(θ, τ, φ), every sign and wrap-around case one by one
@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (-0.0, -0.0, -0.0), (0.02, -0.01, 0.003),
                                    (-0.02, 0.01, -0.003), (math.pi - 1e-9, 0.1, 0.2), (-math.pi + 1e-9, -0.1, 0.2),
                                    (1.0, math.pi - 1e-9, -0.5), (0.3, -math.pi + 1e-9, 0.5),
                                    (0.1, 0.2, math.pi / 2 - 1e-6), (0.1, 0.2, -math.pi / 2 + 1e-6)])
def test_jones_angles_round_trip(angles):
    got = jones_angles(rotation(*angles))
    assert np.allclose(got, angles, atol=1e-9 if abs(angles[2]) < 1.5 else 2e-6)


def test_jones_angles_signs_of_zero_and_pi():
    # zero is returned as +0 or −0 consistently with the matrix, never as ±π
    assert np.all(jones_angles(np.eye(3)) == 0.0)
    # θ = π is returned as +π (atan2's branch), not −π
    assert jones_angles(rotation(math.pi, 0.0, 0.0))[0] == pytest.approx(math.pi, abs=1e-15)
    # each angle alone: its own sign survives, the other two stay at 0
    for k in range(3):
        for s in (+1, -1):
            a = np.zeros(3)
            a[k] = s * 0.01
            got = jones_angles(rotation(*a))
            assert np.sign(got[k]) == s and np.allclose(np.delete(got, k), 0.0, atol=1e-15)


def test_jones_angles_gimbal_lock_keeps_the_matrix():
    # at φ = ±π/2 θ and τ are not separable: the angles returned still give the same matrix
    R = rotation(0.3, 0.2, math.pi / 2)
    assert np.allclose(rotation(*jones_angles(R)), R, atol=1e-12)


def test_jones_angles_nan_propagates():
    assert np.all(np.isnan(jones_angles(np.full((3, 3), np.nan))))


def test_jones_angles_jacobian_against_finite_differences():
    rng = np.random.default_rng(3)
    for a in rng.uniform(-0.4, 0.4, (5, 3)):
        R, dR = rotation_derivatives(*a)
        J = jones_angles_jacobian(R, dR)          # through R = R(θ, τ, φ): the identity
        assert np.allclose(J, np.eye(3), atol=1e-12)
        # a general parametrisation: R = R(a) · exp(q), q a small rotation vector
        h = 1e-6
        def f(q):
            K = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
            return jones_angles(R @ (np.eye(3) + K + K @ K / 2))
        Jfd = np.stack([(f(h * e) - f(-h * e)) / (2 * h) for e in np.eye(3)], -1)
        gens = [np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]]),
                np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]])]
        Ja = jones_angles_jacobian(R, np.stack([R @ g for g in gens], -1))
        assert np.allclose(Ja, Jfd, atol=1e-8)


def test_scan_level_images_convert_to_float16_as_numpy_does():
    """The measuring keeps its level images as float16, converted by OpenCV for speed
    (pipeline.measuring.measure._to_float16 / _to_float32): bit for bit numpy's astype, round to nearest even
    included, at ±0, a gray level, the halfway cases about 1, the subnormals, the largest float16
    and the first value past it, ±∞ and NaN; and back to float32 exactly."""
    from pipeline.measuring.measure import _to_float16, _to_float32
    x = np.array([[0.0, -0.0, 1.0, 1 / 255, 254 / 255, 1 + 2 ** -12, 1 + 3 * 2 ** -12, 6e-8, 3e-8, 1e-9,
                   65504.0, 65520.0, 1e6, -1e6, np.inf, -np.inf, np.nan]], np.float32)
    with np.errstate(over="ignore"):
        expect = x.astype(np.float16)
    got = _to_float16(x)
    assert got.dtype == np.float16 and got.shape == x.shape
    assert np.array_equal(got.view(np.uint16), expect.view(np.uint16))
    assert got[0, 5] == 1.0 and got[0, 6] == np.float16(1 + 2 ** -10)      # ties to even
    assert np.signbit(got[0, 1]) and got[0, 11] == np.inf                   # −0 kept; past 65504: ∞
    back = _to_float32(expect)
    assert back.dtype == np.float32 and np.array_equal(back, expect.astype(np.float32), equal_nan=True)
    # a framelet's worth of random gray levels, and a strided view
    rng = np.random.default_rng(0)
    img = rng.random((243, 421), dtype=np.float32)
    assert np.array_equal(_to_float16(img).view(np.uint16), img.astype(np.float16).view(np.uint16))
    assert np.array_equal(_to_float16(img[:, ::3]).view(np.uint16), img[:, ::3].astype(np.float16).view(np.uint16))


@pytest.mark.parametrize("direction", [1, -1])
def test_pixel_to_photo_affine_is_file_to_photo(direction):
    """The framelet's written-out affine equals its canonical map (a reversed sweep mirrors u
    about the file's last column) at the corners and centre of the file, both sweep senses."""
    from framelets.photo import FrameletSolution
    sol = FrameletSolution(3, "f.png", direction, (240, 4200), np.array([0.0125, -0.0003, 2e-4, 1.7, -12.4]),
                           np.array([2099.5, 119.5]))
    uv = np.array([[0.0, 0.0], [4199.0, 0.0], [0.0, 239.0], [4199.0, 239.0], [1234.5, 77.25]])
    P = sol.pixel_to_photo_affine()
    np.testing.assert_allclose(uv @ P[:, :2].T + P[:, 2], sol.file_to_photo(uv), rtol=0, atol=1e-12)
    # the u axis runs toward +a on a forward sweep and toward −a on a reversed one
    assert np.sign(P[0, 0]) == direction
