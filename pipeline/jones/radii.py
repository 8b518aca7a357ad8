"""Selenocentric coordinates and radius of every feature (Jones 1969, step 8; Fig. 9).

Each feature's coordinates are computed from every photograph it is on, r_ij = R_j + ρ_ij (eq. 3),
ρ_ij = −(H + B_z,0,j)(q_x, q_y, 1) (eq. 8) with H from eq. 12 using photograph j and the partner n
of the longest along-track base, and averaged. Two standard deviations of the mean radius are
given:

* ``sigma_mean_m`` — propagated from the error model (σ of every reading, σ of the exposure times)
  through the same equations and through the attitude solution itself (its sensitivities to the
  readings and to the times: a feature's own readings are part of the attitude and of the time
  corrections, and a time error the correction takes out moves no feature), with analytic
  partials. Much of it is common to the site's features; the full covariance D + U Q Uᵀ is kept
  (:meth:`FeatureRadii.chi2`). Against the truth of the six sample sites, χ²/n with the full
  covariance is 0.80–1.16 on truncated times (0.82–1.15 exact), within 3√(2/n) of 1; feature by
  feature against ``sigma_mean_m`` alone it is 0.12–1.33 on truncated times, since the common
  part — mostly the times the correction cannot see — is realised once per site.
* ``sigma_sample_m`` — Jones' own: the scatter of the per-photograph radii over √m. It is an
  internal-consistency figure: with two photographs both give the same height, so it understates.
"""
from dataclasses import dataclass

import numpy as np

from pipeline.jones.attitude import normal_coordinates
from pipeline.geometry.frames import latlon_radius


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
    sigma_independent_m: np.ndarray = None   # σ of each mean radius from its own readings alone
    common_m: np.ndarray = None               # (n_feat, k) U, and Q (k, k): the part common to
    common_q: np.ndarray = None               # the features has covariance U Q Uᵀ (m²)

    def chi2(self, error_m):
        """χ² of radius errors against their full covariance D + U Q Uᵀ (Woodbury).

        ``sigma_mean_m`` is each feature's marginal σ, and most of it may be common to the site
        (the attitude and the exposure times move every feature together): one site realises
        that part once, so Σ(err/σ)² alone does not test it. With the full covariance
        E[χ²] = n for errors that follow the error model."""
        e = np.asarray(error_m, float)
        d = self.sigma_independent_m ** 2
        U, Q = self.common_m, self.common_q
        De, DU = e / d, U / d[:, None]
        small = np.eye(U.shape[1]) + Q @ (U.T @ DU)
        return float(e @ De - (De @ U) @ np.linalg.solve(small, Q @ (U.T @ De)))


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


def feature_coordinates(obs, geom, angles, r0_km, M, sensitivity, sigma_time_s=0.0):
    """Mean selenographic coordinates of every feature with σ of the mean radius.

    Parameters
    ----------
    obs, geom : attitude.Observations, attitude.Geometry (stations at the corrected times)
    angles : ndarray (n_seq, 3)
    r0_km, M : datum position and selenographic → moon-stabilized rotation
    sensitivity : (ndarray, ndarray)
        The attitude solution's ∂(angles, dt)/∂readings and ∂(angles, dt)/∂(time errors)
        (:attr:`~pipeline.jones.attitude.AttitudeResult.sensitivity_readings`, ``sensitivity_times``).
        The propagation is exact to first order: each radius error is (∂r/∂readings +
        ∂r/∂(angles, dt) · ∂(angles, dt)/∂readings) ε + (∂r/∂t + ∂r/∂(angles, dt) ·
        ∂(angles, dt)/∂t) τ, so the share of a feature's own readings in the attitude and in
        the time corrections, and the time errors the correction takes out, are kept.
    sigma_time_s : float
        σ of the exposure times (τ).

    Notes
    -----
    The covariance of the mean radii is D + U Q Uᵀ: D diagonal (each feature's own readings),
    U Q Uᵀ of low rank (the attitude and the times, common to the features), kept in
    :class:`FeatureRadii` for :meth:`FeatureRadii.chi2`.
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
    s2 = obs.sigma_mm ** 2
    d_var = np.add.reduceat((s2[:, None] * g_ab ** 2).sum(1), starts)        # own readings: D
    nf, n_ph = starts.size, pos.shape[0]
    n_seq = angles.shape[0]
    # ∂r̄/∂angles (n_feat, 3·n_seq) and ∂r̄/∂(station time) (n_feat, n_photos)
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
    vel = geom.velocity_km_s
    gt = np.zeros((nf, n_ph))
    fidx = np.repeat(np.arange(nf), counts)
    np.add.at(gt, (fidx, pj), np.einsum("ni,ni->n", g_pos_j, vel[pj]))
    np.add.at(gt, (fidx, pn), np.einsum("ni,ni->n", g_pos_n, vel[pn]))

    sens_r, sens_t = sensitivity
    B = np.hstack([gf, gt])                                               # ∂r̄/∂(angles, dt)
    # cross term of a feature's own readings with the solution they are part of: A S Srᵀ
    w = (s2[:, None] * g_ab).ravel()                                      # (a, b) interleaved
    Mx = np.add.reduceat((sens_r * w).T, 2 * starts, axis=0)              # (n_feat, n_par)
    C = (sens_r * np.repeat(s2, 2)) @ sens_r.T                            # the solution's, from readings
    L_t = sigma_time_s * (B @ sens_t + gt)                                # the time errors, after correction
    U = np.hstack([B, Mx, L_t])
    k1, k3 = B.shape[1], L_t.shape[1]
    Q = np.zeros((2 * k1 + k3, 2 * k1 + k3))
    Q[:k1, :k1] = C
    Q[:k1, k1:2 * k1] = Q[k1:2 * k1, :k1] = np.eye(k1)
    Q[2 * k1:, 2 * k1:] = np.eye(k3)
    var = d_var + np.einsum("fi,ij,fj->f", U, Q, U)
    # the site mean radius: average of the feature means, with the correlated parts kept together
    ub = U.mean(0)
    var_site = float(d_var.sum()) / nf ** 2 + float(ub @ Q @ ub)
    return FeatureRadii(obs.feature[starts], counts, mean, lat, lon, rad, np.sqrt(var) * 1e3, sample, xyz,
                        np.sqrt(var_site) * 1e3, np.sqrt(d_var) * 1e3, U * 1e3, Q)

