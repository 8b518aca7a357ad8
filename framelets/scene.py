"""The scene on the film, as arrays: a ground grid of radius and brightness, and its casting.

What the film half needs to image the ground, and no more: :class:`Ground` (a latitude–longitude
grid of radius and brightness, built by :mod:`pipeline.synthetic.scene` from the terrain, the craters and
the light) and :func:`cast`, which finds where rays meet it, given what the rays' geometry does
not change with height (computed by the geometry half, :func:`pipeline.synthetic.scene.ray_geometry`).
"""
from dataclasses import dataclass

import numpy as np

from framelets.edges import remap_points


@dataclass
class Ground:
    lat0_deg: float
    lon0_deg: float
    step_deg: float
    radius_km: np.ndarray     # (rows, cols), row 0 at lat0 (north edge), col 0 at lon0
    brightness: np.ndarray    # (rows, cols) float32, radiance factor on the positive
    median_radius_km: float = float("nan")   # the rays' first guess of the surface (one per photograph)

    def lookup(self, lat_deg, lon_deg, field):
        """Bilinear sample of a grid field at points (cv2.remap; float32 maps)."""
        return remap_points(field, (np.asarray(lon_deg) - self.lon0_deg) / self.step_deg,
                            (self.lat0_deg - np.asarray(lat_deg)) / self.step_deg)


def ground_points(ground, g, r0_km, iterations=4):
    """Latitude and longitude (deg) where the rays ``g`` (:func:`ray_geometry`, any shape) meet the
    height field.

    Fixed-point iteration on the radius: the distance beyond the r0 sphere is
    √(r0² − q) − √(r² − q), which moves latitude and longitude at their rates.
    """
    q = g["q"].astype(np.float64)
    s0 = np.sqrt(np.maximum(r0_km ** 2 - q, 0.0))
    r = np.full(q.shape, r0_km)
    for _ in range(iterations):
        dt = s0 - np.sqrt(np.maximum(r ** 2 - q, 0.0))
        lat = g["lat0"] + g["dlat"] * dt
        lon = g["lon0"] + g["dlon"] * dt
        r = ground.lookup(lat, lon, ground.radius_km).astype(np.float64)
    return lat, lon


def cast(ground, g, r0_km, iterations=4):
    """Brightness where the rays ``g`` meet the height field (:func:`ground_points`)."""
    lat, lon = ground_points(ground, g, r0_km, iterations)
    return ground.lookup(lat, lon, ground.brightness)
