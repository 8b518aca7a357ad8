import numpy as np
import pytest

from pipeline.geometry.figure import SURFACES, fit_surface, mean_radius, surface_residuals
from pipeline.geometry.frames import xyz_from_latlon
from pipeline.synthetic.terrain import ldem4_grid


def _points(rng, n=3000, axes=(1736.589, 1734.213, 1735.0), centre=(0.0, 0.0, 0.0), noise_km=0.3,
            lat=(-60, 60), lon=(-180, 180)):
    u = xyz_from_latlon(rng.uniform(*lat, n), rng.uniform(*lon, n), 1.0)
    A = np.array(axes)
    rho = (u ** 2 / A ** 2).sum(1) ** -0.5 + rng.normal(0, noise_km, n)
    return u * rho[:, None] + np.array(centre)


def test_surface_partials_vs_finite_differences():
    rng = np.random.default_rng(1)
    p = _points(rng, 50)
    axes, centre = np.array([1736.0, 1735.0, 1734.0]), np.array([0.3, -0.2, 0.1])
    _, da, dc = surface_residuals(p, axes, centre)
    h = 1e-5
    atol = 4 * np.finfo(float).eps * 1737.0 / h   # roundoff of the central difference
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (surface_residuals(p, axes + e, centre, False)[0] - surface_residuals(p, axes - e, centre, False)[0]) / (2 * h)
        np.testing.assert_allclose(da[:, k], fd, rtol=1e-6, atol=atol)
        fd = (surface_residuals(p, axes, centre + e, False)[0] - surface_residuals(p, axes, centre - e, False)[0]) / (2 * h)
        np.testing.assert_allclose(dc[:, k], fd, rtol=1e-6, atol=atol)


def test_triaxial_free_centre_recovers_truth_within_errors():
    rng = np.random.default_rng(2)
    truth_axes, truth_c = (1738.1, 1737.2, 1736.0), (1.0, -0.5, 0.3)
    f = fit_surface(_points(rng, axes=truth_axes, centre=truth_c), "triaxial", free_centre=True)
    for k, key in enumerate(("a_km", "b_km", "c_km")):
        assert abs(f.axes_km[k] - truth_axes[k]) < 3 * f.sigma[key]
    for k in range(3):
        assert abs(f.centre_km[k] - truth_c[k]) < 3 * f.sigma["centre_km"][k]
    assert f.rms_m == pytest.approx(300, rel=0.1)


@pytest.mark.parametrize("surface", SURFACES)
def test_every_surface_on_its_own_shape(surface):
    rng = np.random.default_rng(3)
    shapes = {"sphere": (1737.0,) * 3, "ellipse": (1737.5, 1736.5, 1737.0),
              "spheroid": (1738.0, 1738.0, 1736.0), "triaxial": (1738.0, 1737.0, 1736.0)}
    f = fit_surface(_points(rng, axes=shapes[surface]), surface)
    for k, key in enumerate(("a_km", "b_km", "c_km")):
        assert abs(f.axes_km[k] - shapes[surface][k]) < 3 * f.sigma[key] + 1e-9


def test_weighted_and_robust_fits():
    rng = np.random.default_rng(4)
    p = _points(rng, axes=(1737.0,) * 3, noise_km=0.1)
    p[:60] *= 1.003   # 5 km mountains on 2 % of the points
    plain = fit_surface(p, "sphere")
    robust = fit_surface(p, "sphere", robust=True)
    assert abs(robust.axes_km[0] - 1737.0) < abs(plain.axes_km[0] - 1737.0) / 5
    sig = np.full(len(p), 100.0)
    sig[:60] = 1e5
    weighted = fit_surface(p, "sphere", sigma_m=sig)
    assert abs(weighted.axes_km[0] - 1737.0) < 3 * weighted.sigma["a_km"]


def test_ldem4_area_weighted_mean_radius():
    """Points sampled from the whole LDEM_4 grid: 1737.151 ± 0.01 km (published LOLA mean)."""
    lat, lon, r = ldem4_grid()
    w = np.broadcast_to(np.cos(np.radians(lat))[:, None], r.shape)
    m, sm = mean_radius(r.ravel(), w.ravel())
    assert m == pytest.approx(1737.151, abs=0.01)
    # every 4th point in each direction: the same within 0.01 km
    m4, _ = mean_radius(r[::4, ::4].ravel(), w[::4, ::4].ravel())
    assert m4 == pytest.approx(1737.151, abs=0.01)


def test_ldem4_sphere_fit_equals_mean_for_uniform_area():
    lat, lon, r = ldem4_grid()
    keep = np.random.default_rng(5).random(r.shape) < np.cos(np.radians(lat))[:, None] * 0.05
    LON, LAT = np.meshgrid(lon, lat)
    p = xyz_from_latlon(LAT[keep], LON[keep], r[keep])
    f = fit_surface(p, "sphere")
    assert f.axes_km[0] == pytest.approx(1737.151, abs=0.05)


def test_all_sites_ellipse_agrees_with_truth(sites):
    """Equatorial ellipse over every site's features against the same fit of the true positions."""
    from pipeline.io.samples import sample_sites
    est, tru = [], []
    for s in sample_sites():
        red, truth = sites.reduction(s, exact=True), sites.truth(s, exact=True)
        est.append(red.radii.xyz_km)
        tru.append(np.array([[truth["features"][f][k] for k in ("x_km", "y_km", "z_km")] for f in red.feature_ids]))
    fe, ft = fit_surface(np.vstack(est), "ellipse"), fit_surface(np.vstack(tru), "ellipse")
    for k, key in enumerate(("a_km", "b_km")):
        assert abs(fe.axes_km[k] - ft.axes_km[k]) < fe.sigma[key], (key, fe.axes_km[k], ft.axes_km[k])
    # and the mean radius over all sites within 20 m of the truth
    re, rt = np.linalg.norm(np.vstack(est), axis=1), np.linalg.norm(np.vstack(tru), axis=1)
    assert abs(re.mean() - rt.mean()) * 1e3 < 20


def test_polar_axis_from_equatorial_data_is_reported_undetermined():
    """Near-equatorial features (|lat| ≤ 5°, as Jones' sites) cannot determine c: say so, not a number."""
    from pipeline.geometry.figure import fit_surface
    rng = np.random.default_rng(3)
    n = 400
    lat, lon = np.radians(rng.uniform(-5, 5, n)), np.radians(rng.uniform(-60, 60, n))
    u = np.c_[np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)]
    a, b = 1738.0, 1737.0
    c = (a + b) / 2          # the ellipse model ties c so: exact for it
    rho = (u[:, 0] ** 2 / a ** 2 + u[:, 1] ** 2 / b ** 2 + u[:, 2] ** 2 / c ** 2) ** -0.5
    p = u * (rho + rng.normal(0, 0.3, n))[:, None]
    sph = fit_surface(p, "spheroid")
    assert "c_km" in sph.undetermined and sph.sigma["c_km"] is None
    assert sph.sigma["a_km"] is not None and "a_km" not in sph.undetermined
    tri = fit_surface(p, "triaxial", free_centre=True)
    assert not tri.document()["determined"] and "c_km" in tri.undetermined
    # the equatorial ellipse is determined, and its axes are right within 3σ
    ell = fit_surface(p, "ellipse")
    assert ell.document()["determined"]
    assert abs(ell.axes_km[0] - a) < 3 * ell.sigma["a_km"] and abs(ell.axes_km[1] - b) < 3 * ell.sigma["b_km"]
