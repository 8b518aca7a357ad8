"""A simulated Apollo 15-like mapping strip and what Light's constraints give it (Light 1972, 1972b).

One pass of a terrain camera (76.2 mm on 114.3 mm, 4.5 in) at ``altitude_km`` on a circular orbit,
frames every ``interval_s`` (78 % forward overlap at 111 km), each looking at the ground beneath
it; ground points on the LOLA LDEM_4 surface (:func:`pipeline.terrain.ldem4_radius_km`), read on
every frame they fall on; an altimeter distance to the point on each frame's axis (its terminus,
read at the principal point and transferred to its neighbours); the attitude of each frame
observed through a stellar camera at an unknown calibration; the stations on the orbit within the
1 ms timing (±2.3 m in track, Light 1972 Table 1), and the orbit's state known from tracking.

:func:`study` adjusts the same readings four ways — photographs with the tracked orbit alone, then
with the altimeter, with the stellar camera, and with both — and states for each the σ (from the
adjustment's covariance) and the true error of the orbit's radius and in-track position, of the
points' radii, and of the calibration. Frames: the Moon's body-fixed frame (km); the strip is
centred at (0°, ``centre_lon_deg``), away from ±x where Kenefick's φ = ±90° (gimbal lock).

References
----------
Light, D. L. (1972), Photo geodesy from Apollo, Table 1 (mapping system and its accuracies).
Light, D. L. (1972b), Altimeter observations as orbital constraints for lunar mapping.
"""
from dataclasses import dataclass, replace

import numpy as np

from ..moon import GM_KM3_S2, OMEGA_RAD_S
from .block import Block, Prior
from .orbitbound import Pass, Ranges, orbit_axes, stations
from .rotation import angles_of, looking_at, orientation
from .simulator import project
from .stellar import StellarAttitudes


@dataclass
class Strip:
    """A strip design (``samples/adjust/*.toml``; keys in :func:`pipeline.bundle.config.read_strip`)."""

    focal_mm: float = 76.2
    format_mm: float = 114.3
    altitude_km: float = 111.0
    inclination_deg: float = 26.0
    centre_lon_deg: float = 90.0
    frames: int = 40
    interval_s: float = 22.0
    points_per_frame: int = 30
    sigma_image_um: float = 5.0
    altimeter_sigma_m: float = 2.0
    stellar_sigma_arcsec: float = 20.0
    calibration_deg: tuple = (2.0, 88.0, -1.0)
    timing_in_track_m: float = 2.3
    tracking_position_m: float = 100.0
    tracking_velocity_m_s: float = 0.1
    seed: int = 1


def _ground(origin_km, u):
    """Where rays (unit ``u``) meet the LDEM_4 surface, and their lengths (km)."""
    from ..terrain import intersect_rays
    P, _ = intersect_rays(origin_km, u)
    return P, np.linalg.norm(P - origin_km, axis=1)


def build(d, rng):
    """The strip's true geometry and its observations: (block with true values, truth dict)."""
    r0 = 1737.4 + d.altitude_km
    lam, inc = np.radians(d.centre_lon_deg), np.radians(d.inclination_deg)
    east = np.array([-np.sin(lam), np.cos(lam), 0.0])
    up = np.array([np.cos(lam), np.sin(lam), 0.0])
    v_in = np.sqrt(GM_KM3_S2 / r0) * (np.cos(inc) * east + np.sin(inc) * np.array([0, 0, 1.0]))
    X0 = r0 * up
    state = np.r_[X0, v_in - np.cross([0, 0, OMEGA_RAD_S], X0)]          # body-fixed at the epoch
    times = (np.arange(d.frames) - (d.frames - 1) / 2) * d.interval_s
    X, _, V = stations(state, 0.0, times)
    Xc = X + rng.normal(0, d.timing_in_track_m * 1e-3, d.frames)[:, None] * V / np.linalg.norm(V, axis=1, keepdims=True)
    heading = np.arctan2(V @ np.array([0, 0, 1.0]), V @ east)
    T = looking_at(Xc, Xc * (1737.4 / np.linalg.norm(Xc, axis=1))[:, None], heading)
    ext = np.c_[angles_of(T), Xc]
    c, half = d.focal_mm, d.format_mm / 2
    # points: rays through random positions of each frame to the terrain
    j = np.repeat(np.arange(d.frames), d.points_per_frame)
    xy = rng.uniform(-0.97 * half, 0.97 * half, (j.size, 2))
    u = np.einsum("nji,nj->ni", T[j], np.c_[xy, np.full(j.size, -c)])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pts, _ = _ground(Xc[j], u)
    # the altimeter's termini: on each frame's axis
    axis = -T[:, 2, :]
    term, dist = _ground(Xc, axis)
    allp = np.r_[pts, term]
    inner = np.array([0, 0, c, 0, 0, 0, 0, 0.0])
    near = np.abs(np.r_[j, np.arange(d.frames)][:, None] - np.arange(d.frames)[None, :]) <= 8
    point, photo = np.nonzero(near)
    obs, uz = project(inner, ext, allp, photo, point)
    with np.errstate(invalid="ignore"):
        ok = (uz < 0) & (np.abs(obs) <= half).all(1)
    point, photo, obs = point[ok], photo[ok], obs[ok]
    sig = d.sigma_image_um * 1e-3
    n_pts = pts.shape[0]
    b = Block(photo, point, obs + rng.normal(0, sig, obs.shape), sig, inner, ext, allp,
              inner_free=np.zeros(8, bool),
              photo_ids=[f"F{k + 1:03d}" for k in range(d.frames)],
              point_ids=[f"Q{k + 1}" for k in range(n_pts)] + [f"T{k + 1:03d}" for k in range(d.frames)])
    ranges = Ranges(np.arange(d.frames), n_pts + np.arange(d.frames),
                    dist + rng.normal(0, d.altimeter_sigma_m * 1e-3, d.frames), d.altimeter_sigma_m * 1e-3)
    s_st = np.radians(d.stellar_sigma_arcsec / 3600.0)
    cal = np.radians(np.asarray(d.calibration_deg, float))
    noisy = np.einsum("nab,nbc->nac", orientation(*rng.normal(0, s_st, (3, d.frames))), T)
    S = np.einsum("ba,nbc->nac", orientation(*cal), noisy)               # Cᵀ · (T observed)
    stellar = StellarAttitudes(np.arange(d.frames), S, s_st, cal)
    R = orbit_axes(state[:3], state[3:])                                   # in-track, cross, radial
    cov_pos = (d.tracking_position_m * 1e-3) ** 2 * np.eye(3)
    cov_vel = (d.tracking_velocity_m_s * 1e-3) ** 2 * np.eye(3)
    prior_cov = np.zeros((8, 8))
    prior_cov[:3, :3], prior_cov[3:6, 3:6] = cov_pos, cov_vel
    prior_cov[6, 6] = prior_cov[7, 7] = 1.0
    tracked = np.r_[state + np.r_[rng.normal(0, d.tracking_position_m * 1e-3, 3),
                                  rng.normal(0, d.tracking_velocity_m_s * 1e-3, 3)], 0.0, 0.0]
    station_cov = np.einsum("ji,jk,kl->il", R, np.diag([(d.timing_in_track_m * 1e-3) ** 2, 1e-8, 1e-8]), R)
    pas = Pass(np.arange(d.frames), times, 0.0, tracked, prior=Prior.from_covariance(tracked, prior_cov),
               station_cov_km2=station_cov, name="strip")
    truth = {"state": state, "exterior": ext.copy(), "points": allp.copy(), "calibration": cal,
             "n_points": n_pts}
    return b, ranges, stellar, pas, truth


