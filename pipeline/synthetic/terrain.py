"""The ground of the synthetic sites: LOLA LDEM_4 for the regional shape, procedural craters below.

LDEM_4 (``samples/terrain/ldem_4.img``, see its README) is sampled bilinearly, periodic in
longitude. Small-scale relief is a field of craters with a power-law cumulative size–frequency
distribution N(>D) = K·D^−2 (per km²), each a parabolic bowl with a raised rim whose ejecta blanket
falls off as (r/R)^−3, degraded by a random factor. Everything is deterministic for a seed.
"""
from dataclasses import dataclass
from functools import lru_cache
import hashlib
from pathlib import Path

import numpy as np

from pipeline.moon import LDEM_REFERENCE_KM
from pipeline.io.samples import SAMPLES

LDEM4_PATH = SAMPLES / "terrain" / "ldem_4.img"
LDEM4_SHA256 = "c04632eba6449af49e3108ed7c25b3b1c450600abd3690df4fc815853a1af476"
LDEM4_SHAPE = (720, 1440)
PIXELS_PER_DEG = 4


@lru_cache(maxsize=2)
def load_ldem4(path=LDEM4_PATH):
    """LDEM_4 radii (km), shape (720, 1440), row 0 at 90°N, column 0 at 0°E. Checks size and sha256."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) != 2 * LDEM4_SHAPE[0] * LDEM4_SHAPE[1]:
        raise ValueError(f"{path}: {len(raw)} bytes, expected {2 * LDEM4_SHAPE[0] * LDEM4_SHAPE[1]} (LDEM_4)")
    if hashlib.sha256(raw).hexdigest() != LDEM4_SHA256:
        raise ValueError(f"{path}: sha256 differs from the LDEM_4 product")
    dn = np.frombuffer(raw, "<i2").reshape(LDEM4_SHAPE)
    return LDEM_REFERENCE_KM + dn.astype(float) * 0.0005


def ldem4_grid():
    """Pixel-centre latitudes and east longitudes (degrees, 0..360) of LDEM_4 and the radii (km)."""
    lat = 90.0 - (np.arange(LDEM4_SHAPE[0]) + 0.5) / PIXELS_PER_DEG
    lon = (np.arange(LDEM4_SHAPE[1]) + 0.5) / PIXELS_PER_DEG
    return lat, lon, load_ldem4()


def ldem4_radius_km(lat_deg, lon_deg):
    """Bilinear LDEM_4 radius (km) at planetocentric latitude / east longitude (degrees)."""
    grid = load_ldem4()
    row = (90.0 - np.asarray(lat_deg, float)) * PIXELS_PER_DEG - 0.5
    col = np.mod(np.asarray(lon_deg, float), 360.0) * PIXELS_PER_DEG - 0.5
    row = np.clip(row, 0.0, LDEM4_SHAPE[0] - 1.000001)
    r0 = np.floor(row).astype(int)
    c0 = np.floor(col).astype(int)
    fr, fc = row - r0, col - c0
    c0m, c1m = np.mod(c0, LDEM4_SHAPE[1]), np.mod(c0 + 1, LDEM4_SHAPE[1])
    top = grid[r0, c0m] * (1 - fc) + grid[r0, c1m] * fc
    bot = grid[r0 + 1, c0m] * (1 - fc) + grid[r0 + 1, c1m] * fc
    return top * (1 - fr) + bot * fr


def ldem4_radius_grid_km(lat_deg, lon_deg):
    """:func:`ldem4_radius_km` on the grid ``lat_deg`` (rows) × ``lon_deg`` (columns), 1-D arrays.

    The same bilinear interpolation, separable on a grid: R = W_lat · G · W_lonᵀ with two weights
    per row of W (G the few LDEM_4 rows and columns the grid touches) — a matrix product instead
    of four gathers over the whole grid. Equal to :func:`ldem4_radius_km` to rounding (1e-9 km).
    """
    grid = load_ldem4()
    row = np.clip((90.0 - np.asarray(lat_deg, float)) * PIXELS_PER_DEG - 0.5, 0.0, LDEM4_SHAPE[0] - 1.000001)
    col = np.mod(np.asarray(lon_deg, float), 360.0) * PIXELS_PER_DEG - 0.5
    r0, c0 = np.floor(row).astype(int), np.floor(col).astype(int)
    fr, fc = row - r0, col - c0
    rows = np.unique(np.r_[r0, r0 + 1])
    cols = np.unique(np.r_[np.mod(c0, LDEM4_SHAPE[1]), np.mod(c0 + 1, LDEM4_SHAPE[1])])
    Wr = np.zeros((len(row), len(rows)))
    Wc = np.zeros((len(col), len(cols)))
    i, j = np.arange(len(row)), np.arange(len(col))
    np.add.at(Wr, (i, np.searchsorted(rows, r0)), 1 - fr)
    np.add.at(Wr, (i, np.searchsorted(rows, r0 + 1)), fr)
    np.add.at(Wc, (j, np.searchsorted(cols, np.mod(c0, LDEM4_SHAPE[1]))), 1 - fc)
    np.add.at(Wc, (j, np.searchsorted(cols, np.mod(c0 + 1, LDEM4_SHAPE[1]))), fc)
    G = np.asarray(grid[np.ix_(rows, cols)], float)
    return (Wr @ G) @ Wc.T


@dataclass(frozen=True)
class CraterField:
    """Craters of a site region: centres (lat, lon in degrees), diameters (km), degradation (0..1]."""

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    diameter_km: np.ndarray
    freshness: np.ndarray

    @classmethod
    def generate(cls, lat_range_deg, lon_range_deg, seed, density_1km_per_km2=0.01,
                 d_min_km=0.15, d_max_km=6.0, radius_km=1737.0):
        """Craters over a lat/lon box with N(>D) = K·D^−2 per km² (K = density of D > 1 km)."""
        rng = np.random.default_rng(seed)
        la0, la1 = lat_range_deg
        lo0, lo1 = lon_range_deg
        area = (np.radians(lo1 - lo0) * radius_km ** 2
                * abs(np.sin(np.radians(la1)) - np.sin(np.radians(la0))))
        n = rng.poisson(density_1km_per_km2 * area * (d_min_km ** -2 - d_max_km ** -2))
        u = rng.random(n)
        # inverse CDF of the truncated Pareto with index 2
        d = (d_min_km ** -2 - u * (d_min_km ** -2 - d_max_km ** -2)) ** -0.5
        lat = np.degrees(np.arcsin(rng.uniform(np.sin(np.radians(la0)), np.sin(np.radians(la1)), n)))
        lon = rng.uniform(lo0, lo1, n)
        fresh = rng.uniform(0.25, 1.0, n)
        return cls(lat, lon, d, fresh)

    def height_km(self, lat_deg, lon_deg, radius_km=1737.0):
        """Relief (km) of the crater field at the points.

        Only crater–point pairs within 4 crater radii contribute; they are found with KD-trees, one
        per factor-of-two class of diameters, so the work grows with the number of points, not with
        points × craters.
        """
        from scipy.spatial import cKDTree
        lat = np.asarray(lat_deg, float)
        lon = np.asarray(lon_deg, float)
        shape = lat.shape
        lat, lon = lat.ravel(), lon.ravel()
        out = np.zeros(lat.size)
        if self.diameter_km.size == 0 or lat.size == 0:
            return out.reshape(shape)
        k = np.radians(1.0) * radius_km
        c0 = np.cos(np.radians(np.mean(self.lat_deg)))
        # planar coordinates for the search; exact distances are computed per pair below
        pts = cKDTree(np.stack([lon * k * c0, lat * k], 1))
        cls = np.floor(np.log2(self.diameter_km / self.diameter_km.min())).astype(int)
        cos_spread = 1.0 + abs(np.cos(np.radians(lat)).max() - c0) / c0 + 0.01
        for c in np.unique(cls):
            sel = np.flatnonzero(cls == c)
            R = self.diameter_km[sel] / 2
            tree = cKDTree(np.stack([self.lon_deg[sel] * k * c0, self.lat_deg[sel] * k], 1))
            pairs = pts.sparse_distance_matrix(tree, 4.0 * R.max() * cos_spread, output_type="ndarray")
            if pairs.size == 0:
                continue
            i, j = pairs["i"], sel[pairs["j"]]
            dy = (lat[i] - self.lat_deg[j]) * k
            dx = (lon[i] - self.lon_deg[j]) * k * np.cos(np.radians(lat[i]))
            Rj = self.diameter_km[j] / 2
            rho = np.hypot(dx, dy) / Rj
            depth = 0.2 * self.diameter_km[j] * self.freshness[j]
            rim = 0.04 * self.diameter_km[j] * self.freshness[j]
            h = np.where(rho < 1.0, depth * (rho ** 2 - 1.0) + rim,
                         rim * np.clip(rho, 1.0, None) ** -3 * (rho < 4.0))
            out += np.bincount(i, h, minlength=lat.size)
        return out.reshape(shape)


def surface_radius_km(lat_deg, lon_deg, craters=None):
    """Radius (km) of the synthetic ground: LDEM_4 plus the crater relief, if any."""
    r = ldem4_radius_km(lat_deg, lon_deg)
    if craters is not None:
        r = r + craters.height_km(lat_deg, lon_deg)
    return r


def intersect_rays(origin_km, direction, craters=None, iterations=12, radius_fn=None):
    """First intersection of rays with the synthetic ground (selenographic, km).

    Fixed-point iteration on the surface radius: intersect the ray with the sphere of the current
    radius estimate, read the ground radius there, repeat. Converges for near-vertical rays over
    gentle slopes (the photographic geometry here); returns the points and the final mismatch (km).
    ``radius_fn(lat_deg, lon_deg)`` replaces :func:`surface_radius_km` as the ground when given
    (e.g. :func:`pipeline.synthetic.scene.drawn_radius_km`, the ground as the renderer draws it).
    """
    o = np.atleast_2d(np.asarray(origin_km, float))
    d = np.atleast_2d(np.asarray(direction, float))
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    r_est = np.full(o.shape[0], 1737.0)
    od = np.einsum("ij,ij->i", o, d)
    oo = np.einsum("ij,ij->i", o, o)
    for _ in range(iterations):
        disc = od ** 2 - (oo - r_est ** 2)
        t = -od - np.sqrt(np.maximum(disc, 0.0))
        p = o + t[:, None] * d
        lat = np.degrees(np.arcsin(p[:, 2] / np.linalg.norm(p, axis=1)))
        lon = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
        r_new = surface_radius_km(lat, lon, craters) if radius_fn is None else radius_fn(lat, lon)
        mismatch = np.abs(r_new - r_est)
        r_est = r_new
    return p, mismatch
