"""A simulated Apollo 15-like mapping strip and what Light's constraints give it (Light 1972, 1972b).

One pass of a terrain camera (76.2 mm on 114.3 mm, 4.5 in) at ``altitude_km`` on a circular orbit,
frames every ``interval_s`` (78 % forward overlap at 111 km), each looking at the ground beneath
it; ground points on the LOLA LDEM_4 surface (:func:`pipeline.synthetic.terrain.ldem4_radius_km`), read on
every frame they fall on; an altimeter distance to the point on each frame's axis (its terminus,
read at the principal point and transferred to its neighbours); the attitude of each frame
observed through a stellar camera at an unknown calibration; the stations on the orbit within the
1 ms timing (±2.3 m in track, Light 1972 Table 1), and the orbit's state known from tracking.

:func:`study` adjusts the same readings five ways (:data:`CASES`) — the stations from the tracked
ephemeris weighted as independent (no orbit), the stations bound to the tracked orbit, then with
the altimeter, with the stellar camera, and with both — and states for each the σ (from the
adjustment's covariance) and the true error of the orbit's radius and in-track position, of the
stations, of the points' radii and planimetric positions, and of the calibration;
:func:`montecarlo` draws the errors anew many times over one geometry. Frames: the Moon's body-fixed frame (km); the strip is
centred at (0°, ``centre_lon_deg``), away from ±x where Kenefick's φ = ±90° (gimbal lock).

References
----------
Light, D. L. (1972), Photo geodesy from Apollo, Table 1 (mapping system and its accuracies).
Light, D. L. (1972b), Altimeter observations as orbital constraints for lunar mapping.
"""
from dataclasses import dataclass, replace

import numpy as np

from pipeline.moon import GM_KM3_S2, OMEGA_RAD_S
from pipeline.bundle.block import Block, Prior
from pipeline.bundle.orbitbound import Pass, Ranges, orbit_axes, stations
from pipeline.bundle.rotation import angles_of, looking_at, orientation
from pipeline.synthetic.precision import project
from pipeline.bundle.stellar import StellarAttitudes


@dataclass
class Strip:
    """A strip design (``samples/adjust/*.toml``; keys in :func:`pipeline.synthetic.config.read_strip`)."""

    focal_mm: float = 76.2
    format_mm: float = 114.3
    altitude_km: float = 111.0
    inclination_deg: float = 26.0
    centre_lon_deg: float = 90.0
    frames: int = 40
    interval_s: float = 22.0
    frames_per_pass: int = 160           # the sunlit half of a revolution at 111 km and 22 s: a pass each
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
    from pipeline.synthetic.terrain import intersect_rays
    P, _ = intersect_rays(origin_km, u)
    return P, np.linalg.norm(P - origin_km, axis=1)


