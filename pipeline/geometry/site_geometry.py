"""Where a feature falls on the photographs of a site: rays, ground, projection, forward intersection.

The prediction and the consistency check of the measuring on scans (:mod:`pipeline.measuring.measure`):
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
from dataclasses import dataclass, field

import numpy as np

from pipeline.blas import one_blas_thread
from pipeline.geometry.camera import image_vector, project, rotation
from pipeline.geometry.frames import moon_stabilized_matrix
from pipeline.geometry.orbit import at_exposure


@dataclass
class SiteGeometry:
    """Stations, attitude and camera of a site, for predicting and intersecting readings."""

    M: np.ndarray                 # selenographic → moon-stabilized
    stations_km: dict             # photo id → (3,) selenographic
    rotations: dict               # photo id → (3, 3) camera → moon-stabilized
    camera: object
    velocities_km_s: dict = None  # photo id → (3,) selenographic (for station shifts along the track)
    time_sigma_s: float = 0.03    # a-priori σ of an exposure time: truncation step / √12
    _stacked: tuple = field(default=None, repr=False, compare=False)

    def stacked(self, pids):
        """Per reading (photo ids ``pids``): selenographic → camera matrices B = Rᵀ M (n, 3, 3),
        stations (n, 3) and velocities (n, 3) — indexed from one array per photograph, made once."""
        if self._stacked is None:
            ids = list(self.stations_km)
            B = np.array([self.rotations[p].T @ self.M for p in ids])
            S = np.array([self.stations_km[p] for p in ids])
            V = np.array([self.velocities_km_s[p] for p in ids]) if self.velocities_km_s else np.zeros_like(S)
            self._stacked = ({p: i for i, p in enumerate(ids)}, B, S, V)
        index, B, S, V = self._stacked
        k = np.fromiter((index[p] for p in pids), np.int64, len(pids))
        return B[k], S[k], V[k]

    @classmethod
    def of(cls, site, states, attitude):
        """``attitude``: sequence name → (swing, tilt, roll) rad. Truncated times are centred as
        the reduction centres them (:func:`pipeline.geometry.orbit.at_exposure`): a 0.1 s truncation
        otherwise moves a station up to 190 m along the track."""
        M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
        seq_of = site.sequence_of
        st, _, _ = at_exposure(states.state, states.time_s, site.time_truncation_s)
        stations = {p: np.asarray(st[i, :3], float) for i, p in enumerate(states.photo_id)}
        rot = {p: rotation(*attitude[seq_of[p]]) for p in stations}
        vel = {p: np.asarray(st[i, 3:], float) for i, p in enumerate(states.photo_id)}
        # a time recorded exactly is still known to a few ms only (the clock's own resolution)
        sigma_t = max(float(site.time_truncation_s or 0.0) / np.sqrt(12.0), 0.005)
        return cls(M, stations, rot, site.camera, vel, sigma_t)

    def corrected(self, dt_s=None, rotvec_rad=None):
        """The geometry with each photograph's station moved along its velocity by ``dt_s[p]``
        seconds (a time correction; straight-line over the fraction of a second at stake) and its
        camera turned by the small rotation vector ``rotvec_rad[p]`` (camera frame: R ← R·exp([ω]×),
        an attitude correction of that photograph alone)."""
        dt_s, rotvec_rad = dt_s or {}, rotvec_rad or {}
        st = {p: S + self.velocities_km_s[p] * dt_s.get(p, 0.0) for p, S in self.stations_km.items()}
        rot = {p: (R @ _exp_so3(rotvec_rad[p]) if p in rotvec_rad else R) for p, R in self.rotations.items()}
        return SiteGeometry(self.M, st, rot, self.camera, self.velocities_km_s, self.time_sigma_s)

    def ray(self, pid, a_mm, b_mm):
        """Unit ray (selenographic) of readings (a, b) (distortion included) on photograph ``pid``."""
        ai, bi = self.camera.distortion.undistort(a_mm, b_mm)
        v = image_vector(ai, bi, self.camera.focal_mm)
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

    def may_see(self, X_km, pids, margin_mm):
        """The photographs among ``pids`` whose format, grown by ``margin_mm`` on every side, holds
        ground point ``X_km`` in front of the camera — ideal coordinates, all photographs at once
        (a pre-selection: distortion, below 0.1 mm on a mapping lens, is inside any margin)."""
        pids = list(pids)
        if not pids:
            return []
        B, S, _ = self.stacked(pids)
        c = np.einsum("nij,nj->ni", B, np.asarray(X_km, float) - S)
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = project(c, np.eye(3), self.camera.focal_mm)          # c is already in the camera frame
        keep = (c[:, 2] < 0) & self.camera.in_format(a, b, -margin_mm)
        return [p for p, k in zip(pids, keep) if k]

    def transfer(self, pj, pk, ab_j_mm, X_km, step_mm=0.2, rise_km=None):
        """A feature's prediction on photograph ``pk`` and the local map from photograph ``pj`` to it.

        Parameters
        ----------
        pj, pk : photo ids of the reference and the search photograph
        ab_j_mm : (2,) the feature's reading on ``pj`` (photo mm)
        X_km : (3,) its ground point (km, selenographic)
        step_mm : step of the central differences
        rise_km : None, or a rise of the ground point for the parallax of height

        Returns
        -------
        ab_k_mm : (2,) ``X_km`` projected on ``pk`` (distortion applied)
        ahead : whether ``X_km`` is in front of ``pk``'s camera
        J : (2, 2) ∂(a_k, b_k)/∂(a_j, b_j) of the map photograph j → ground sphere of radius ``|X|``
            → photograph k, by central differences
        e_mm : (2,) with ``rise_km``: how the point raised by ``rise_km`` moves on ``pk``, less
            how its move on ``pj`` maps there through J (the parallax of height); else None

        All of ``pk``'s projections in one call (and ``pj``'s in one more for the parallax).
        """
        X = np.asarray(X_km, float)
        h = step_mm
        Xs = self.on_sphere(pj, ab_j_mm[0] + np.array([h, -h, 0.0, 0.0]), ab_j_mm[1] + np.array([0.0, 0.0, h, -h]),
                            float(np.linalg.norm(X)))
        pts = [X[None], Xs]
        if rise_km is not None:
            Xu = X + rise_km * X / np.linalg.norm(X)
            pts.append(Xu[None])
        a, b, ahead = self.project(pk, np.vstack(pts))
        # central differences in a, then in b
        J = np.array([[a[1] - a[2], a[3] - a[4]], [b[1] - b[2], b[3] - b[4]]]) / (2 * h)
        e = None
        if rise_km is not None:
            aj, bj, _ = self.project(pj, np.vstack([X[None], Xu[None]]))
            e = np.array([a[5] - a[0], b[5] - b[0]]) - J @ np.array([aj[1] - aj[0], bj[1] - bj[0]])
        return np.array([a[0], b[0]]), bool(ahead[0]), J, e


def _exp_so3(w):
    """Rotation matrix of the rotation vector ``w`` (rad), Rodrigues' formula."""
    w = np.asarray(w, float)
    t = float(np.linalg.norm(w))
    K = _skew(w)
    if t < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(t) / t * K + (1 - np.cos(t)) / t ** 2 * (K @ K)


