import matplotlib
import matplotlib.pyplot as plt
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


def test_geotiff_reads_back_in_a_gis(tmp_path):
    """Heights above the CRS sphere, unit, description, compression, tiles, overviews: as rasterio reads them."""
    import rasterio
    from pyproj import CRS
    from contour.chart import write_geotiff
    from contour.depth import DepthMatrix
    lat_deg = np.linspace(3.0, -3.0, 301)                       # rows north to south, as depth_matrix
    lon_deg = np.linspace(10.0, 16.0, 321)
    elev = 1000.0 + 100.0 * lat_deg[:, None] + 0.0 * lon_deg
    elev[:20, :20] = np.nan                                      # a masked corner
    dm = DepthMatrix(lat_deg, lon_deg, elev, 1735.0, np.zeros(elev.shape, bool))
    write_geotiff(dm, tmp_path / "d.tif")
    with rasterio.open(tmp_path / "d.tif") as ds:
        h = ds.read(1)
        assert ds.units == ("m",) and "IAU 2015 lunar sphere" in ds.descriptions[0]
        assert ds.compression.value == "DEFLATE" and ds.block_shapes[0] == (256, 256) and ds.overviews(1)
        tags = ds.tags()
        assert tags["crs_code"] == "IAU_2015:30100" and tags["chart_reference_km"] == "1735.000"
        crs = CRS.from_wkt(ds.crs.to_wkt())
        assert crs.ellipsoid.semi_major_metre == pytest.approx(1737400.0)
        assert "Moon" in crs.name or "Moon" in crs.datum.name
        # the same ground: height above 1737.4 km = elevation above 1735 km − 2400 m
        ok = np.isfinite(h)
        assert np.allclose(h[ok], dm.elevation_m[ok] - 2400.0, atol=1e-2)
        assert float(tags["add_to_get_height_above_chart_reference_m"]) == pytest.approx(2400.0)
        # a pixel's centre lies where the depth matrix puts it
        x, y = ds.xy(0, 0)
        assert (x, y) == (pytest.approx(dm.lon_deg[0]), pytest.approx(dm.lat_deg[0]))


def test_view3d_local_coordinates_signs_and_wrap():
    from contour.view3d import local_xyz_km
    k = np.radians(1.0) * 1735.0
    x, y, z = local_xyz_km([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 100.0], 0.0, 0.0, 1735.0, 10.0)
    np.testing.assert_allclose(x, [k, 0.0, 0.0], atol=1e-12)          # east is +x
    np.testing.assert_allclose(y, [0.0, k, 0.0], atol=1e-12)          # north is +y
    np.testing.assert_allclose(z, [0.0, 0.0, 1.0])                    # 100 m × 10 = 1 km up
    # across the antimeridian: 179.9°E and −179.9° are 0.2° apart, not 359.8°
    x, _, _ = local_xyz_km([0.0, 0.0], [179.9, -179.9], [0.0, 0.0], 0.0, 180.0, 1735.0, 1.0)
    np.testing.assert_allclose(x, [-0.1 * k, 0.1 * k], rtol=1e-9)
    x, _, _ = local_xyz_km([60.0], [1.0], [0.0], 60.0, 0.0, 1735.0, 1.0)
    np.testing.assert_allclose(x, [0.5 * k], rtol=1e-12)               # cos 60° shrinks the east


def test_view3d_renders_the_surface_and_features(tmp_path):
    """Off-screen pyvista: a PNG that decodes, with the surface coloured by elevation and the
    features in red; the cells left NaN by the depth matrix are not drawn."""
    import cv2
    from contour.depth import depth_matrix
    from contour.view3d import site_view_3d
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(-0.2, 0.2, 60), rng.uniform(10.0, 10.6, 60)
    radius = 1735.0 + 1e-3 * (200 * np.sin(8 * lon) + 50 * lat)
    dm = depth_matrix(lat, lon, radius, np.full(60, 20.0), 1735.0)
    assert np.isnan(dm.elevation_m).any()
    p = site_view_3d(dm, lat, lon, radius, tmp_path / "v.png", title="test")
    img = cv2.imread(str(p))
    assert img is not None and img.shape[:2] == (800, 1200)
    b, g, r = (img[..., i].astype(int) for i in range(3))
    assert ((r > 150) & (g < 60) & (b < 60)).sum() > 100              # the red features
    assert (np.abs(r - g) + np.abs(g - b) > 60).mean() > 0.05           # a coloured surface, not a blank page


@pytest.mark.parametrize("site", ["IP-5", "IP-9.2"])
def test_every_text_of_the_chart_lies_inside_the_figure(sites, site):
    """Titles, labels and the legend are drawn whole: none runs past the figure's edge (the
    map-accuracy statement once did, on the long narrow IP-5 chart)."""
    from contour.chart import chart_figure
    fig, _ = chart_figure(sites.reduction(site, exact=True))
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    hidden = set()                    # tick labels beyond the axes' limits are not drawn
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            hidden |= {id(x) for tk in axis.get_major_ticks() if not lo <= tk.get_loc() <= hi
                       for x in (tk.label1, tk.label2)}
    texts = [t for t in fig.findobj(matplotlib.text.Text)
             if t.get_visible() and t.get_text().strip() and id(t) not in hidden]
    assert len(texts) > 10
    for t in texts:
        b = t.get_window_extent(r)
        assert b.x0 >= -1 and b.x1 <= W + 1 and b.y0 >= -1 and b.y1 <= H + 1, (t.get_text()[:60], b)
    plt.close(fig)
