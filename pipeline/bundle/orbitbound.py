"""Exposure stations bound to one orbit (Light 1972b eq. 5c) and station covariances in orbit terms.

The stations of a pass are not free: they are the positions at the exposure times of one
spacecraft on one two-body orbit (:mod:`pipeline.geometry.orbit`: body-fixed selenographic frame, the Moon
rotating under an inertial orbit). The pass is described by its state s = (r, v) at an epoch t₀
and, optionally, a clock bias β (s) and rate ρ (s/s): the exposure recorded at tᵢ happened at

    τᵢ = tᵢ + β + ρ (tᵢ − t₀),       X^c_i = r(τᵢ; s).

The partials (the chain rule of Light 1972b eq. 5c) are

    ∂X^c_i/∂s = Φ_r(τᵢ − t₀)                  (first three rows of the state transition matrix),
    ∂X^c_i/∂β = v(τᵢ),   ∂X^c_i/∂ρ = v(τᵢ) (tᵢ − t₀).

A-priori station precision is usually stated in orbit terms — in-track (along v), cross-track
(along h = r × v) and radial (along r) — and turned into the body-fixed frame by the rotation
whose rows are those unit vectors (the transformation Kenefick 1971 credits to Gyer):
C_xyz = Rᵀ C_icr R, R = [î; ĉ; r̂]. Units: km, km/s, s.

References
----------
Light, D. L. (1972b), Altimeter observations as orbital constraints for lunar mapping, eq. 5c.
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2 (a-priori covariances of the exposure stations).
"""
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.orbit import propagate_with_partials

#: parameters of a pass, in order
PASS = ("x", "y", "z", "vx", "vy", "vz", "time_bias", "time_rate")


def stations(state_km, epoch_s, times_s, time_bias_s=0.0, time_rate=0.0):
    """Stations of one pass and their partials with respect to :data:`PASS`.

    Parameters
    ----------
    state_km : array_like, shape (6,)
        Body-fixed position (km) and velocity (km/s) of the spacecraft at ``epoch_s``.
    epoch_s : float
    times_s : array_like, shape (n,)
        Recorded exposure times (s).
    time_bias_s, time_rate : float
        Clock bias β and rate ρ (see the module docstring).

    Returns
    -------
    stations_km : ndarray, shape (n, 3)
    partials : ndarray, shape (n, 3, 8)
        ∂X^c/∂(state, β, ρ).
    velocities_km_s : ndarray, shape (n, 3)
    """
    t = np.atleast_1d(np.asarray(times_s, float))
    since = t - float(epoch_s)
    tau = since + time_bias_s + time_rate * since
    S, P = propagate_with_partials(state_km, tau)
    J = np.empty((t.size, 3, 8))
    J[:, :, :6] = P[:, :3, :]
    J[:, :, 6] = S[:, 3:]
    J[:, :, 7] = S[:, 3:] * since[:, None]
    return S[:, :3], J, S[:, 3:]


def orbit_axes(position_km, velocity_km_s):
    """Rows: the in-track, cross-track and radial unit vectors (body-fixed) of a state, shape (…, 3, 3).

    Radial r̂ = r/``|r|``; cross-track ĉ = (r × v)/``|r × v|``; in-track î = ĉ × r̂ (along v for a circular
    orbit, and always in the orbit plane, normal to r̂)."""
    r = np.asarray(position_km, float)
    v = np.asarray(velocity_km_s, float)
    rh = r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    ch = h / np.linalg.norm(h, axis=-1, keepdims=True)
    ih = np.cross(ch, rh)
    return np.stack([ih, ch, rh], -2)


def covariance_from_orbit_terms(cov_icr, position_km, velocity_km_s):
    """A station covariance given in in-track / cross-track / radial terms, in the body-fixed frame.

    ``cov_icr`` (…, 3, 3) in km²; returns Rᵀ C R with R from :func:`orbit_axes`."""
    R = orbit_axes(position_km, velocity_km_s)
    return np.einsum("...ji,...jk,...kl->...il", R, np.asarray(cov_icr, float), R)


