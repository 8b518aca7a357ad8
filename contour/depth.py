"""The depth matrix (Jones 1969, "Contour charts"; Osborn 1967).

Rows are lines of latitude, columns lines of longitude; the matrix is filled from the features'
elevations above a reference sphere by interpolation and extrapolation. Here: a thin-plate-spline
radial basis function (scipy) with smoothing set by the features' σ of the mean, evaluated on the
grid; cells farther than ``max_extrapolation_deg`` from every feature are left NaN (masked), so the
chart does not invent ground far from the data.
"""
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from pipeline.moon import JONES_REFERENCE_SPHERE_KM


@dataclass
class DepthMatrix:
    lat_deg: np.ndarray       # (rows,) descending: row 0 is the northern edge
    lon_deg: np.ndarray       # (cols,) ascending
    elevation_m: np.ndarray   # (rows, cols), NaN where not filled
    reference_km: float
    extrapolated: np.ndarray  # (rows, cols) bool: outside the convex hull of the features
    max_extrapolation_deg: float = 0.15   # cells farther than this from every feature are NaN


def depth_matrix(lat_deg, lon_deg, radius_km, sigma_m=None, reference_km=JONES_REFERENCE_SPHERE_KM, spacing_deg=1 / 60,
                 pad_deg=0.05, max_extrapolation_deg=0.15):
    """Fill the depth matrix from scattered feature radii.

    Parameters
    ----------
    lat_deg, lon_deg, radius_km : array_like
        Feature positions and radii.
    sigma_m : array_like, optional
        σ of each radius (m); sets the spline's smoothing (σ² relative to the data variance).
    reference_km : float
        Reference sphere (Jones: 1735.000 km).
    spacing_deg : float
        Grid spacing (default 1′).
    """
    lat, lon = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    elev = (np.asarray(radius_km, float) - reference_km) * 1e3
    lat_g = np.arange(lat.max() + pad_deg, lat.min() - pad_deg, -spacing_deg)
    lon_g = np.arange(lon.min() - pad_deg, lon.max() + pad_deg, spacing_deg)
    LON, LAT = np.meshgrid(lon_g, lat_g)
    # local equirectangular plane in km-like units so that the spline is isotropic on the ground
    c = np.cos(np.radians(lat.mean()))
    xy = np.stack([lon * c, lat], 1)
    grid = np.stack([LON.ravel() * c, LAT.ravel()], 1)
    smoothing = 0.0 if sigma_m is None else np.asarray(sigma_m, float) ** 2 / max(elev.var(), 1.0)
    rbf = RBFInterpolator(xy, elev, kernel="thin_plate_spline", smoothing=smoothing)
    z = np.full(grid.shape[0], np.nan)
    dist, _ = cKDTree(xy).query(grid)
    near = dist <= max_extrapolation_deg
    z[near] = rbf(grid[near])
    from scipy.spatial import Delaunay
    outside = Delaunay(xy).find_simplex(grid) < 0
    return DepthMatrix(lat_g, lon_g, z.reshape(LAT.shape), reference_km, outside.reshape(LAT.shape),
                       max_extrapolation_deg)
