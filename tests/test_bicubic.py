"""The compiled bicubic evaluator against scipy's RectBivariateSpline.ev (FITPACK) on its own
knots and coefficients: values and both partials, inside, on the boundary and outside (where
FITPACK clamps the argument), on grids down to the smallest a cubic spline has."""
import numpy as np
import pytest
from scipy.interpolate import RectBivariateSpline

from framelets.bicubic import bicubic_eval


@pytest.mark.parametrize("shape", [(4, 4), (5, 9), (40, 37), (12, 60)])
def test_bicubic_eval_is_fitpack(shape):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    img = rng.random(shape) * 255.0
    v0, u0 = 10.0, 5.0
    s = RectBivariateSpline(v0 + np.arange(shape[0]), u0 + np.arange(shape[1]), img, kx=3, ky=3, s=0)
    tv, tu = s.get_knots()
    v = np.r_[rng.uniform(v0 - 3, v0 + shape[0] + 2, 2000), v0, v0 + shape[0] - 1, v0 + 1.0]
    u = np.r_[rng.uniform(u0 - 3, u0 + shape[1] + 2, 2000), u0, u0 + shape[1] - 1, u0 + 2.0]
    f, fv, fu = bicubic_eval(tv, tu, s.get_coeffs(), v, u)
    scale = np.abs(img).max()
    assert np.allclose(f, s.ev(v, u), rtol=0, atol=1e-12 * scale)
    assert np.allclose(fv, s.ev(v, u, dx=1), rtol=0, atol=1e-12 * scale)
    assert np.allclose(fu, s.ev(v, u, dy=1), rtol=0, atol=1e-12 * scale)
    # an interpolating spline: the grid's own values at its nodes
    V, U = np.meshgrid(v0 + np.arange(shape[0]), u0 + np.arange(shape[1]), indexing="ij")
    g, _, _ = bicubic_eval(tv, tu, s.get_coeffs(), V.ravel(), U.ravel())
    assert np.allclose(g, img.ravel(), atol=1e-9 * scale)