@dataclass
class Pass:
    """The exposures of one pass bound to one orbit, as a parameter group of the bundle.

    Attributes
    ----------
    photos : ndarray of int (n,)
        The block's exposures on this pass.
    times_s : ndarray (n,)
        Their recorded times (s).
    epoch_s : float
        Epoch of the state.
    value : ndarray (8,)
        Start values of :data:`PASS`: the body-fixed state at the epoch, clock bias, clock rate.
    free : ndarray of bool (8,)
        Which of them are adjusted (default: the state; bias and rate fixed).
    prior : :class:`~.block.Prior` or None
        A-priori observation of the eight (value (8,), weight 8 × 8; zero rows: not observed).
    station_cov_km2 : ndarray (3, 3) or (n, 3, 3)
        How far each station may lie off the orbit (body-fixed, km²): the timing's jitter along the
        track (Light 1972: ±2.3 m of relative station distance), and what two-body motion leaves
        out. :func:`covariance_from_orbit_terms` turns in-track / cross-track / radial σ into it.
    name : str
    frame : ndarray (3, 3) or None
        Rows: the object frame's axes in the body-fixed one, when the block is adjusted in a rotated
        frame (a site's local level frame, about the Moon's centre: radii are unchanged); the
        stations, their partials and velocities are turned into it. ``station_cov_km2`` is in it.
    """

    photos: np.ndarray
    times_s: np.ndarray
    epoch_s: float
    value: np.ndarray
    free: np.ndarray = None
    prior: object = None
    station_cov_km2: np.ndarray = None
    name: str = ""
    frame: np.ndarray = None

    def __post_init__(self):
        self.photos = np.asarray(self.photos, np.int64)
        self.times_s = np.asarray(self.times_s, float)
        self.value = np.asarray(self.value, float).reshape(8).copy()
        self.free = (np.r_[np.ones(6, bool), False, False] if self.free is None
                     else np.asarray(self.free, bool).reshape(8))
        if self.station_cov_km2 is None:
            self.station_cov_km2 = np.eye(3) * 0.0023 ** 2
        self.station_cov_km2 = np.broadcast_to(np.asarray(self.station_cov_km2, float),
                                               (self.photos.size, 3, 3)).copy()

    def stations(self, value=None):
        """Stations (n, 3), partials (n, 3, 8) and velocities at ``value`` (default: the current one)."""
        q = self.value if value is None else value
        X, J, V = stations(q[:6], self.epoch_s, self.times_s, q[6], q[7])
        if self.frame is None:
            return X, J, V
        R = np.asarray(self.frame, float)
        return X @ R.T, np.einsum("ab,nbc->nac", R, J), V @ R.T


@dataclass
class Ranges:
    """Laser-altimeter distances from exposure stations to ground points (Light 1972b eqs. 1–3).

    The altimeter fires along the terrain camera's axis, so its terminus is the ground point imaged
    at the principal point: give that point a reading (x_p, y_p) on the photograph (σ the
    boresight's) and its distance here. Each distance is the observation

        D_k = ``|X_j − X^c_i|`` ± σ_k,

    entered in the adjustment as a one-row reading of point j on photograph i (:func:`range_rows`),
    so the points' elimination carries it unchanged.

    With a bias dD (Light 1972b: the altimeter's zero error, one per pass), the observation is
    D_k = ``|X_j − X^c_i|`` + dD ± σ_k, and each bias is a parameter of the adjustment, free or
    observed a priori about 0.

    Attributes
    ----------
    photo, point : ndarray of int (n,)
    distance_km, sigma_km : ndarray (n,)
    bias_of : ndarray of int (n,)
        The bias of each distance (an index into ``bias_km``), −1 for none (default: none).
    bias_km : ndarray (k,)
        The biases dD: start values, then the adjusted ones.
    bias_sigma_km : ndarray (k,)
        A-priori σ of each bias about 0; 0: not observed (free).
    bias_names : list of str (k,)
        What each bias belongs to (e.g. its pass); default dD0, dD1, …
    """

    photo: np.ndarray
    point: np.ndarray
    distance_km: np.ndarray
    sigma_km: np.ndarray
    bias_of: np.ndarray = None
    bias_km: np.ndarray = None
    bias_sigma_km: np.ndarray = None
    bias_names: list = None
    line: np.ndarray = None          # source line of each distance (for naming it in a report)

    def __post_init__(self):
        self.photo = np.asarray(self.photo, np.int64)
        self.point = np.asarray(self.point, np.int64)
        self.distance_km = np.asarray(self.distance_km, float).reshape(self.photo.shape)
        self.sigma_km = np.broadcast_to(np.asarray(self.sigma_km, float), self.photo.shape).copy()
        self.bias_of = (np.full(self.photo.shape, -1, np.int64) if self.bias_of is None
                        else np.asarray(self.bias_of, np.int64).reshape(self.photo.shape))
        k = int(self.bias_of.max()) + 1 if self.bias_of.size else 0
        self.bias_km = np.zeros(k) if self.bias_km is None else np.asarray(self.bias_km, float).reshape(k).copy()
        self.bias_sigma_km = (np.zeros(k) if self.bias_sigma_km is None
                              else np.broadcast_to(np.asarray(self.bias_sigma_km, float), (k,)).copy())
        self.bias_names = [f"dD{i}" for i in range(k)] if self.bias_names is None else list(self.bias_names)

    @property
    def n_biases(self):
        return self.bias_km.size


