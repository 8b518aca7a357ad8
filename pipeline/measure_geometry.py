"""Where a feature falls on the photographs of a site: rays, ground, projection, forward intersection.

The prediction and the consistency check of the measuring on scans (:mod:`pipeline.measure`):
the site's states (selenographic), the camera (focal length, lens distortion) and an attitude per
sequence (a start value — the site's nominal one or zero — then a first solution) give every
photograph's ray through a reading; a ray meets a sphere of the terrain's guessed radius; a ground
point projects into any photograph. The readings of a feature on several photographs are
intersected by least squares (Gauss–Newton on the collinearity of each ray, the readings' own
2 × 2 covariances as weights), and every reading's residual is tested against its covariance
(:func:`intersect`; data snooping, Baarda 1968, with the reading's two coordinates as one 2-D test).

References
----------
Jones 1969, "Theory" (eq. 8–9: the rays of the photographs, f = −focal on the positive);
Baarda 1968, "A testing procedure for use in geodetic networks" (w-test of the residuals).
"""
from dataclasses import dataclass

import numpy as np

from .camera import project, rotation
from .frames import moon_stabilized_matrix
from .orbit import at_exposure


@dataclass
class SiteGeometry:
    """Stations, attitude and camera of a site, for predicting and intersecting readings."""

    M: np.ndarray                 # selenographic → moon-stabilized
    stations_km: dict             # photo id → (3,) selenographic
    rotations: dict               # photo id → (3, 3) camera → moon-stabilized
    camera: object
    velocities_km_s: dict = None  # photo id → (3,) selenographic (for station shifts along the track)

    @classmethod
    def of(cls, site, states, attitude):
        """``attitude``: sequence name → (swing, tilt, roll) rad. Truncated times are centred as
        the reduction centres them (:func:`pipeline.orbit.at_exposure`): a 0.1 s truncation
        otherwise moves a station up to 190 m along the track."""
        M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
        seq_of = {p: s for s, ps in site.sequences.items() for p in ps}
        st, _, _ = at_exposure(states.state, states.time_s, site.time_truncation_s)
        stations = {p: np.asarray(st[i, :3], float) for i, p in enumerate(states.photo_id)}
        rot = {p: rotation(*attitude[seq_of[p]]) for p in stations}
        vel = {p: np.asarray(st[i, 3:], float) for i, p in enumerate(states.photo_id)}
        return cls(M, stations, rot, site.camera, vel)

    def shifted(self, dt_s):
        """The geometry with each photograph's station moved along its velocity by ``dt_s[p]``
        seconds (a time correction; straight-line over the fraction of a second at stake)."""
        st = {p: S + self.velocities_km_s[p] * dt_s.get(p, 0.0) for p, S in self.stations_km.items()}
        return SiteGeometry(self.M, st, self.rotations, self.camera, self.velocities_km_s)

    def ray(self, pid, a_mm, b_mm):
        """Unit ray (selenographic) of readings (a, b) (distortion included) on photograph ``pid``."""
        ai, bi = self.camera.distortion.undistort(a_mm, b_mm)
        v = np.stack([ai, bi, np.full(np.shape(ai), -self.camera.focal_mm)], -1)
        d = (v @ self.rotations[pid].T) @ self.M
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def on_sphere(self, pid, a_mm, b_mm, radius_km):
        """Where the rays of readings meet a sphere about the centre (km, selenographic); NaN if they miss."""
        o = self.stations_km[pid]
        d = self.ray(pid, a_mm, b_mm)
        od = d @ o
        disc = od ** 2 - (o @ o - np.asarray(radius_km) ** 2)
        t = -od - np.sqrt(np.where(disc >= 0, disc, np.nan))
        return o + t[..., None] * d

    def project(self, pid, X_km):
        """Photo coordinates (a, b) mm, distortion applied, of ground points; and whether ahead."""
        rho = (np.asarray(X_km, float) - self.stations_km[pid]) @ self.M.T
        R = self.rotations[pid]
        ahead = rho @ R[:, 2] < 0
        a, b = project(rho, R, self.camera.focal_mm)
        a, b = np.where(ahead, a, 0.0), np.where(ahead, b, 0.0)
        a, b = self.camera.distortion.distort(a, b)
        return a, b, ahead

    def photo_to_photo_jacobian(self, pj, pk, a_mm, b_mm, radius_km, step_mm=0.2):
        """∂(a_k, b_k)/∂(a_j, b_j) of the map photograph j → ground sphere → photograph k (2 × 2)."""
        out = np.zeros((2, 2))
        for c in range(2):
            d = np.zeros(2)
            d[c] = step_mm
            X = self.on_sphere(pj, np.array([a_mm + d[0], a_mm - d[0]]), np.array([b_mm + d[1], b_mm - d[1]]),
                               radius_km)
            a, b, _ = self.project(pk, X)
            out[:, c] = [(a[0] - a[1]) / (2 * step_mm), (b[0] - b[1]) / (2 * step_mm)]
        return out

    def _ideal_and_jacobian(self, pid, X):
        """Ideal (undistorted) photo coordinates of X and ∂(a, b)/∂X (2 × 3)."""
        R = self.rotations[pid]
        f = -self.camera.focal_mm
        B = R.T @ self.M                      # selenographic → camera
        c = B @ (X - self.stations_km[pid])
        a, b = f * c[0] / c[2], f * c[1] / c[2]
        dc = np.array([[f / c[2], 0.0, -f * c[0] / c[2] ** 2], [0.0, f / c[2], -f * c[1] / c[2] ** 2]])
        return np.array([a, b]), dc @ B