def build(d, rng, noise=None):
    """The strip's true geometry and its observations: (block with true values, truth dict).

    ``rng`` draws the geometry (where the points are), ``noise`` (default ``rng``) the errors: the
    stations off the orbit, the readings, the altimeter, the stellar attitudes, the tracking — so a
    Monte Carlo can keep one geometry and draw new errors."""
    noise = rng if noise is None else noise
    r0 = 1737.4 + d.altitude_km
    lam, inc = np.radians(d.centre_lon_deg), np.radians(d.inclination_deg)
    east = np.array([-np.sin(lam), np.cos(lam), 0.0])
    up = np.array([np.cos(lam), np.sin(lam), 0.0])
    v_in = np.sqrt(GM_KM3_S2 / r0) * (np.cos(inc) * east + np.sin(inc) * np.array([0, 0, 1.0]))
    X0 = r0 * up
    state = np.r_[X0, v_in - np.cross([0, 0, OMEGA_RAD_S], X0)]          # body-fixed at the epoch
    times = (np.arange(d.frames) - (d.frames - 1) / 2) * d.interval_s
    X, _, V = stations(state, 0.0, times)
    Xc = X + noise.normal(0, d.timing_in_track_m * 1e-3, d.frames)[:, None] * V / np.linalg.norm(V, axis=1, keepdims=True)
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
    b = Block(photo, point, obs + noise.normal(0, sig, obs.shape), sig, inner, ext, allp,
              inner_free=np.zeros(8, bool),
              photo_ids=[f"F{k + 1:03d}" for k in range(d.frames)],
              point_ids=[f"Q{k + 1}" for k in range(n_pts)] + [f"T{k + 1:03d}" for k in range(d.frames)])
    ranges = Ranges(np.arange(d.frames), n_pts + np.arange(d.frames),
                    dist + noise.normal(0, d.altimeter_sigma_m * 1e-3, d.frames), d.altimeter_sigma_m * 1e-3)
    s_st = np.radians(d.stellar_sigma_arcsec / 3600.0)
    cal = np.radians(np.asarray(d.calibration_deg, float))
    noisy = np.einsum("nab,nbc->nac", orientation(*noise.normal(0, s_st, (3, d.frames))), T)
    S = np.einsum("ba,nbc->nac", orientation(*cal), noisy)               # Cᵀ · (T observed)
    stellar = StellarAttitudes(np.arange(d.frames), S, s_st, cal)
    cov_pos = (d.tracking_position_m * 1e-3) ** 2 * np.eye(3)
    cov_vel = (d.tracking_velocity_m_s * 1e-3) ** 2 * np.eye(3)
    prior_cov = np.zeros((8, 8))
    prior_cov[:3, :3], prior_cov[3:6, 3:6] = cov_pos, cov_vel
    prior_cov[6, 6] = prior_cov[7, 7] = 1.0
    # a pass per ``frames_per_pass`` frames (the sunlit half of a revolution: a pass spanning a whole
    # revolution was measured to leave the normal equations near-singular in its velocity), each
    # with its own tracked state at its first exposure; one pass: the epoch 0
    passes, states = [], []
    starts = range(0, d.frames, d.frames_per_pass)
    for k, i0 in enumerate(starts):
        idx = np.arange(i0, min(i0 + d.frames_per_pass, d.frames))
        t0 = 0.0 if len(starts) == 1 else float(times[idx[0]])
        if t0 == 0.0:
            st = state
        else:
            X0, _, V0 = stations(state, 0.0, [t0])
            st = np.r_[X0[0], V0[0]]
        R = orbit_axes(st[:3], st[3:])                                     # in-track, cross, radial
        tracked = np.r_[st + np.r_[noise.normal(0, d.tracking_position_m * 1e-3, 3),
                                   noise.normal(0, d.tracking_velocity_m_s * 1e-3, 3)], 0.0, 0.0]
        station_cov = np.einsum("ji,jk,kl->il", R, np.diag([(d.timing_in_track_m * 1e-3) ** 2, 1e-8, 1e-8]), R)
        passes.append(Pass(idx, times[idx], t0, tracked, prior=Prior.from_covariance(tracked, prior_cov),
                           station_cov_km2=station_cov, name="strip" if len(starts) == 1 else f"rev{k + 1}"))
        states.append(st)
    truth = {"state": state, "states": states, "velocities": V, "exterior": ext.copy(), "points": allp.copy(), "calibration": cal,
             "n_points": n_pts}
    return b, ranges, stellar, passes, truth


def _start(b, rng):
    """The block's start values: exposures 1 mrad and 100 m off, points 100 m off."""
    s = b.copy()
    s.exterior[:, :3] += rng.normal(0, 1e-3, s.exterior[:, :3].shape)
    s.exterior[:, 3:] += rng.normal(0, 0.1, s.exterior[:, 3:].shape)
    s.points += rng.normal(0, 0.1, s.points.shape)
    return s


#: how far the stellar calibration starts from the truth (deg): it is solved, not given
CALIBRATION_START_OFF_DEG = 0.3
#: the cases of :func:`study`, each adding a constraint to the one before (the altimeter alone too)
CASES = ("photographs", "orbit", "orbit+altimeter", "orbit+stellar", "orbit+altimeter+stellar")


