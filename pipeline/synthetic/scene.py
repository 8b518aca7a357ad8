"""The lunar scene of one photograph: a height field under the footprint, shaded at a low Sun.

The ground is LOLA LDEM_4 plus the site's crater field (:mod:`pipeline.synthetic.terrain`), sampled on a
latitude–longitude grid over the photograph's footprint (about 15 m per cell for the moderate-
resolution camera at 50 km). Brightness is the Lommel–Seeliger law of the incidence and emission
angles times an albedo with broad variations, a fine mottling and bright ejecta of fresh craters,
with cast shadows from a Sun due east or west (shadows run along rows of the grid, found by a
running maximum).

The albedo is a function of the ground, not of the photograph: :func:`ground_noise` draws its
values on a lattice fixed in latitude and longitude, seeded per site, so every photograph of a
site sees the same texture at the same place — as real film of one surface does, and as image
matching between photographs needs. The heights at the nodes are exactly LDEM_4 plus the crater
field, the truth every accuracy study intersects its rays with (no unrecorded roughness); between
the nodes the film half interpolates bilinearly (:func:`drawn_radius_km`), which departs from the
terrain by the chord of its curvature: at the 352 features measured on IP-5 (¼ scale, exact times)
by +0.13 m on average, 0.15 m RMS, 0.6 m at most, and the pointing RMS against either surface is
the same to 7 mm (``bench/measure_accuracy.py``, ``drawn_surface``).

The film half (:mod:`framelets.render`) images the result: it gets the :class:`framelets.scene.Ground`
arrays and a function of film points giving their rays (:func:`ray_geometry` bound to a station
and attitude), never this module.
"""
import numpy as np

from framelets.scene import Ground
from pipeline.geometry.camera import image_vector
from pipeline.synthetic.terrain import ldem4_radius_grid_km, surface_radius_km


def _hash_uniform(i, j, seed):
    """Uniform [0, 1) from integer lattice indices and a seed (splitmix64 finaliser, vectorised)."""
    with np.errstate(over="ignore"):
        z = (i.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
             ^ j.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
             ^ np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * np.uint64(0x165667B19E3779F9))
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def ground_noise(lat_deg, lon_deg, cell_deg, seed, lat_ref_deg):
    """Smooth zero-mean, unit-variance field on a grid of latitudes (descending) and longitudes.

    Values are drawn on the lattice (lat = i·cell, lon = j·cell / cos lat_ref) — the same lattice
    for every grid of the site — and interpolated bicubically, so the field at a ground point does
    not depend on which photograph's grid samples it. ``lat_deg`` (rows) and ``lon_deg`` (columns)
    are 1-D; the result has shape (len(lat_deg), len(lon_deg)).
    """
    cell_lon = cell_deg / np.cos(np.radians(lat_ref_deg))
    u = np.asarray(lon_deg, float) / cell_lon          # lattice column coordinate
    v = np.asarray(lat_deg, float) / cell_deg           # lattice row coordinate (ascending index)
    j0, j1 = int(np.floor(u.min())) - 2, int(np.ceil(u.max())) + 3
    i0, i1 = int(np.floor(v.min())) - 2, int(np.ceil(v.max())) + 3
    I, J = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
    # uniform on [−√3, √3): unit variance before interpolation
    lattice = (_hash_uniform(I, J, seed) - 0.5) * 2 * np.sqrt(3.0)
    # separable bicubic interpolation in float64: a node's value depends on its position alone,
    # not on where the box's lattice begins (float32 coordinates into cv2.remap, quantised to
    # 1/32 of a cell, made 0.3 % of the nodes of two boxes differ)
    return (_cubic_weights(v, i0, i1 - i0) @ lattice @ _cubic_weights(u, j0, j1 - j0).T).astype(np.float32)


def _cubic_weights(x, first, n, a=-0.75):
    """Sparse (len(x), n) weights of the cubic convolution kernel (Keys 1981, a = −0.75 as OpenCV's
    ``INTER_CUBIC``) sampling a lattice of nodes ``first … first + n − 1`` at coordinates ``x``."""
    from scipy.sparse import csr_matrix
    x = np.asarray(x, float)
    k0 = np.floor(x).astype(int)
    t = x - k0
    d = np.stack([1 + t, t, 1 - t, 2 - t], 1)                  # distances to nodes k0−1 … k0+2
    near = (a + 2) * d ** 3 - (a + 3) * d ** 2 + 1
    far = a * d ** 3 - 5 * a * d ** 2 + 8 * a * d - 4 * a
    w = np.where(d <= 1, near, far)
    cols = k0[:, None] + np.arange(-1, 3)[None] - first
    rows = np.repeat(np.arange(x.size), 4)
    return csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(x.size, n))