def intersect(geom, pids, ab_mm, cov_mm, X0_km, iterations=6, with_redundancy=False):
    """Forward intersection of one feature's readings and each reading's 2-D test statistic
    (:func:`intersect_many` for one feature; raises ``LinAlgError`` where its rays do not intersect).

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
    X, v, T, redundancy, ok = intersect_many(geom, list(pids), np.zeros(n, np.int64), np.asarray(ab_mm, float),
                                             np.asarray(cov_mm, float), np.asarray(X0_km, float)[None], iterations)
    if not ok[0]:
        raise np.linalg.LinAlgError("the feature's rays do not intersect (singular normal equations)")
    if with_redundancy:
        return X[0], v, T, redundancy
    return X[0], v, T


def intersect_many(geom, pids, feature_index, ab_mm, cov_mm, X0_km, iterations=6):
    """Forward intersection of many features at once (their readings end to end, vectorised):
    Gauss–Newton on the collinearity of each ray, weighted by the readings' covariances, then each
    reading's test (see :func:`intersect`).

    Parameters
    ----------
    geom : SiteGeometry;  pids : (n,) photo id of each reading;  feature_index : (n,) ints 0…m−1;
    ab_mm : (n, 2) readings (distortion not removed);  cov_mm : (n, 2, 2);  X0_km : (m, 3).

    Returns
    -------
    X_km : (m, 3);  v_mm : (n, 2);  T : (n,);  redundancy : (n,) — as :func:`intersect` gives each
    feature's; ok : (m,) bool, False for a feature whose normal equations are singular (its rows
    are then NaN: every ray of it parallel), where :func:`intersect` raises or returns no point.
    """
    fi = np.asarray(feature_index, np.int64)
    W = np.linalg.inv(cov_mm)
    X, ok, normals, regular = _gauss_newton(geom, pids, fi, ab_mm, W, X0_km, iterations)
    v, J, N, _ = normals(X)
    ok &= regular(N)
    Ni = np.full((len(X), 3, 3), np.nan)
    Ni[ok] = np.linalg.inv(N[ok])
    Qvv = residual_cofactors(J, Ni[fi], cov_mm)
    redundancy = 0.5 * np.einsum("nij,nji->n", Qvv, W)
    ev, U = np.linalg.eigh(np.where(np.isfinite(Qvv), Qvv, 0.0))
    proj = np.einsum("nak,na->nk", U, v)
    T = np.full(len(fi), np.nan)
    full = (ev[:, 0] > 1e-6 * ev[:, 1]) & (ev[:, 0] > 0)
    T[full] = np.sum(proj[full] ** 2 / ev[full], axis=1)
    one = ~full & (ev[:, 1] > 0)                          # one redundant direction: the test along it
    T[one] = proj[one, 1] ** 2 / ev[one, 1]
    bad = ~ok[fi]
    X[~ok], v[bad], T[bad], redundancy[bad] = np.nan, np.nan, np.nan, np.nan
    return X, v, T, redundancy, ok


def intersect_points(geom, pids, feature_index, ab_mm, cov_mm, X0_km, iterations=6):
    """The ground points of :func:`intersect_many` alone (for a prediction): its Gauss–Newton
    without the final normals, the residual cofactors and their eigenvalues that its tests need.
    Returns (X_km (m, 3), ok (m,)); X is NaN where ok is False."""
    X, ok, _, _ = _gauss_newton(geom, pids, np.asarray(feature_index, np.int64), ab_mm, np.linalg.inv(cov_mm),
                                X0_km, iterations)
    X[~ok] = np.nan
    return X, ok


def _gauss_newton(geom, pids, fi, ab_mm, W, X0_km, iterations):
    """Gauss–Newton of :func:`intersect_many`: returns (X, ok, normals(X) → (v, J, N, g), regular(N))."""
    m = len(X0_km)
    ai, bi = geom.camera.distortion.undistort(ab_mm[:, 0], ab_mm[:, 1])
    obs = np.stack([ai, bi], 1)
    X = np.array(X0_km, float)
    ok = np.ones(m, bool)
    active = np.ones(m, bool)

    def normals(X):
        pred, J = reading_jacobians(geom, pids, X[fi])[:2]
        v = obs - pred
        WJ = W @ J
        N = np.zeros((m, 3, 3))
        np.add.at(N, fi, np.einsum("nia,nib->nab", J, WJ))
        g = np.zeros((m, 3))
        np.add.at(g, fi, np.einsum("nia,ni->na", WJ, v))
        return v, J, N, g

    def regular(N):          # not singular to rounding: |det N| above 1e-12 of its scale³
        return np.abs(np.linalg.det(N)) > 1e-12 * np.abs(N).max(axis=(1, 2)) ** 3

    for _ in range(iterations):
        _, _, N, g = normals(X)
        good = active & regular(N)
        ok &= ~(active & ~good)
        active &= good
        if not active.any():
            break
        dX = np.zeros((m, 3))
        dX[active] = np.linalg.solve(N[active], g[active][:, :, None])[:, :, 0]
        X += dX
        active &= np.linalg.norm(dX, axis=1) >= 1e-7       # converged features stop, as one by one
    return X, ok, normals, regular


def residual_cofactors(J, N_inv, cov_mm):
    """Each reading's residual cofactor block Q_vv = C − J N⁻¹ Jᵀ (n, 2, 2) in a forward
    intersection: ``J`` (n, 2, 3) ∂(a, b)/∂X, ``N_inv`` (n, 3, 3) the inverse normal matrix of
    each reading's feature, ``cov_mm`` (n, 2, 2) the readings' covariances."""
    return cov_mm - np.einsum("nia,nab,njb->nij", J, N_inv, J)


def _skew(c):
    """[c]× of vectors c (..., 3): [c]× w = c × w."""
    z = np.zeros(c.shape[:-1])
    return np.stack([np.stack([z, -c[..., 2], c[..., 1]], -1), np.stack([c[..., 2], z, -c[..., 0]], -1),
                     np.stack([-c[..., 1], c[..., 0], z], -1)], -2)


def reading_jacobians(geom, pids, X_km):
    """Ideal photo coordinates of ground points and their partials, one reading per row.

    Parameters
    ----------
    geom : SiteGeometry;  pids : (n,) photo ids;  X_km : (n, 3) selenographic ground points.

    Returns
    -------
    ab_mm : (n, 2) ideal (undistorted) coordinates;  J_X : (n, 2, 3) ∂(a, b)/∂X;
    J_w : (n, 2, 3) ∂(a, b)/∂ω, ω the small rotation vector of the camera frame (R ← R·exp([ω]×),
    :meth:`SiteGeometry.corrected`: c ← c + [c]×ω);  J_t : (n, 2) ∂(a, b)/∂t, the station moved
    along its velocity.
    """
    B, S, V = geom.stacked(pids)                                        # B: selenographic → camera
    c = np.einsum("nij,nj->ni", B, np.asarray(X_km, float) - S)
    f = -geom.camera.focal_mm
    z = np.zeros(len(c))
    dc = np.stack([np.stack([f / c[:, 2], z, -f * c[:, 0] / c[:, 2] ** 2], -1),
                   np.stack([z, f / c[:, 2], -f * c[:, 1] / c[:, 2] ** 2], -1)], 1)
    J_X = dc @ B
    return (np.stack([f * c[:, 0] / c[:, 2], f * c[:, 1] / c[:, 2]], 1), J_X, dc @ _skew(c),
            -np.einsum("nij,nj->ni", J_X, V))


def photo_corrections(geom, pids, feature_index, ab_mm, cov_mm, X0_km, time_corrections=True,
                      sigma_rotation_rad=0.05, iterations=10, huber=2.0):
    """Each photograph's small rotation (and time step) solved with every ground point: a bundle
    adjustment with the stations held (to their along-track time step), robust.

    Unknowns: per photograph the rotation vector ω (rad, camera frame) and, with
    ``time_corrections``, a time step dt (s, the station moved along its velocity); per feature
    its ground point. Gauss–Newton on the collinearity of every reading, the ground points
    eliminated per feature (the reduced normal equations over the photographs' 3–4 unknowns each,
    Brown 1958), Huber weights (``huber`` on each reading's 2-D normalised residual, its scale the
    median over all readings), a-priori σ of ω (``sigma_rotation_rad``: the start attitude's
    error) and of dt (:attr:`SiteGeometry.time_sigma_s`) — the rotations common to all
    photographs are weakly fixed by the base alone. Converges from a start attitude 0.03 rad off
    (IP-7) where alternating the two kinds of unknowns does not.

    Parameters
    ----------
    geom : SiteGeometry;  pids : (n,) photo id of each reading;  feature_index : (n,) ints, the
    feature of each reading (0…m−1);  ab_mm : (n, 2) readings (distortion not removed);
    cov_mm : (n, 2, 2);  X0_km : (m, 3) start ground points.

    Returns
    -------
    dt_s : dict photo → s;  rotvec_rad : dict photo → (3,);  X_km : (m, 3).
    """
    pids = np.asarray(pids)
    fi = np.asarray(feature_index)
    photos = list(dict.fromkeys(pids.tolist()))
    where = {p: i for i, p in enumerate(photos)}
    pix = np.fromiter((where[p] for p in pids.tolist()), np.int64, len(pids))
    k = 4 if time_corrections else 3
    P, m = len(photos), len(X0_km)
    ai, bi = geom.camera.distortion.undistort(ab_mm[:, 0], ab_mm[:, 1])
    obs = np.stack([ai, bi], 1)
    Wr = np.linalg.inv(cov_mm)
    X = np.array(X0_km, float)
    rot, dt = np.zeros((P, 3)), np.zeros(P)
    # the Schur complement runs over the pairs of readings of a feature: found once
    order = np.argsort(fi, kind="stable")
    r_, s_ = _same_feature_pairs(fi[order])
    r_, s_ = order[r_], order[s_]
    prior = np.tile([1 / sigma_rotation_rad ** 2] * 3 + ([1 / geom.time_sigma_s ** 2] if time_corrections else []), P)
    for _ in range(iterations):
        g = geom.corrected({p: dt[i] for i, p in enumerate(photos)}, {p: rot[i] for i, p in enumerate(photos)})
        pred, J_X, J_w, J_t = reading_jacobians(g, pids, X[fi])
        v = obs - pred
        z2 = np.einsum("ni,nij,nj->n", v, Wr, v)
        s2 = max(float(np.median(z2)) / 1.386, 1e-12)          # median of χ²₂ is 1.386
        w = np.minimum(1.0, huber / np.sqrt(np.maximum(z2 / s2, 1e-30)))
        W = Wr * (w / s2)[:, None, None]
        J_c = np.concatenate([J_w, J_t[:, :, None]], 2) if time_corrections else J_w   # (n, 2, k)
        WJX, WJc = W @ J_X, W @ J_c
        Nxx = np.zeros((m, 3, 3))
        np.add.at(Nxx, fi, np.einsum("nia,nib->nab", J_X, WJX))
        gx = np.zeros((m, 3))
        np.add.at(gx, fi, np.einsum("nia,ni->na", WJX, v))
        Nxc = np.einsum("nia,nib->nab", WJX, J_c)                 # (n, 3, k): one photograph per reading
        Ncc = np.zeros((P, P, k, k))
        np.add.at(Ncc, (pix, pix), np.einsum("nia,nib->nab", J_c, WJc))
        gc = np.zeros((P, k))
        np.add.at(gc, pix, np.einsum("nia,ni->na", WJc, v))
        Nxx_inv = np.linalg.inv(Nxx + 1e-12 * np.eye(3))
        A = np.einsum("nab,nbc->nac", Nxx_inv[fi], Nxc)            # (n, 3, k)
        np.add.at(Ncc, (pix[r_], pix[s_]), -np.einsum("nak,nal->nkl", Nxc[r_], A[s_]))
        np.add.at(gc, pix, -np.einsum("nak,na->nk", Nxc, np.einsum("nab,nb->na", Nxx_inv[fi], gx[fi])))
        S = Ncc.transpose(0, 2, 1, 3).reshape(P * k, P * k) + np.diag(prior)
        x_prior = np.concatenate([rot, dt[:, None]], 1) if time_corrections else rot
        rhs = gc.reshape(-1) - prior * x_prior.reshape(-1)
        with one_blas_thread():                  # order 4 × photographs: see pipeline.blas
            d = np.linalg.solve(S, rhs).reshape(P, k)
        dX = np.einsum("mab,mb->ma", Nxx_inv, gx)
        np.add.at(dX, fi, -np.einsum("nab,nb->na", A, d[pix]))
        rot += d[:, :3]
        if time_corrections:
            dt += d[:, 3]
        X += dX
        if np.abs(d[:, :3]).max() < 1e-8 and np.abs(dX).max() < 1e-6:
            break
    return ({p: float(dt[i]) for i, p in enumerate(photos)}, {p: rot[i].copy() for i, p in enumerate(photos)}, X)


def _same_feature_pairs(sorted_fi):
    """Index pairs (r, s) of readings of the same feature, ``sorted_fi`` sorted (all pairs, r = s too)."""
    sorted_fi = np.asarray(sorted_fi)
    n = sorted_fi.size
    starts = np.flatnonzero(np.r_[True, sorted_fi[1:] != sorted_fi[:-1]])
    sizes = np.diff(np.r_[starts, n])
    group = np.repeat(np.arange(starts.size), sizes)         # each reading's feature block
    k = sizes[group]                                         # its block's size: k pairs per reading
    r = np.repeat(np.arange(n), k)
    first = np.repeat(np.cumsum(k) - k, k)                   # where each reading's pairs start
    s = np.repeat(starts[group], k) + np.arange(r.size) - first
    return r, s