def _case(start, passes, ranges, stellar, d, case):
    """The start block with the constraints of ``case``. "photographs": the classical strip without
    the orbit — each station observed on its own where the tracked ephemeris puts it, weighted by the
    tracking's position σ (the stations' errors are the tracked orbit's, common to all of them, and
    this weighting does not know it); otherwise the stations bound to the tracked orbit with its
    covariance, plus the altimeter and / or the stellar camera (its calibration started 0.3° off)."""
    s = start.copy()
    if case == "photographs":
        sig = d.tracking_position_m * 1e-3
        X = np.zeros((s.n_photos, 3))
        for p in passes:
            X[p.photos] = p.stations()[0]
        w = np.zeros((s.n_photos, 6, 6))
        w[:, 3:, 3:] = np.eye(3) / sig ** 2
        s.exterior_prior = Prior(np.c_[np.zeros((s.n_photos, 3)), X], w)
        return s
    s.passes = [replace(p, value=p.value.copy()) for p in passes]
    if "altimeter" in case:
        s.ranges = ranges
    if "stellar" in case:
        s.stellar = replace(stellar, calibration=stellar.calibration + np.radians(CALIBRATION_START_OFF_DEG))
    return s


def _errors(res, truth, sample):
    """Errors and σ of the stations (in-track, cross-track, radial) and of sampled points (east,
    north, up at each point), all in km. ``sample`` must hold points the adjustment determined
    (:func:`_sample`)."""
    R = orbit_axes(truth["exterior"][:, 3:], truth["velocities"])          # each station's own axes
    b = res.block
    e_st = np.einsum("nab,nb->na", R, b.exterior[:, 3:] - truth["exterior"][:, 3:])
    C = np.array([res.exterior_covariance[j][3:, 3:] for j in range(b.n_photos)])
    s_st = np.sqrt(np.einsum("nab,nbc,nac->na", R, C, R))
    e_pt, s_pt = [], []
    for p in sample:
        u = truth["points"][p] / np.linalg.norm(truth["points"][p])
        east = np.cross([0.0, 0.0, 1.0], u)
        east /= np.linalg.norm(east)
        A = np.stack([east, np.cross(u, east), u])
        e_pt.append(A @ (b.points[p] - truth["points"][p]))
        s_pt.append(np.sqrt(np.diag(A @ res.point_covariance[p] @ A.T)))
    return e_st, s_st, np.array(e_pt), np.array(s_pt)


