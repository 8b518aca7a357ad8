import numpy as np
import pytest

from pipeline.geometry.camera import Distortion, project, rotation, rotation_derivatives
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES
from pipeline.errors import InputError


def test_rotation_orthonormal():
    R = rotation(0.02, -0.03, 0.01)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("k", range(3))
def test_rotation_derivatives_vs_finite_differences(k):
    x = np.array([0.3, -0.2, 0.15])
    _, dR = rotation_derivatives(*x)
    h = 1e-6
    xp, xm = x.copy(), x.copy()
    xp[k] += h
    xm[k] -= h
    fd = (rotation(*xp) - rotation(*xm)) / (2 * h)
    np.testing.assert_allclose(dR[..., k], fd, atol=1e-9)


def test_project_inverts_rotation():
    R = rotation(0.01, 0.02, -0.005)
    v = np.array([12.0, -20.0, -80.0])
    rho = (R @ v) * 0.7          # any positive multiple along the ray
    a, b = project(rho, R, 80.0)
    assert a == pytest.approx(12.0, abs=1e-12) and b == pytest.approx(-20.0, abs=1e-12)


def test_kenefick_correction_formula():
    d = Distortion(k1=1e-6, k2=2e-10, k3=3e-14, p1=4e-6, p2=-5e-6)
    x, y = 10.0, -20.0
    r2 = x * x + y * y
    rad = 1e-6 * r2 + 2e-10 * r2 ** 2 + 3e-14 * r2 ** 3
    dx, dy = d.correction(x, y)
    assert dx == pytest.approx(x * rad + 4e-6 * (r2 + 2 * x * x) + 2 * -5e-6 * x * y, rel=1e-14)
    assert dy == pytest.approx(y * rad + 2 * 4e-6 * x * y + -5e-6 * (r2 + 2 * y * y), rel=1e-14)


def test_distort_inverts_undistort():
    cam = load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml")
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-27.5, 27.5, 1000), rng.uniform(-32.5, 32.5, 1000)
    am, bm = cam.distortion.distort(a, b)
    a2, b2 = cam.distortion.undistort(am, bm)
    np.testing.assert_allclose(a2, a, atol=1e-12)
    np.testing.assert_allclose(b2, b, atol=1e-12)
    assert np.max(np.hypot(am - a, bm - b)) > 5e-3   # the sample lens distorts by micrometres
    # the strongest lens accepted (MAX_DISTORTION_MM: 1 mm at the format's corner), its slope 0.07
    strong = Distortion(k1=1.0 / np.hypot(27.5, 32.5) ** 3, p1=1e-5)
    am, bm = strong.distort(a, b)
    assert 0.9 < np.max(np.hypot(am - a, bm - b)) < 1.1
    a2, b2 = strong.undistort(am, bm)
    np.testing.assert_allclose(a2, a, atol=1e-11)
    np.testing.assert_allclose(b2, b, atol=1e-11)


def test_distort_far_outside_the_format_is_nan_without_warnings():
    """A ground point another photograph sees nearly edge-on projects to hundreds of mm, where
    the fixed-point inverse diverges: NaN (it then fails every in-format test), no overflow
    warnings; the points on the film are untouched."""
    import warnings
    cam = load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml")
    a = np.array([0.0, 27.5, -27.5, 1e3, -1e5, 1e300, np.nan, np.inf])
    b = np.array([0.0, 32.5, 32.5, 1e3, 0.0, 0.0, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        am, bm = cam.distortion.distort(a, b)
    assert np.all(np.isfinite(am[:3])) and np.all(np.isfinite(bm[:3]))
    assert np.all(np.isnan(am[3:])) and np.all(np.isnan(bm[3:]))
    a2, b2 = cam.distortion.undistort(am[:3], bm[:3])
    np.testing.assert_allclose(a2, a[:3], atol=1e-12)
    np.testing.assert_allclose(b2, b[:3], atol=1e-12)


def test_camera_file_keys():
    cam = load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml")
    assert cam.focal_mm == 80.0 and cam.format_mm == (55.0, 65.0)
    table = cam.raw["sawteeth"]["table"]
    assert len(table) == 84
    nums = {int(n): (a, (b_a + b_b) / 2) for n, a, b_a, b_b in table}
    near = min(nums, key=lambda n: abs(nums[n][1]))
    assert near in (41, 42, 43, 44)
    assert all(nums[n][0] > 0 for n in nums if n % 2 == 0)   # even on the edge-data side (+a)


def test_camera_file_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('name = "x"\nfocal_mm = -80.0\nprincipal_point_mm = [0.0, 0.0]\nformat_mm = [55.0, 65.0]\n'
                 '[distortion]\nmodel = "brown"\n')
    with pytest.raises(InputError, match="focal_mm"):
        load_camera(p)
    p.write_text('name = "x"\nprincipal_point_mm = [0.0, 0.0]\nformat_mm = [55.0, 65.0]\n')
    with pytest.raises(InputError, match="missing key 'focal_mm'"):
        load_camera(p)
