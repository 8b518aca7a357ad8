import numpy as np
import pytest

from pipeline.synthetic.terrain import CraterField, intersect_rays, ldem4_radius_km, load_ldem4, surface_radius_km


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
    from pipeline.synthetic.terrain import ldem4_radius_grid_km, ldem4_radius_km
    lat = lat0 - np.arange(0, 0.3, 0.0013)
    lon = lon0 + np.arange(0, 0.5, 0.0017)
    lat = np.clip(lat, -90, 90)
    LON, LAT = np.meshgrid(lon, lat)
    assert np.abs(ldem4_radius_grid_km(lat, lon) - ldem4_radius_km(LAT, LON)).max() < 1e-9


def test_two_boxes_of_one_site_image_the_same_ground():
    """Photographs' ground grids share their nodes (one lattice of the step per site): two boxes
    that overlap give the same radius and brightness at every node they share (away from the
    boxes' edges, where the slopes are one-sided and a cast shadow's caster may lie outside),
    and each node's radius is the terrain's own."""
    from pipeline.synthetic.scene import build_ground
    craters = CraterField.generate([-0.1, 0.3], [20.0, 20.5], seed=4, density_1km_per_km2=0.05)
    kw = dict(craters=craters, seed=11, step_m=15.0, lat_ref_deg=0.1)
    boxes = [build_ground((0.0, 0.1), (20.10, 20.22), **kw),
             build_ground((0.031, 0.157), (20.1337, 20.26), **kw)]      # another phase of the box
    step = boxes[0].step_deg
    nodes = []
    for g in boxes:
        i = np.round(g.lat0_deg / step - np.arange(g.radius_km.shape[0])).astype(int)   # lat = i·step
        j = np.round(g.lon0_deg / step + np.arange(g.radius_km.shape[1])).astype(int)
        assert abs(g.lat0_deg / step - i[0]) < 1e-6 and abs(g.lon0_deg / step - j[0]) < 1e-6
        nodes.append((i, j))
    (i1, j1), (i2, j2) = nodes
    ii = np.intersect1d(i1[40:-40], i2[40:-40])           # 40 cells (600 m) in from both boxes' edges
    jj = np.intersect1d(j1[40:-40], j2[40:-40])
    assert ii.size * jj.size > 1000

    def at(g, i, j, field):
        return getattr(g, field)[np.ix_(np.searchsorted(-i, -ii), np.searchsorted(j, jj))]

    np.testing.assert_array_equal(at(boxes[0], i1, j1, "radius_km"), at(boxes[1], i2, j2, "radius_km"))
    b1, b2 = at(boxes[0], i1, j1, "brightness"), at(boxes[1], i2, j2, "brightness")
    # each box is normalised by its own 99.5th percentile and clipped at 1.2 of it (its exposure):
    # equal up to that one factor where neither is clipped
    lit = (b1 < 1.2) & (b2 < 1.2) & (b2 > 0)
    assert lit.mean() > 0.95
    gain = np.median(b1[lit] / b2[lit])
    np.testing.assert_allclose(b1[lit], gain * b2[lit], rtol=2e-6, atol=0)
    lat, lon = np.meshgrid(ii * step, jj * step, indexing="ij")
    # to the grid's float32 (half a unit in the last place at 1737 km: 6 cm)
    np.testing.assert_allclose(at(boxes[0], i1, j1, "radius_km"), surface_radius_km(lat, lon, craters),
                               rtol=0, atol=2048.0 * 2 ** -24 / 2 + 1e-9)