#: albedo mottling: (cell size in metres on the ground, relative amplitude), broad to fine. The
#: finest, about 3 ground cells, is the texture image matching locks onto.
ALBEDO_TEXTURE = ((6000.0, 0.12), (600.0, 0.05), (45.0, 0.10), (25.0, 0.06))


def lattice_step_deg(step_m=15.0, radius_ref_km=1737.0):
    """The site lattice's step (degrees of latitude and of longitude alike) for ``step_m``."""
    return float(np.degrees(step_m * 1e-3 / radius_ref_km))


def drawn_radius_km(lat_deg, lon_deg, craters, step_m=15.0, radius_ref_km=1737.0):
    """Radius (km) of the ground as the film half draws it: the terrain
    (:func:`pipeline.synthetic.terrain.surface_radius_km`) at the site lattice's nodes (lat = i·step,
    lon = j·step, as :func:`build_ground` lays them), bilinear between them
    (:meth:`framelets.scene.Ground.lookup`), in float64.

    The renderer's own lookup agrees with it to its float32 (0.12 mm in a radius of 1737 km is
    6 cm) and to ``cv2.remap``'s rounding of a position to 1/32 of a cell, which moves a radius
    by at most the slope times 1/64 of a cell (tested)."""
    step = lattice_step_deg(step_m, radius_ref_km)
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    i, j = np.floor(lat / step), np.floor(lon / step)
    fi, fj = lat / step - i, lon / step - j
    r = 0.0
    for di, wi in ((0, 1 - fi), (1, fi)):
        for dj, wj in ((0, 1 - fj), (1, fj)):
            r = r + wi * wj * surface_radius_km((i + di) * step, (j + dj) * step, craters)
    return r


