"""Reference frames: selenographic (body-fixed) and Jones' moon-stabilized frame.

*Selenographic*: body-fixed, origin at the centre of mass, x toward 0° longitude on the equator,
z to the north pole. Latitudes and longitudes here are planetocentric, longitude east-positive in
(-180°, 180°].

*Moon-stabilized* (one per sequence, Jones 1969 "Definition of coordinate systems", fig. 1):
Z along the datum radius vector R0, outward; Y in the plane of motion, perpendicular to R0,
positive in the direction of motion; X = Y × Z. Base vectors B0j = M (Rj − R0).

All functions are exact to rounding; they are vectorised over leading axes.
"""
import numpy as np


def moon_stabilized_matrix(r0_km, v0_km_s):
    """Rotation matrix M, selenographic → moon-stabilized.

    Parameters
    ----------
    r0_km : array_like, shape (3,)
        Datum position (selenographic).
    v0_km_s : array_like, shape (3,)
        Datum velocity (selenographic, body-fixed); fixes the plane of motion.

    Returns
    -------
    M : ndarray, shape (3, 3)
        Rows are the X, Y, Z axes expressed in selenographic coordinates, so ``M @ v`` gives the
        moon-stabilized components of a selenographic vector ``v``.

    References
    ----------
    Jones 1969, "Moon-stabilized coordinate system" and fig. 1.
    """
    r0 = np.asarray(r0_km, float)
    v0 = np.asarray(v0_km_s, float)
    z = r0 / np.linalg.norm(r0)
    y = v0 - (v0 @ z) * z
    ny = np.linalg.norm(y)
    if not np.isfinite(ny) or ny == 0.0:
        raise ValueError("datum velocity is parallel to the datum radius vector: no plane of motion")
    y = y / ny
    x = np.cross(y, z)
    return np.vstack([x, y, z])


def latlon_radius(xyz_km):
    """Planetocentric latitude, east longitude (degrees) and radius (km) of selenographic points.

    Longitude is in (-180, 180]; at the poles it is that of ``atan2(y, x)`` (0 for x = y = 0).
    """
    p = np.asarray(xyz_km, float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r = np.sqrt(x * x + y * y + z * z)
    lat = np.degrees(np.arctan2(z, np.hypot(x, y)))
    lon = np.degrees(np.arctan2(y, x))
    lon = np.where(lon == -180.0, 180.0, lon)
    return lat, lon, r


def xyz_from_latlon(lat_deg, lon_deg, radius_km):
    """Selenographic rectangular coordinates (km) of planetocentric latitude, longitude, radius."""
    lat = np.radians(np.asarray(lat_deg, float))
    lon = np.radians(np.asarray(lon_deg, float))
    r = np.asarray(radius_km, float)
    c = np.cos(lat)
    return np.stack([r * c * np.cos(lon), r * c * np.sin(lon), r * np.sin(lat)], axis=-1)


def wrap_lon_deg(lon_deg):
    """Wrap longitudes to (-180, 180]; NaN stays NaN, ±inf become NaN."""
    lon = np.asarray(lon_deg, float)
    with np.errstate(invalid="ignore"):
        w = np.mod(lon + 180.0, 360.0) - 180.0
    return np.where(w == -180.0, 180.0, w)