def test_ground_noise_is_the_lattice_interpolated():
    """At lattice nodes the field is the node's hashed value; between them it is OpenCV's bicubic
    (Keys, a = −0.75) of the same lattice, to the 1/32-cell quantisation of ``cv2.remap``; and it
    does not depend on the extent of the grid asked."""
    import cv2
    from pipeline.synthetic.scene import _hash_uniform, ground_noise
    cell, seed = 0.001, 17
    lat = np.arange(40, 10, -1) * cell                 # nodes (lat_ref 0: lon cells = lat cells)
    lon = np.arange(100, 160) * cell
    f = ground_noise(lat, lon, cell, seed, 0.0)
    I, J = np.meshgrid(np.arange(40, 10, -1), np.arange(100, 160), indexing="ij")
    np.testing.assert_allclose(f, (_hash_uniform(I, J, seed) - 0.5) * 2 * np.sqrt(3.0), rtol=0, atol=1e-6)
    lat2, lon2 = 0.0123 + np.arange(60) * 0.37 * cell, 0.1044 + np.arange(80) * 0.41 * cell
    g = ground_noise(lat2[::-1], lon2, cell, seed, 0.0)
    I, J = np.meshgrid(np.arange(0, 50), np.arange(90, 150), indexing="ij")
    lattice = ((_hash_uniform(I, J, seed) - 0.5) * 2 * np.sqrt(3.0)).astype(np.float32)
    mx, my = np.meshgrid((lon2 / cell - 90).astype(np.float32), (lat2[::-1] / cell).astype(np.float32))
    ref = cv2.remap(lattice, mx, my, cv2.INTER_CUBIC)
    # remap rounds a coordinate by up to 1/64 of a cell; the field's slope is at most about 3
    # per cell (unit variance, lattice values within ±√3): 0.05 at most, its rms well under half
    assert np.abs(g - ref).max() < 0.05 and np.sqrt(np.mean((g - ref) ** 2)) < 0.02
    np.testing.assert_array_equal(ground_noise(lat2[::-1][5:40], lon2[7:70], cell, seed, 0.0), g[5:40, 7:70])


def test_drawn_surface_is_the_renderers_lookup():
    """:func:`pipeline.synthetic.scene.drawn_radius_km` (float64 bilinear between the lattice's nodes) is the
    ground the renderer casts its rays on (``Ground.lookup`` of :func:`build_ground`'s grid): equal
    at the nodes to the terrain itself, and between them to the lookup's float32 (one unit in the
    last place at 1737 km, 0.12 m) plus ``cv2.remap``'s rounding of a position to 1/32 cell (the
    local slope times half of that, along each axis)."""
    from pipeline.synthetic.scene import build_ground, drawn_radius_km, lattice_step_deg
    craters = CraterField.generate([-0.1, 0.3], [20.0, 20.5], seed=4, density_1km_per_km2=0.05)
    g = build_ground((0.0, 0.1), (20.10, 20.22), craters=craters, seed=11, step_m=15.0, lat_ref_deg=0.1)
    step = lattice_step_deg(15.0)
    assert g.step_deg == step
    i = np.round(g.lat0_deg / step) - np.arange(g.radius_km.shape[0])
    j = np.round(g.lon0_deg / step) + np.arange(g.radius_km.shape[1])
    LAT, LON = np.meshgrid(i * step, j * step, indexing="ij")
    np.testing.assert_array_equal(drawn_radius_km(LAT, LON, craters), surface_radius_km(LAT, LON, craters))
    # every node, to the grid's edges, is the terrain's own (to float32: half a unit in the last
    # place at 1737 km, 6 cm) — the craters that lift an edge from outside the box included
    np.testing.assert_allclose(g.radius_km, surface_radius_km(LAT, LON, craters), rtol=0, atol=2 ** -14 + 1e-9)
    rng = np.random.default_rng(3)
    lat = rng.uniform(0.001, 0.099, 5000)
    lon = rng.uniform(20.101, 20.219, 5000)
    drawn = drawn_radius_km(lat, lon, craters)
    looked = g.lookup(lat, lon, g.radius_km).astype(np.float64)
    # the steepest of the cell's edges, km per km
    r = g.radius_km.astype(np.float64)
    col, row = (lon - g.lon0_deg) / step, (g.lat0_deg - lat) / step
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    cell_km = 15e-3
    slope = np.maximum.reduce([np.abs(r[r0, c0 + 1] - r[r0, c0]), np.abs(r[r0 + 1, c0 + 1] - r[r0 + 1, c0]),
                               np.abs(r[r0 + 1, c0] - r[r0, c0]), np.abs(r[r0 + 1, c0 + 1] - r[r0, c0 + 1])]) / cell_km
    bound = 2 * 2 ** -13 + 2 * slope * cell_km / 64
    assert np.all(np.abs(drawn - looked) <= bound)
    assert np.abs(drawn - looked).max() > 0          # float32 and the rounding are there: the bound is tight enough to see them
