"""Bundle model: Kenefick's orientation matrix and the observation equations' analytic Jacobians
against central differences (Kenefick 1971 eq. 1, eq. 2)."""
import numpy as np
import pytest

from pipeline.bundle.collinearity import evaluate
from pipeline.bundle.rotation import angles_of, looking_at, orientation, orientation_derivatives


def test_orientation_matches_kenefick_elements():
    phi, omega, kappa = 0.3, -0.2, 1.1
    T = orientation(phi, omega, kappa)
    cp, sp, cw, sw, ck, sk = np.cos(phi), np.sin(phi), np.cos(omega), np.sin(omega), np.cos(kappa), np.sin(kappa)
    expected = [[cp * ck, cw * sk - sw * sp * ck, sw * sk + cw * sp * ck],
                [-cp * sk, cw * ck + sw * sp * sk, sw * ck - cw * sp * sk],
                [-sp, -sw * cp, cw * cp]]
    np.testing.assert_allclose(T, expected, atol=1e-15)
    np.testing.assert_allclose(T @ T.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(angles_of(T), [phi, omega, kappa], atol=1e-14)


@pytest.mark.parametrize("k", range(3))
def test_orientation_derivatives_fd(k):
    a = np.array([0.3, -0.2, 1.1])
    _, dT = orientation_derivatives(*a)
    h = 1e-6
    ap, am = a.copy(), a.copy()
    ap[k] += h
    am[k] -= h
    np.testing.assert_allclose(dT[..., k], (orientation(*ap) - orientation(*am)) / (2 * h), atol=1e-9)


def test_looking_at_puts_target_on_axis():
    st = np.array([[90.0, 30.0, 108.5]])
    T = looking_at(st, np.zeros((1, 3)), 0.7)
    U = T[0] @ (np.zeros(3) - st[0])
    assert U[2] < 0 and abs(U[0]) < 1e-12 and abs(U[1]) < 1e-12


def _random_case(rng, n_obs=40):
    """Readings near the projections of their points: each point placed on the ray through a random
    position on its photograph's format, the reading 10 µm-ish off (the forward model needs points
    that image on the format)."""
    inner = np.array([0.012, -0.008, 80.3, 3e-6, -2e-9, 1e-12, 4e-6, -3e-6])
    ext = np.c_[rng.normal(0, 0.3, (4, 3)), rng.normal(0, 5, (4, 2)), 100 + rng.normal(0, 2, 4)]
    photo = rng.integers(0, 4, n_obs)
    point = np.arange(n_obs)
    T = orientation(ext[photo, 0], ext[photo, 1], ext[photo, 2])
    ray = np.einsum("nji,nj->ni", T, np.c_[rng.uniform(-25, 25, (n_obs, 2)), np.full(n_obs, -inner[2])])
    pts = ext[photo, 3:] + ((rng.normal(0, 1, n_obs) - ext[photo, 5]) / ray[:, 2])[:, None] * ray
    from pipeline.synthetic.precision import project
    xy = project(inner, ext, pts, photo, point)[0] + rng.normal(0, 0.01, (n_obs, 2))
    return inner, ext, pts, photo, point, xy


@pytest.mark.parametrize("model", ["forward", "kenefick"])
def test_jacobians_against_finite_differences(model):
    rng = np.random.default_rng(3)
    inner, ext, pts, photo, point, xy = _random_case(rng)

    def F_at(i, e, p):
        return evaluate(i, e, p, photo, point, xy, False, model=model)[0]

    F, Ji, Je, Jp, _ = evaluate(inner, ext, pts, photo, point, xy, model=model)
    # inner cone: each parameter stepped relative to its size (k3 multiplies r^6 ≈ 1e8)
    steps = np.array([1e-4, 1e-4, 1e-4, 1e-10, 1e-13, 1e-16, 1e-8, 1e-8])
    for k in range(8):
        ip, im = inner.copy(), inner.copy()
        ip[k] += steps[k]
        im[k] -= steps[k]
        fd = (F_at(ip, ext, pts) - F_at(im, ext, pts)) / (2 * steps[k])
        np.testing.assert_allclose(Ji[:, :, k], fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())
    for k in range(6):
        h = 1e-7 if k < 3 else 1e-6
        e = np.zeros((4, 6))
        e[:, k] = h
        fd = (F_at(inner, ext + e, pts) - F_at(inner, ext - e, pts)) / (2 * h)
        np.testing.assert_allclose(Je[:, :, k], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
    for k in range(3):
        e = np.zeros((n := len(pts), 3))
        e[:, k] = 1e-6
        fd = (F_at(inner, ext, pts + e) - F_at(inner, ext, pts - e)) / 2e-6
        np.testing.assert_allclose(Jp[:, :, k], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


def test_forward_residual_is_the_reading_minus_its_prediction():
    """The forward model's F is x − x_p − x̄ₚ, with x̄ₚ the exact inverse of the correction (the
    compiled Newton's method against the simulator's own inversion, :meth:`Distortion.distort`);
    to first order it is G⁻¹ times eq. 1 at the measured coordinates."""
    from pipeline.synthetic.precision import project
    from pipeline.geometry.camera import Distortion
    rng = np.random.default_rng(8)
    inner, ext, pts, photo, point, xy = _random_case(rng)
    exact = project(inner, ext, pts, photo, point)[0]
    F = evaluate(inner, ext, pts, photo, point, xy, False)[0]
    np.testing.assert_allclose(F, xy - exact, atol=1e-11)
    Fk = evaluate(inner, ext, pts, photo, point, xy, False, model="kenefick")[0]
    # G = ∂(x̄ + Δ)/∂x̄ at the readings, by central differences of the camera's own correction
    d = Distortion(*inner[3:])
    xb, yb, h = xy[:, 0] - inner[0], xy[:, 1] - inner[1], 1e-5

    def und(x, y):
        return np.stack(d.undistort(x, y), -1)

    gx = (und(xb + h, yb) - und(xb - h, yb)) / (2 * h)
    gy = (und(xb, yb + h) - und(xb, yb - h)) / (2 * h)
    gxx, gxy, gyy = gx[:, 0], gx[:, 1], gy[:, 1]
    GF = np.stack([gxx * F[:, 0] + gxy * F[:, 1], gxy * F[:, 0] + gyy * F[:, 1]], -1)
    # they differ in second order: ½|F|²·|∂²Δ| ≈ ½·(0.03 mm)²·6k₁r (r ≈ 35 mm) ≈ 3e-7 mm
    np.testing.assert_allclose(Fk, GF, atol=3e-7)
    assert np.abs(Fk - F).max() > 1e-6                       # and G ≠ I: the two forms differ
    # a reading far off any format: no prediction there; the fallback is finite
    far = xy.copy()
    far_inner = inner.copy()
    far_inner[3] = -1e-3                                                    # the polynomial turns at 18 mm
    Ff = evaluate(far_inner, ext, pts, photo, point, far, False)[0]
    assert np.isfinite(Ff).all()


def test_residual_vanishes_on_exact_projection():
    """Readings made by projecting and distorting (the inverse of eq. 1) satisfy F = 0."""
    from pipeline.synthetic.precision import project
    rng = np.random.default_rng(5)
    inner, ext, pts, photo, point, _ = _random_case(rng)
    xy, uz = project(inner, ext, pts, photo, point)
    assert np.all(uz < 0)
    for model in ("forward", "kenefick"):
        F = evaluate(inner, ext, pts, photo, point, xy, False, model=model)[0]
        assert np.abs(F).max() < 1e-10, model
    # a vertical photograph: a point at +X images at +x on the positive
    e0 = np.array([[0, 0, 0, 0, 0, 100.0]])
    xy0, _ = project(np.r_[0, 0, 100.0, np.zeros(5)], e0, np.array([[10.0, 0, 0]]), np.array([0]), np.array([0]))
    np.testing.assert_allclose(xy0, [[10.0, 0.0]], atol=1e-12)
