import numpy as np
import pytest

from contour.chart import scale_bar_m
from contour.depth import depth_matrix


def test_scale_bar_matches_jones():
    # Jones' charts: 10′ ≡ 5047 m on the 1735 km sphere
    assert scale_bar_m(1735.0) == pytest.approx(5047.0, abs=0.5)
    assert scale_bar_m(1737.4) == pytest.approx(scale_bar_m(1735.0) * 1737.4 / 1735.0, rel=1e-12)


def test_depth_matrix_reproduces_smooth_ground():
    rng = np.random.default_rng(0)
    lat, lon = rng.uniform(-1, 1, 400), rng.uniform(10, 13, 400)

    def ground(la, lo):   # km above 1735 km: a tilted plane with a broad dome
        return 1.0 + 0.2 * la - 0.1 * (lo - 11.5) + 0.3 * np.exp(-((la ** 2 + (lo - 11.5) ** 2) / 0.5))

    dm = depth_matrix(lat, lon, 1735.0 + ground(lat, lon), np.full(400, 5.0))
    assert dm.lat_deg[0] > dm.lat_deg[-1] and dm.lon_deg[0] < dm.lon_deg[-1]   # rows north to south
    LON, LAT = np.meshgrid(dm.lon_deg, dm.lat_deg)
    inside = ~dm.extrapolated & np.isfinite(dm.elevation_m)
    err = dm.elevation_m[inside] - ground(LAT[inside], LON[inside]) * 1e3
    assert np.sqrt(np.mean(err ** 2)) < 10.0            # metres, against a 5 m data σ
    assert np.isnan(dm.elevation_m).sum() > 0 or dm.extrapolated.any()


def test_depth_matrix_masks_far_cells():
    lat = np.r_[np.zeros(20), np.ones(20)]
    lon = np.r_[np.linspace(0, 0.3, 20), np.linspace(0, 0.3, 20)]
    dm = depth_matrix(lat, lon, np.full(40, 1736.0), pad_deg=0.4, max_extrapolation_deg=0.1)
    LON, LAT = np.meshgrid(dm.lon_deg, dm.lat_deg)
    far = np.abs(LAT - 0.5) < 0.3
    assert np.isnan(dm.elevation_m[far]).all()