def _start(b, rng):
    """The block's start values: exposures 1 mrad and 100 m off, points 100 m off."""
    s = b.copy()
    s.exterior[:, :3] += rng.normal(0, 1e-3, s.exterior[:, :3].shape)
    s.exterior[:, 3:] += rng.normal(0, 0.1, s.exterior[:, 3:].shape)
    s.points += rng.normal(0, 0.1, s.points.shape)
    return s


def study(d, cases=("orbit", "orbit+altimeter", "orbit+stellar", "orbit+altimeter+stellar")):
    """Adjust the strip with each set of constraints; returns a dict per case (see the module docstring)."""
    from .solver import Options, adjust
    rng = np.random.default_rng(d.seed)
    b, ranges, stellar, pas, truth = build(d, rng)
    start = _start(b, rng)
    R = orbit_axes(truth["state"][:3], truth["state"][3:])
    out = {"readings": int(b.n_obs), "frames": int(b.n_photos), "points": int(truth["n_points"])}
    for case in cases:
        s = start.copy()
        s.passes = [replace(pas, value=pas.value.copy())]
        if "altimeter" in case:
            s.ranges = ranges
        if "stellar" in case:
            # the calibration starts 0.3° off: it is solved, not given
            s.stellar = replace(stellar, calibration=stellar.calibration + np.radians(0.3))
        res = adjust(s, Options(datum="none", covariance_points=tuple(range(0, truth["n_points"], max(1, truth["n_points"] // 40)))))
        est = res.block.passes[0].value
        C = res.pass_covariance[0][:3, :3]
        err = est[:3] - truth["state"][:3]
        rad = R[2]
        pts = res.block.points[:truth["n_points"]]
        r_err = np.linalg.norm(pts, axis=1) - np.linalg.norm(truth["points"][:truth["n_points"]], axis=1)
        s_r = [np.sqrt(max(u @ Q @ u, 0.0)) for p, Q in res.point_covariance.items()
               for u in [res.block.points[p] / np.linalg.norm(res.block.points[p])]]
        row = {"converged": bool(res.converged), "sigma0": float(res.sigma0), "iterations": len(res.history),
               "orbit_radial_sigma_m": float(np.sqrt(rad @ C @ rad) * 1e3),
               "orbit_radial_error_m": float(err @ rad * 1e3),
               "orbit_in_track_sigma_m": float(np.sqrt(R[0] @ C @ R[0]) * 1e3),
               "orbit_in_track_error_m": float(err @ R[0] * 1e3),
               "point_radius_sigma_m_median": float(np.median(s_r) * 1e3),
               "point_radius_error_rms_m": float(np.sqrt(np.mean(r_err ** 2)) * 1e3),
               "point_radius_error_mean_m": float(np.mean(r_err) * 1e3),
               # what the strip measures of its own relief, the common shift (the orbit's) taken out
               "point_radius_error_rms_about_mean_m": float(np.std(r_err) * 1e3)}
        if res.calibration_covariance is not None:
            ce = res.block.stellar.calibration - truth["calibration"]
            row["calibration_error_arcsec"] = (np.degrees(ce) * 3600).tolist()
            row["calibration_sigma_arcsec"] = (np.degrees(np.sqrt(np.diag(res.calibration_covariance))) * 3600).tolist()
        out[case] = row
    return out
