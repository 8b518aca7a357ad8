"""Selenocentric coordinates and radius of every feature (Jones 1969, step 8; Fig. 9).

Each feature's coordinates are computed from every photograph it is on, r_ij = R_j + ρ_ij (eq. 3),
ρ_ij = −(H + B_z,0,j)(q_x, q_y, 1) (eq. 8) with H from eq. 12 using photograph j and the partner n
of the longest along-track base, and averaged. Two standard deviations of the mean radius are
given:

* ``sigma_mean_m`` — propagated from the error model (σ of every reading, σ of the exposure times,
  covariance of the attitude) through the same equations, with analytic partials. This is the one
  a χ² test of the radius errors against truth supports.
* ``sigma_sample_m`` — Jones' own: the scatter of the per-photograph radii over √m. It is an
  internal-consistency figure: with two photographs both give the same height, so it understates.
"""
from dataclasses import dataclass

import numpy as np

from .attitude import normal_coordinates
from .frames import latlon_radius


@dataclass
class FeatureRadii:
    feature: np.ndarray          # (n_feat,) feature index
    n_photos: np.ndarray
    xyz_km: np.ndarray           # (n_feat, 3) selenographic mean coordinates
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    radius_km: np.ndarray
    sigma_mean_m: np.ndarray
    sigma_sample_m: np.ndarray
    per_photo_xyz_km: np.ndarray  # (n_obs, 3) coordinates from each photograph
    sigma_site_mean_m: float = float("nan")   # σ of the mean radius over all features (error model)


def partner_photos(obs, geom):
    """For every reading, the reading of the same feature whose station is farthest along the track."""
    y = geom.position_km[obs.photo, 1]
    n = obs.feature.size
    starts = np.flatnonzero(np.r_[True, obs.feature[1:] != obs.feature[:-1]])
    counts = np.diff(np.r_[starts, n])
    partner = np.empty(n, int)
    for m in np.unique(counts):      # loop over multiplicities, not features
        fs = starts[counts == m]
        idx = fs[:, None] + np.arange(m)[None, :]          # (n_f, m)
        yy = y[idx]
        far = np.argmax(np.abs(yy[:, :, None] - yy[:, None, :]), axis=2)  # (n_f, m)
        partner[idx] = np.take_along_axis(idx, far, 1)
    return partner


def feature_coordinates(obs, geom, angles, r0_km, M, attitude_cov=None, sigma_time_s=0.0,
                        time_projector=None):
    """Mean selenographic coordinates of every feature with σ of the mean radius.

    Parameters
    ----------
    obs, geom : attitude.Observations, attitude.Geometry (stations at the corrected times)
    angles : ndarray (n_seq, 3)
    r0_km, M : datum position and selenographic → moon-stabilized rotation
    attitude_cov : ndarray (3·n_seq, 3·n_seq), optional
    sigma_time_s : float
        σ of the exposure times; with ``time_projector`` (the held part after a time correction)
        only that part is propagated.
    """
    q, dq_dang, dq_dab = normal_coordinates(obs, angles, geom)
    nb = partner_photos(obs, geom)
    pos = geom.position_km
    pj, pn = obs.photo, obs.photo[nb]
    qx, qy, qyn = q[:, 0], q[:, 1], q[nb, 1]
    Yj, Zj, Yn, Zn = pos[pj, 1], pos[pj, 2], pos[pn, 1], pos[pn, 2]
    D = qy - qyn
    H = -((Yn - Yj) + Zj * qy - Zn * qyn) / D
    hj, hn = H + Zj, H + Zn
    r_ms = pos[pj] - hj[:, None] * np.stack([qx, qy, np.ones_like(qx)], 1)
    xyz = r_ms @ M + r0_km

    starts = np.flatnonzero(np.r_[True, obs.feature[1:] != obs.feature[:-1]])
    counts = np.diff(np.r_[starts, obs.feature.size])
    mean = np.add.reduceat(xyz, starts, axis=0) / counts[:, None]
    lat, lon, rad = latlon_radius(mean)
    r_each = np.linalg.norm(xyz, axis=1)
    fmean_r = np.add.reduceat(r_each, starts) / counts
    dev2 = (r_each - np.repeat(fmean_r, counts)) ** 2
    sample = np.sqrt(np.add.reduceat(dev2, starts) / np.maximum(counts - 1, 1) / counts) * 1e3
    sample[counts < 2] = np.nan

    # propagation: ∂r̄/∂(local) of each per-photograph estimate, weighted 1/m
    u_ms = (mean / rad[:, None]) @ M.T                     # radial unit vector, moon-stabilized
    u = np.repeat(u_ms, counts, axis=0) / np.repeat(counts, counts)[:, None]
    s = u[:, 0] * qx + u[:, 1] * qy + u[:, 2]
    g_qx = -hj * u[:, 0]
    g_qy = -hj * u[:, 1] + s * hj / D
    g_qyn = -s * hn / D
    g_pos_j = np.stack([u[:, 0], u[:, 1] - s / D, u[:, 2] + s * qy / D - s], 1)
    g_pos_n = np.stack([np.zeros_like(s), s / D, -s * qyn / D], 1)

    n_obs = obs.a_mm.size
    g_ab = np.zeros((n_obs, 2))
    g_ab += g_qx[:, None] * dq_dab[:, 0] + g_qy[:, None] * dq_dab[:, 1]
    np.add.at(g_ab, nb, g_qyn[:, None] * dq_dab[nb, 1])
    var = np.add.reduceat((obs.sigma_mm[:, None] ** 2 * g_ab ** 2).sum(1), starts)
    # the site mean radius: average of the feature means, with the correlated parts kept together
    nf = starts.size
    var_site = float(np.sum(obs.sigma_mm[:, None] ** 2 * g_ab ** 2)) / nf ** 2

    if attitude_cov is not None and np.any(attitude_cov):
        n_seq = angles.shape[0]
        g_ang = np.zeros((n_obs, 3 * n_seq))
        seq = geom.sequence[obs.photo]
        d_own = g_qx[:, None] * dq_dang[:, 0] + g_qy[:, None] * dq_dang[:, 1]
        d_nb = g_qyn[:, None] * dq_dang[nb, 1]
        for k in range(n_seq):
            m = seq == k
            g_ang[m, 3 * k:3 * k + 3] += d_own[m]
            mn = seq[nb] == k
            g_ang[mn, 3 * k:3 * k + 3] += d_nb[mn]
        gf = np.add.reduceat(g_ang, starts, axis=0)
        var += np.einsum("fi,ij,fj->f", gf, attitude_cov, gf)
        gs = gf.mean(0)
        var_site += float(gs @ attitude_cov @ gs)

    if sigma_time_s > 0:
        n_ph = pos.shape[0]
        vel = geom.velocity_km_s
        gt = np.zeros((starts.size, n_ph))
        fidx = np.repeat(np.arange(starts.size), counts)
        np.add.at(gt, (fidx, pj), np.einsum("ni,ni->n", g_pos_j, vel[pj]))
        np.add.at(gt, (fidx, pn), np.einsum("ni,ni->n", g_pos_n, vel[pn]))
        St = np.eye(n_ph) if time_projector is None else time_projector
        var += sigma_time_s ** 2 * np.einsum("fi,ij,fj->f", gt, St, gt)
        gs = gt.mean(0)
        var_site += sigma_time_s ** 2 * float(gs @ St @ gs)

    return FeatureRadii(obs.feature[starts], counts, mean, lat, lon, rad, np.sqrt(var) * 1e3, sample, xyz,
                        np.sqrt(var_site) * 1e3)
