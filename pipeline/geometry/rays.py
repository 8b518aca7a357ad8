"""The least-squares intersection of rays, written once: the point X nearest (in the sum of
squared perpendicular distances) to rays from stations S_j along directions d_j solves

    Σ_j (I − d̂_j d̂_jᵀ) X = Σ_j (I − d̂_j d̂_jᵀ) S_j

per point. Jones' screening (:func:`pipeline.jones.screening.intersect`) and the bundle's start
points (:func:`pipeline.bundle.readings.intersect`) sum these terms over each point's rays; the
measuring's forward intersection weights each reading by its covariance instead
(:mod:`pipeline.geometry.site_geometry`).
"""
import numpy as np

__all__ = ["ray_normals"]


def ray_normals(direction, station_km):
    """Each ray's terms of the normal equations: P = I − d̂d̂ᵀ and P·S.

    Parameters
    ----------
    direction : (n, 3) ndarray
        The rays' directions, any length (normalised here, in place of a copy).
    station_km : (n, 3) ndarray
        Their stations, in the same frame.

    Returns
    -------
    P : (n, 3, 3) ndarray
        The projectors onto the planes normal to the rays.
    PS : (n, 3) ndarray
        P applied to the stations (km).
    """
    d = np.array(direction, float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return P, np.einsum("nij,nj->ni", P, station_km)