def intersect(geom, pids, ab_mm, cov_mm, X0_km, iterations=6, with_redundancy=False):
    """Forward intersection of one feature's readings and each reading's 2-D test statistic.

    Parameters
    ----------
    geom : SiteGeometry
    pids : list of n photo ids;  ab_mm : (n, 2) readings (distortion not removed);
    cov_mm : (n, 2, 2) their covariances;  X0_km : (3,) start point.

    Returns
    -------
    X_km : (3,) the ground point;  v_mm : (n, 2) residuals (reading − model, ideal coordinates);
    T : (n,) vᵢᵀ (Q_vv)ᵢ⁻¹ vᵢ, χ² with 2 degrees of freedom for a good reading (NaN where the
    residual has no redundancy, e.g. a feature on two photographs along the base); with
    ``with_redundancy`` also each reading's redundancy number tr(Q_vv W)/2 ∈ [0, 1] (the share of
    its variance left in its residual: E|v|² = 2·r·σ² for an isotropic σ).
    """
    n = len(pids)
    ai, bi = geom.camera.distortion.undistort(ab_mm[:, 0], ab_mm[:, 1])
    obs = np.stack([ai, bi], 1)
    W = np.linalg.inv(cov_mm)
    X = np.asarray(X0_km, float).copy()
    for _ in range(iterations):
        pred, J = zip(*(geom._ideal_and_jacobian(p, X) for p in pids))
        pred, J = np.array(pred), np.array(J)
        v = obs - pred
        N = np.einsum("nia,nij,njb->ab", J, W, J)
        g = np.einsum("nia,nij,nj->a", J, W, v)
        dX = np.linalg.solve(N, g)
        X += dX
        if np.linalg.norm(dX) < 1e-7:
            break
    pred, J = zip(*(geom._ideal_and_jacobian(p, X) for p in pids))
    pred, J = np.array(pred), np.array(J)
    v = obs - pred
    N = np.einsum("nia,nij,njb->ab", J, W, J)
    Ni = np.linalg.inv(N)
    T = np.full(n, np.nan)
    redundancy = np.zeros(n)
    for i in range(n):
        Qvv = cov_mm[i] - J[i] @ Ni @ J[i].T
        redundancy[i] = 0.5 * np.trace(Qvv @ W[i])
        ev = np.linalg.eigvalsh(Qvv)
        if ev.min() > 1e-6 * ev.max() and ev.min() > 0:
            T[i] = float(v[i] @ np.linalg.solve(Qvv, v[i]))
        elif ev.max() > 0:             # one redundant direction: the test in that direction (χ²₁ · 2 scale)
            w, U = np.linalg.eigh(Qvv)
            k = int(np.argmax(w))
            T[i] = float((U[:, k] @ v[i]) ** 2 / w[k])
    if with_redundancy:
        return X, v, T, redundancy
    return X, v, T