def range_rows(ranges, exterior, points, bias_km=None):
    """Whitened residuals and Jacobians of the distances, shaped as readings (two rows, the second 0).

    Returns F (n, 2), J_exterior (n, 2, 6), J_point (n, 2, 3): F = (``|X_j − X^c_i|`` + dD − D)/σ,
    ∂F/∂X_j = uᵀ/σ and ∂F/∂X^c_i = −uᵀ/σ, u the unit vector from the station to the point; the
    partial with respect to a distance's bias is 1/σ (:func:`range_bias_partials`). ``bias_km``:
    the biases' values (default ``ranges.bias_km``)."""
    d = points[ranges.point] - exterior[ranges.photo, 3:]
    dist = np.linalg.norm(d, axis=1)
    u = d / dist[:, None]
    n = ranges.photo.size
    F = np.zeros((n, 2))
    bias = ranges.bias_km if bias_km is None else np.asarray(bias_km, float)
    has = ranges.bias_of >= 0
    model = dist.copy()
    model[has] += bias[ranges.bias_of[has]]
    F[:, 0] = (model - ranges.distance_km) / ranges.sigma_km
    Je = np.zeros((n, 2, 6))
    Jp = np.zeros((n, 2, 3))
    Jp[:, 0] = u / ranges.sigma_km[:, None]
    Je[:, 0, 3:] = -Jp[:, 0]
    return F, Je, Jp


def range_bias_partials(ranges):
    """∂F/∂dD of each whitened distance residual (:func:`range_rows`): 1/σ where the distance has a
    bias, 0 where it has none."""
    return np.where(ranges.bias_of >= 0, 1.0 / ranges.sigma_km, 0.0)


def terminus_km(stations_km, rotations, distance_km, axis_camera=(0.0, 0.0, -1.0)):
    """Where the altimeter's beam meets the ground (Light 1972b eq. 6): X^c + D·u, body-fixed km.

    ``rotations`` (n, 3, 3) are the terrain cameras' T (object → camera, :mod:`~pipeline.bundle.rotation`); the beam
    leaves along ``axis_camera`` in the camera frame (−z: the optical axis towards the object, or a
    calibrated boresight), so u = Tᵀ·axis."""
    u = np.einsum("nji,j->ni", np.asarray(rotations, float), np.asarray(axis_camera, float))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.asarray(stations_km, float) + np.asarray(distance_km, float)[:, None] * u


def geodetic(xyz_km):
    """Latitude, longitude (degrees, east positive, in (−180, 180]) and height (m) on the IAU 2015
    lunar sphere of body-fixed points (km), through PROJ (IAU_2015:30100's ellipsoid: the inverse of
    Light's F₃ on a sphere). Accurate to the millimetre (PROJ's geocentric conversion)."""
    from pyproj import CRS, Transformer
    sphere = CRS("IAU_2015:30100").ellipsoid
    a, b = sphere.semi_major_metre, sphere.semi_minor_metre
    t = Transformer.from_crs(CRS.from_proj4(f"+proj=geocent +a={a} +b={b} +units=m +type=crs"),
                             CRS.from_proj4(f"+proj=longlat +a={a} +b={b} +type=crs"), always_xy=True)
    p = np.asarray(xyz_km, float) * 1e3
    lon, lat, h = t.transform(p[..., 0], p[..., 1], p[..., 2])
    return np.asarray(lat), np.asarray(lon), np.asarray(h)
