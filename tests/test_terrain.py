import numpy as np
import pytest

from pipeline.terrain import CraterField, intersect_rays, ldem4_radius_km, load_ldem4, surface_radius_km


def test_ldem4_pixel_centres_and_wrap():
    g = load_ldem4()
    # a pixel centre reads back exactly; 360° east is 0°
    assert ldem4_radius_km(90 - 0.125, 0.125) == pytest.approx(g[0, 0])
    assert ldem4_radius_km(-0.375, 359.875) == pytest.approx(g[361, 1439])
    assert ldem4_radius_km(1.0, -10.0) == pytest.approx(ldem4_radius_km(1.0, 350.0))


def test_crater_field_kdtree_equals_brute_force():
    cf = CraterField.generate((-1.0, 0.5), (10.0, 12.0), seed=3)
    rng = np.random.default_rng(0)
    la, lo = rng.uniform(-1.0, 0.5, 3000), rng.uniform(10.0, 12.0, 3000)
    k = np.radians(1) * 1737.0
    dy = (la[:, None] - cf.lat_deg) * k
    dx = (lo[:, None] - cf.lon_deg) * k * np.cos(np.radians(la[:, None]))
    rho = np.hypot(dx, dy) / (cf.diameter_km / 2)
    d, r = 0.2 * cf.diameter_km * cf.freshness, 0.04 * cf.diameter_km * cf.freshness
    brute = np.where(rho < 1, d * (rho ** 2 - 1) + r, r * np.clip(rho, 1, None) ** -3 * (rho < 4)).sum(1)
    np.testing.assert_allclose(cf.height_km(la, lo), brute, atol=1e-12)


def test_crater_size_frequency_is_a_power_law():
    cf = CraterField.generate((-2.0, 2.0), (0.0, 4.0), seed=1, d_min_km=0.15, d_max_km=6.0)
    n1 = np.sum(cf.diameter_km > 0.3)
    n2 = np.sum(cf.diameter_km > 0.6)
    assert n1 / n2 == pytest.approx(4.0, rel=0.15)   # N(>D) ∝ D⁻²


def test_ray_intersection_lands_on_the_ground():
    cf = CraterField.generate((-0.5, 0.5), (-0.5, 0.5), seed=2)
    o = np.array([[1790.0, 0.0, 0.0]] * 50)
    rng = np.random.default_rng(1)
    d = np.stack([-np.ones(50), rng.uniform(-0.005, 0.005, 50), rng.uniform(-0.005, 0.005, 50)], 1)
    p, mismatch = intersect_rays(o, d, cf)
    lat = np.degrees(np.arcsin(p[:, 2] / np.linalg.norm(p, axis=1)))
    lon = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), surface_radius_km(lat, lon, cf), atol=1e-6)
    assert mismatch.max() < 1e-6


@pytest.mark.parametrize("lat0, lon0", [(0.8, 23.47), (-9.0, 359.8), (-9.0, -0.2), (89.99, 10.0), (-89.99, 180.0)])
def test_ldem4_grid_equals_the_pointwise_interpolation(lat0, lon0):
    """The separable grid form against the pointwise bilinear one, across the 0°/360° seam and at
    the poles (where the rows are clipped)."""
    from pipeline.terrain import ldem4_radius_grid_km, ldem4_radius_km
    lat = lat0 - np.arange(0, 0.3, 0.0013)
    lon = lon0 + np.arange(0, 0.5, 0.0017)
    lat = np.clip(lat, -90, 90)
    LON, LAT = np.meshgrid(lon, lat)
    assert np.abs(ldem4_radius_grid_km(lat, lon) - ldem4_radius_km(LAT, LON)).max() < 1e-9
