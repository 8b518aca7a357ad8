"""Screening of the readings (Jones 1969, computational step 3).

Inconsistent readings are found from their reprojection residuals: each feature's mean position
is projected back into every photograph it is on and compared with the (distortion-corrected)
reading. A per-photograph median is removed first — a wrong exposure time moves every image of a
photograph together, which is a base error for the time correction, not a bad reading. A reading
whose residual exceeds ``k`` robust standard deviations (and ``k`` of its own σ) is rejected, one per
feature per pass, and the attitude solved again. Every rejection is reported with its reason.
"""
import numpy as np

from .camera import project, rotation

RAYLEIGH_MEDIAN = 1.1774100225154747   # median of |N(0, I₂)|


def reprojection_residuals(obs, geom, angles, mean_ms_km):
    """Residual (mm, 2 per reading) of each reading against its feature's mean position."""
    s = geom.sequence[obs.photo]
    R = rotation(angles[s, 0], angles[s, 1], angles[s, 2])
    rho = mean_ms_km[obs.feature] - geom.position_km[obs.photo]
    a, b = project(rho, R, geom.focal_mm)
    return np.stack([obs.a_mm - a, obs.b_mm - b], 1)


def flag_inconsistent(residual_mm, obs, k=5.0):
    """Indices of readings to reject (the worst of each feature over the threshold) and their scores.

    Returns
    -------
    reject : ndarray of int
    score : ndarray (n_obs,) — normalised residual in robust standard deviations
    """
    res = residual_mm.copy()
    for c in range(2):   # remove each photograph's common shift (a base / time error)
        med = np.zeros(obs.photo.max() + 1)
        for p in np.unique(obs.photo):
            med[p] = np.median(res[obs.photo == p, c])
        res[:, c] -= med[obs.photo]
    norm = np.linalg.norm(res, axis=1) / obs.sigma_mm
    scale = max(np.median(norm) / RAYLEIGH_MEDIAN, 1.0)
    score = norm / scale
    bad = score > k
    if not bad.any():
        return np.zeros(0, int), score
    idx = np.flatnonzero(bad)
    order = np.lexsort((-score[idx], obs.feature[idx]))
    idx = idx[order]
    first = np.r_[True, obs.feature[idx][1:] != obs.feature[idx][:-1]]
    return idx[first], score
