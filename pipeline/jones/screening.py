"""Screening of the readings (Jones 1969, computational step 3).

Inconsistent readings are found from their reprojection residuals: each feature's position from a
least-squares intersection of all its rays is projected back into every photograph it is on and
compared with the (distortion-corrected) reading. (Not Jones' per-photograph coordinates: those use
a partner photograph's reading, so one bad reading would spread to its partners.) A per-photograph median is removed first — a wrong exposure time moves every image of a
photograph together, which is a base error for the time correction, not a bad reading. A reading
whose residual exceeds ``k`` robust standard deviations (and ``k`` of its own σ) is rejected, one per
feature per pass, and the attitude solved again. Every rejection is reported with its reason.
"""
import numpy as np

from pipeline.geometry.camera import image_vector, project, rotation
from pipeline.geometry.rays import ray_normals

RAYLEIGH_MEDIAN = 1.1774100225154747   # median of |N(0, I₂)|


def _rays(obs, geom, angles):
    s = geom.sequence[obs.photo]
    R = rotation(angles[s, 0], angles[s, 1], angles[s, 2])
    v = image_vector(obs.a_mm, obs.b_mm, geom.focal_mm)
    P, PS = ray_normals(np.einsum("nij,nj->ni", R, v), geom.position_km[obs.photo])
    return R, P, PS


def intersect(obs, geom, angles, leave_one_out=False):
    """Least-squares intersection of every feature's rays (moon-stabilized, km about the datum).

    Minimises the sum of squared perpendicular distances to the rays: per feature the 3×3 system
    Σ(I − ddᵀ) X = Σ(I − ddᵀ) S_j, solved for all features at once. With ``leave_one_out`` the
    point is, for every reading, the intersection of the *other* rays of its feature (NaN where
    fewer than two remain), so that a bad reading is judged against the good ones.
    """
    _, P, PS = _rays(obs, geom, angles)
    starts = np.flatnonzero(np.r_[True, obs.feature[1:] != obs.feature[:-1]])
    A = np.add.reduceat(P, starts, axis=0)
    b = np.add.reduceat(PS, starts, axis=0)
    if not leave_one_out:
        return np.linalg.solve(A, b[..., None])[..., 0]
    counts = np.diff(np.r_[starts, obs.feature.size])
    ok = counts[obs.feature] > 2
    out = np.full(PS.shape, np.nan)
    Ai = A[obs.feature[ok]] - P[ok]
    bi = b[obs.feature[ok]] - PS[ok]
    out[ok] = np.linalg.solve(Ai, bi[..., None])[..., 0]
    return out


def reprojection_residuals(obs, geom, angles, point_ms_km, per_reading=False):
    """Residual (mm, 2 per reading) of each reading against a point: its feature's (``point_ms_km``
    indexed by feature) or, with ``per_reading``, one point per reading."""
    s = geom.sequence[obs.photo]
    R = rotation(angles[s, 0], angles[s, 1], angles[s, 2])
    X = point_ms_km if per_reading else point_ms_km[obs.feature]
    rho = X - geom.position_km[obs.photo]
    a, b = project(rho, R, geom.focal_mm)
    return np.stack([obs.a_mm - a, obs.b_mm - b], 1)


def studentized_residuals(obs, geom, angles):
    """Residuals scaled by 1/√(1 − h) for their leverage h (Baarda's w-test statistic, in mm).

    With r the plain residual and d the deleted one (against the intersection of the feature's
    other readings), d = r/(1 − h), so r/√(1 − h) = √(r·d) component by component. A ray at the end
    of a strip has high leverage: its plain residual is small, its deleted residual large; this
    statistic weighs both. On features of two readings (nothing to judge against) it is r.
    """
    plain = reprojection_residuals(obs, geom, angles, intersect(obs, geom, angles))
    loo = reprojection_residuals(obs, geom, angles, intersect(obs, geom, angles, True), per_reading=True)
    loo = np.where(np.isfinite(loo), loo, plain)
    return np.sign(plain) * np.sqrt(np.clip(plain * loo, 0.0, None))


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
    worst = idx[first]
    # on two photographs the residual is shared equally: the bad one cannot be told, drop both
    starts = np.flatnonzero(np.r_[True, obs.feature[1:] != obs.feature[:-1]])
    counts = np.diff(np.r_[starts, obs.feature.size])
    m = counts[obs.feature[worst]]
    pair = worst[m == 2]
    partner = np.where(starts[obs.feature[pair]] == pair, pair + 1, pair - 1)
    return np.unique(np.r_[worst, partner]).astype(int), score