def build_ground(lat_range, lon_range, craters, seed, step_m=15.0, sun_elevation_deg=18.0,
                 sun_from_east=True, radius_ref_km=1737.0, lat_ref_deg=0.0):
    """Height field and shaded brightness over a lat/lon box.

    ``seed`` and ``lat_ref_deg`` identify the site's albedo texture (:func:`ground_noise`); two
    boxes of one site with the same pair see the same ground: the nodes lie on one lattice of
    ``step_m`` (in latitude and longitude), so two boxes share every node they both cover.
    """
    step = lattice_step_deg(step_m, radius_ref_km)
    # nodes on the site's lattice (integer multiples of the step), whatever the box: the film half
    # interpolates between nodes, so boxes of one site with nodes in different places would
    # image the same ground differently (a rendering of each photograph's own grid phase, up to
    # a fraction of a cell in where a texture or shadow edge falls: metres at lunar scale)
    i_lo, i_hi = int(np.floor(lat_range[0] / step)), int(np.ceil(lat_range[1] / step))
    j_lo, j_hi = int(np.floor(lon_range[0] / step)), int(np.ceil(lon_range[1] / step))
    lat = np.arange(i_hi, i_lo - 1, -1) * step
    lon = np.arange(j_lo, j_hi + 1) * step
    # rows and columns broadcast instead of meshgrids: the box is millions of nodes, and on the
    # machines measured a full-size temporary's first touch of fresh memory cost more than its
    # arithmetic (a profile of one render: 5.5 s in one np.stack of the normals)
    cos_lat = np.cos(np.radians(lat))[:, None]
    r = ldem4_radius_grid_km(lat, lon)
    # craters rasterised in windows: each touches only a few radii around itself
    k = np.radians(1.0) * radius_ref_km
    albedo = np.ones(r.shape, np.float32)
    for octave, (cell_m, amplitude) in enumerate(ALBEDO_TEXTURE):
        albedo += amplitude * ground_noise(lat, lon, np.degrees(cell_m * 1e-3 / radius_ref_km),
                                           seed + 7919 * octave, lat_ref_deg)
    # every crater whose reach (4 radii, as in CraterField.height_km) meets the box: a crater
    # centred farther out than a fixed margin can still lift the box's edge by metres (a 6 km
    # crater's rim reaches 12 km), and the photograph next door, whose box holds it, would see it
    reach = 4 * craters.diameter_km / 2 / k
    reach_lon = reach / np.cos(np.radians(craters.lat_deg))
    inside = ((craters.lat_deg > lat[-1] - reach) & (craters.lat_deg < lat[0] + reach)
              & (craters.lon_deg > lon[0] - reach_lon) & (craters.lon_deg < lon[-1] + reach_lon))
    for la, lo, d, fr, ext, ext_lon in zip(craters.lat_deg[inside], craters.lon_deg[inside],
                                           craters.diameter_km[inside], craters.freshness[inside],
                                           reach[inside], reach_lon[inside]):
        R = d / 2
        r0, r1 = np.searchsorted(-lat, [-(la + ext), -(la - ext)])
        c0, c1 = np.searchsorted(lon, [lo - ext_lon, lo + ext_lon])
        if r1 <= r0 or c1 <= c0:
            continue
        dy = (lat[r0:r1, None] - la) * k
        dx = (lon[None, c0:c1] - lo) * k * np.cos(np.radians(la))
        rho = np.hypot(dx, dy) / R
        depth, rim = 0.2 * d * fr, 0.04 * d * fr
        r[r0:r1, c0:c1] += np.where(rho < 1.0, depth * (rho ** 2 - 1.0) + rim,
                                    rim * np.clip(rho, 1.0, None) ** -3 * (rho < 4.0))
        if fr > 0.8:   # fresh: bright ejecta
            albedo[r0:r1, c0:c1] *= 1.0 + 0.35 * (fr - 0.8) / 0.2 * np.exp(-np.clip(rho - 1, 0, None) * 1.5) * (rho < 4)
    # slopes (east, north) and Lommel–Seeliger shading with a Sun due east or west
    # the unit normal is (−∂r/∂e, −∂r/∂n, 1)/ν with ν = √(1 + ∂r/∂e² + ∂r/∂n²); the Sun lies in
    # the east–up plane, so μ₀ = n·s and μ = n_up need ν and ∂r/∂e alone (no normal array)
    dr_dn = np.gradient(r, axis=0)
    dr_dn /= step_m * 1e-3
    dr_de = np.gradient(r, axis=1)
    dr_de /= step_m * 1e-3 * cos_lat
    e = np.radians(sun_elevation_deg)
    s_east, s_up = (np.cos(e) if sun_from_east else -np.cos(e)), np.sin(e)
    mu = dr_dn ** 2
    mu += dr_de ** 2
    mu += 1.0
    np.sqrt(mu, out=mu)
    np.divide(1.0, mu, out=mu)                       # μ = 1/ν
    del dr_dn
    mu0 = dr_de
    mu0 *= -s_east
    mu0 += s_up
    mu0 *= mu
    np.clip(mu0, 0.0, None, out=mu0)
    bright = albedo * mu0 / (mu0 + mu)
    # cast shadows: lit if h − x·tan(e) is not exceeded by any point toward the Sun along the row
    x = np.arange(r.shape[1]) * step_m * 1e-3
    g = (r - radius_ref_km) - (x if sun_from_east else -x)[None, :] * np.tan(e) * cos_lat
    if sun_from_east:
        horizon = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]
        horizon = np.concatenate([horizon[:, 1:], np.full((r.shape[0], 1), -np.inf)], 1)
    else:
        horizon = np.maximum.accumulate(g, axis=1)
        horizon = np.concatenate([np.full((r.shape[0], 1), -np.inf), horizon[:, :-1]], 1)
    shadow = g < horizon
    bright = np.where(shadow, 0.04 * albedo * mu0 / (mu0 + mu + 1e-9) + 0.01, bright)
    return Ground(float(lat[0]), float(lon[0]), float(step), r.astype(np.float32),
                  (bright / np.percentile(bright, 99.5)).clip(0, 1.2).astype(np.float32),
                  float(np.median(r.astype(np.float32))))


def ray_geometry(station_km, rot_ms, M, camera, a_mm, b_mm, r0_km):
    """What the ground height does not change about the rays of film points (a, b):

    q = ``|o|²`` − (o·d)² (squared distance of the ray from the Moon's centre) and the latitude,
    longitude of the ray's point at radius r0 with their rates per km along the ray. Along a
    near-radial ray latitude and longitude change linearly with distance over the few kilometres
    of relief (second-order error about Δt²/2R < 2 m). All are smooth over the film, so a framelet
    evaluates them on a coarse grid and interpolates.
    """
    ai, bi = camera.distortion.undistort(a_mm, b_mm)
    v = image_vector(ai, bi, camera.focal_mm)
    d = (v @ rot_ms.T) @ M
    d /= np.sqrt(np.einsum("...i,...i->...", d, d))[..., None]
    o = np.asarray(station_km, float)
    od = d @ o
    q = o @ o - od ** 2

    def latlon(t):
        p = o + t[..., None] * d
        return (np.degrees(np.arctan2(p[..., 2], np.hypot(p[..., 0], p[..., 1]))),
                np.degrees(np.arctan2(p[..., 1], p[..., 0])))

    t0 = -od - np.sqrt(np.maximum(r0_km ** 2 - q, 0.0))
    lat0, lon0 = latlon(t0)
    lat1, lon1 = latlon(t0 + 1.0)
    return {"q": q, "lat0": lat0, "lon0": lon0, "dlat": lat1 - lat0, "dlon": lon1 - lon0}