def _sample(b, n, k=40):
    """About ``k`` of the first ``n`` points, spread over the strip, each read on two photographs or
    more (a point on one is dropped by the adjustment and has no σ)."""
    pairs = np.unique(b.point * b.n_photos + b.photo)
    seen = np.bincount(pairs // b.n_photos, minlength=b.n_points)[:n] >= 2
    return tuple(int(i) for i in range(0, n, max(1, n // k)) if seen[i])


def _adjust_case(s, n_photos, sample):
    from pipeline.bundle.solver import Options, adjust
    return adjust(s, Options(datum="none", covariance_photos=tuple(range(n_photos)), covariance_points=tuple(sample)))


def simulated(d):
    """The strip of ``d`` as :func:`study` adjusts it: (block, ranges, stellar, passes, truth, start block)."""
    rng = np.random.default_rng(d.seed)
    b, ranges, stellar, passes, truth = build(d, rng)
    return b, ranges, stellar, passes, truth, _start(b, rng)


def study(d, cases=CASES):
    """Adjust the strip with each set of constraints; returns a dict per case (see the module docstring)."""
    b, ranges, stellar, passes, truth, start = simulated(d)
    R = orbit_axes(truth["states"][0][:3], truth["states"][0][3:])        # the first pass's epoch
    n = truth["n_points"]
    sample = _sample(b, n)
    out = {"readings": int(b.n_obs), "frames": int(b.n_photos), "points": int(n)}
    for case in cases:
        res = _adjust_case(_case(start, passes, ranges, stellar, d, case), b.n_photos, sample)
        e_st, s_st, e_pt, s_pt = _errors(res, truth, sample)
        pts = res.block.points[:n]
        dp = pts - truth["points"][:n]
        up = truth["points"][:n] / np.linalg.norm(truth["points"][:n], axis=1, keepdims=True)
        r_err = np.sum(dp * up, axis=1)
        plan = dp - r_err[:, None] * up
        row = {"converged": bool(res.converged), "sigma0": float(res.sigma0), "iterations": len(res.history),
               "point_planimetric_error_rms_m": float(np.sqrt(np.mean(np.sum(plan ** 2, axis=1))) * 1e3),
               "point_planimetric_sigma_m_median": float(np.median(np.hypot(s_pt[:, 0], s_pt[:, 1])) * 1e3),
               "point_radius_sigma_m_median": float(np.median(s_pt[:, 2]) * 1e3),
               "point_radius_error_rms_m": float(np.sqrt(np.mean(r_err ** 2)) * 1e3),
               "point_radius_error_mean_m": float(np.mean(r_err) * 1e3),
               # what the strip measures of its own relief, the common shift (the orbit's) taken out
               "point_radius_error_rms_about_mean_m": float(np.std(r_err) * 1e3),
               "station_radial_error_rms_m": float(np.sqrt(np.mean(e_st[:, 2] ** 2)) * 1e3),
               "station_radial_sigma_m_median": float(np.median(s_st[:, 2]) * 1e3)}
        if res.block.passes:
            est = res.block.passes[0].value
            C = res.pass_covariance[0][:3, :3]
            err = est[:3] - truth["states"][0][:3]
            row.update({"orbit_radial_sigma_m": float(np.sqrt(R[2] @ C @ R[2]) * 1e3),
                        "orbit_radial_error_m": float(err @ R[2] * 1e3),
                        "orbit_in_track_sigma_m": float(np.sqrt(R[0] @ C @ R[0]) * 1e3),
                        "orbit_in_track_error_m": float(err @ R[0] * 1e3)})
        if res.calibration_covariance is not None:
            ce = res.block.stellar.calibration - truth["calibration"]
            row["calibration_error_arcsec"] = (np.degrees(ce) * 3600).tolist()
            row["calibration_sigma_arcsec"] = (np.degrees(np.sqrt(np.diag(res.calibration_covariance))) * 3600).tolist()
        out[case] = row
    return out


def montecarlo(d, trials, case="orbit+altimeter+stellar", n_sample=40, progress=False):
    """The strip's geometry kept, its errors drawn ``trials`` times and adjusted with ``case``:
    the scatter of every station's and sampled point's errors over the trials against the σ the
    adjustment states (the RMS of its σ over the trials), per component.

    Returns a dict: per component ("station_in_track", "station_cross_track", "station_radial",
    "point_east", "point_north", "point_up") the median, smallest and largest ratio
    scatter / σ over the parameters, and the pooled ratio √(mean of (error/σ)²) over parameters and
    trials; with ``trials`` trials a ratio's own sampling error is about 1/√(2·trials).
    """
    E = {k: [] for k in ("station", "point")}
    S = {k: [] for k in ("station", "point")}
    sigma0 = []
    it = range(trials)
    if progress:
        from pipeline.io.progress import bar as progress_bar
        it = progress_bar(it, desc=f"strip Monte Carlo ({case})", unit="trial")
    for t in it:
        noise = np.random.default_rng([d.seed, t])
        # the same seed draws the same geometry every trial; the errors come from the trial's own stream
        b, ranges, stellar, passes, truth = build(d, np.random.default_rng(d.seed), noise)
        sample = _sample(b, truth["n_points"], n_sample)
        res = _adjust_case(_case(_start(b, noise), passes, ranges, stellar, d, case), b.n_photos, sample)
        e_st, s_st, e_pt, s_pt = _errors(res, truth, sample)
        E["station"].append(e_st)
        S["station"].append(s_st)
        E["point"].append(e_pt)
        S["point"].append(s_pt)
        sigma0.append(res.sigma0)
    out = {"trials": trials, "case": case, "frames": d.frames, "sigma0_mean": float(np.mean(sigma0))}
    names = {"station": ("in_track", "cross_track", "radial"), "point": ("east", "north", "up")}
    for k in ("station", "point"):
        e, s = np.array(E[k]), np.array(S[k])                  # (trials, n, 3)
        scatter = np.sqrt(np.mean(e ** 2, axis=0))              # about the truth: the mean error counts
        pred = np.sqrt(np.mean(s ** 2, axis=0))
        ratio = scatter / pred
        for c, name in enumerate(names[k]):
            out[f"{k}_{name}"] = {"median_ratio": float(np.median(ratio[:, c])), "min_ratio": float(ratio[:, c].min()),
                                  "max_ratio": float(ratio[:, c].max()),
                                  "pooled_ratio": float(np.sqrt(np.mean((e[..., c] / s[..., c]) ** 2))),
                                  "rms_error_m": float(np.sqrt(np.mean(e[..., c] ** 2)) * 1e3),
                                  "median_sigma_m": float(np.median(pred[:, c]) * 1e3)}
    return out
