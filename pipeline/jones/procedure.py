"""`lunarshape reduce`: one site directory → attitude, radii, charts and report (Jones' steps 1–8)."""
import logging
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np
from pipeline.jones.attitude import Geometry, Observations, solve_attitude, MIN_REF_BASE_KM
from pipeline.errors import InputError, SolutionError
from pipeline.io.filmcov import read_film_covariance
from pipeline.geometry.frames import moon_stabilized_matrix
from pipeline.io.site import read_measurements, read_site, read_states
from pipeline.moon import JONES_REFERENCE_SPHERE_KM, SURFACE_RADIUS_RANGE_KM
from pipeline.jones.sitecheck import DEFAULT_TOLERANCE_KM, check_site_states
from pipeline.geometry.orbit import at_exposure
from pipeline.jones.radii import feature_coordinates
from pipeline.jones.screening import flag_inconsistent, studentized_residuals, intersect, reprojection_residuals


log = logging.getLogger("lunarshape.reduce")


@dataclass
class ReduceOptions:
    time_correction: bool = None    # None: on when the site declares truncated times
    max_iter: int = 20
    screen_k: float = 5.0
    screen_passes: int = 5
    min_ref_base_km: float = MIN_REF_BASE_KM
    reference_km: float = JONES_REFERENCE_SPHERE_KM    # reference sphere of the contour chart
    charts: bool = True
    progress: bool = True
    orbit_tolerance_km: float = DEFAULT_TOLERANCE_KM   # states against one two-body orbit per sequence
    # share of the features off the lunar surface beyond which the readings are taken to be wrong
    # as a whole (units, focal length) and the reduction refused; below it they are screened. The
    # measuring's first attitude from unscreened matches allows more (pipeline.measuring.measure)
    max_off_surface_fraction: float = 0.1
    # residuals 100× the stated σ: the σ (or the readings) are wrong. Not lower: a site with truncated
    # times reduced without Jones' step 6 legitimately gives χ²/n ≈ 100 (a study the tests make)
    max_chi2: float = 1e4


@dataclass
class Reduction:
    site: object
    feature_ids: np.ndarray
    radii: object
    attitude: object
    sequences: list
    screened: list
    geometry: Geometry
    observations: Observations
    M: np.ndarray
    residual_mm: np.ndarray
    photo_ids: list
    time_shift_s: float
    summary: dict = field(default_factory=dict)
    states: object = None                 # the site's states.csv as read (pipeline.io.site.read_states)
    observation_line: np.ndarray = None   # measurements.csv line of each observation


def _observations(feature_ids, photo_index, a, b, sigma):
    """Observations sorted by feature with contiguous feature indices 0..n−1."""
    order = np.argsort(feature_ids, kind="stable")
    fu, finv = np.unique(feature_ids[order], return_inverse=True)
    return fu, order, Observations(finv, photo_index[order], a[order], b[order], sigma[order])


def load_inputs(site_dir, orbit_tolerance_km=DEFAULT_TOLERANCE_KM):
    """Read and check every input of a site before anything is computed or written."""
    site = read_site(site_dir)
    states = read_states(Path(site_dir) / "states.csv", site)
    check_site_states(site, states, orbit_tolerance_km)
    meas, duplicates = read_measurements(Path(site_dir) / "measurements.csv", site.camera, states.photo_id)
    _check_spread(meas, site.camera)
    return site, states, meas, duplicates


def _check_spread(meas, camera, fraction=0.1):
    """Readings must spread over the format: all at one point (or in another unit) give no attitude."""
    w, h = camera.format_mm
    da, db = np.ptp(meas.a_mm), np.ptp(meas.b_mm)
    if da < fraction * w or db < fraction * h:
        raise InputError(meas.path, f"the readings span only {da:.3g} × {db:.3g} mm of the {w:g} × {h:g} mm "
                         f"format; expected features spread over the photographs (readings in mm on the film, "
                         "about the principal point)")


def reduce_site(site_dir, options=ReduceOptions()):
    """Run Jones' reduction of one site directory; returns a :class:`Reduction` (nothing written).

    Bad input raises :class:`InputError`; a result outside the physical range, a solution that does
    not converge or is singular, raises :class:`SolutionError` with a diagnosis — never a result.
    """
    site, states, meas, duplicates = load_inputs(site_dir, options.orbit_tolerance_km)
    try:
        return _reduce(site_dir, site, states, meas, duplicates, options)
    except (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError, OverflowError, ValueError) as e:
        if isinstance(e, InputError):
            raise
        log.debug("numerical failure", exc_info=True)
        raise SolutionError(site_dir, f"the reduction failed numerically ({type(e).__name__}: {e}); the "
                            "readings and states do not determine an attitude — check that the features "
                            "are spread over photographs taken from distinct stations") from None


def _screened(meas, i, reason):
    """The screening record of reading ``i`` of ``measurements.csv`` (its line named)."""
    return {"feature_id": meas.feature_id[i], "photo_id": meas.photo_id[i], "line": int(meas.line[i]),
            "reason": reason}


def _exposure_geometry(site, states):
    """Jones' step 2: the stations in the moon-stabilized frame at the exposure times (+0.05 s for
    truncated times). Returns (M, selenographic states, the time shift added, Geometry)."""
    seq_names = list(site.sequences)
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
    st, t, shift = at_exposure(states.state, states.time_s, site.time_truncation_s)
    if shift:
        log.info("exposure times truncated to %.2f s: added %.3f s to each (Jones 1969)",
                 site.time_truncation_s, shift)
    geom = Geometry((st[:, :3] - site.datum_position_km) @ M.T, st[:, 3:] @ M.T,
                    np.array([seq_names.index(s) for s in states.sequence]), site.camera.focal_mm, t)
    return M, st, shift, geom


def _roll_observable(meas, rows, geom, photo_index, n_seq):
    """Roll is solved where three or more features are common to more than one sequence."""
    if n_seq == 1:
        return False
    seq_of_reading = geom.sequence[photo_index]
    pairs = np.unique(np.stack([meas.feature_id[rows], seq_of_reading[rows].astype(str)], 1), axis=0)
    f_of_pair, n_seq_of_f = np.unique(pairs[:, 0], return_counts=True)
    shared = f_of_pair[n_seq_of_f > 1]
    solve_roll = len(shared) >= 3
    log.info("%d sequences solved together; %d features common to more than one: roll %s",
             n_seq, len(shared), "solved" if solve_roll else "not observable, held at 0")
    return solve_roll


def _check_chi2(chi2, meas, options):
    """Residuals 100× their stated σ are refused; 2× is warned of."""
    if chi2 > options.max_chi2:
        raise SolutionError(meas.path, f"the readings' residuals are {np.sqrt(chi2):.1f}× their stated sigma_mm "
                            f"(χ²/n = {chi2:.3g}); expected about 1 — the σ understate the errors by that "
                            "factor, or the readings, states or camera do not belong together")
    if chi2 > 4.0:
        log.warning("χ²/n of the readings is %.2f: their sigma_mm understate the errors by about %.1f×", chi2,
                    np.sqrt(chi2))


def _reduce(site_dir, site, states, meas, duplicates, options):
    film_cov = read_film_covariance(site_dir)
    if film_cov is not None:
        log.info("film reduction's covariance read from the site's film_covariance.npz (%d photographs): "
                 "readings correlated within each photograph", len(film_cov.cov))
    screened = [dict(d, reason="duplicated reading: " + d["reason"]) for d in duplicates]
    seq_names = list(site.sequences)
    M, st, shift, geom = _exposure_geometry(site, states)

    # step 3: screening — features on one photograph, lens distortion
    pidx = states.index()
    photo_index = np.array([pidx[p] for p in meas.photo_id])
    fid, counts = np.unique(meas.feature_id, return_counts=True)
    keep = ~np.isin(meas.feature_id, fid[counts < 2])
    screened += [_screened(meas, i, "feature on one photograph only") for i in np.flatnonzero(~keep)]
    a, b = site.camera.distortion.undistort(meas.a_mm, meas.b_mm)
    dmax = float(np.max(np.hypot(a - meas.a_mm, b - meas.b_mm)))
    log.info("lens distortion removed from %d readings (largest correction %.1f µm)", a.size, dmax * 1e3)
    rows = np.flatnonzero(keep)

    n_seq = len(seq_names)
    solve_roll = _roll_observable(meas, rows, geom, photo_index, n_seq)
    tc = options.time_correction if options.time_correction is not None else site.time_truncation_s > 0
    sigma_t = site.time_truncation_s / np.sqrt(12.0)

    start = None                    # the attitude a screening pass starts from (None: normal)
    for pass_no in range(options.screen_passes + 1):
        fu, order, obs = _observations(meas.feature_id[rows], photo_index[rows], a[rows], b[rows],
                                       meas.sigma_mm[rows])
        src = rows[order]
        if obs.feature.size == 0 or len(fu) < 3:
            raise InputError(meas.path, "fewer than three features on two or more photographs: "
                             "nothing to reduce")
        reading_cov = None
        if film_cov is not None:
            try:
                reading_cov = film_cov.blocks(meas.feature_id[src], meas.photo_id[src])
            except KeyError as e:
                raise InputError(Path(site_dir) / "film_covariance.npz", str(e.args[0])) from None
        res = solve_attitude(obs, geom, n_seq, solve_roll=solve_roll, max_iter=options.max_iter,
                             time_correction=tc, sigma_time_s=sigma_t, min_ref_base_km=options.min_ref_base_km,
                             reading_cov=reading_cov, initial=start,
                             progress=f"{site.name} attitude, pass {pass_no + 1}" if options.progress else False)
        g = Geometry(geom.position_km + geom.velocity_km_s * res.dt_s[:, None], geom.velocity_km_s,
                     geom.sequence, geom.focal_mm, geom.time_s)
        radii = feature_coordinates(obs, g, res.angles_rad, site.datum_position_km, M,
                                    (res.sensitivity_readings, res.sensitivity_times), sigma_t)
        resid = reprojection_residuals(obs, g, res.angles_rad, intersect(obs, g, res.angles_rad))
        _check_solution(res, site_dir, options)
        far = _outside_the_moon(radii, obs, st, site_dir, options.max_off_surface_fraction)
        if far.size:
            # a feature off the Moon or above its stations: its readings screened, the attitude redone
            lo, hi = SURFACE_RADIUS_RANGE_KM
            screened += [_screened(meas, src[r], f"feature's radius {radii.radius_km[f]:.3f} km is outside the "
                                                 f"lunar surface's range {lo:g}–{hi:g} km or above its stations")
                         for f in far for r in np.flatnonzero(obs.feature == f)]
            log.info("screening pass %d: %d features off the lunar surface rejected", pass_no + 1, far.size)
            rows = rows[~np.isin(rows, src[np.isin(obs.feature, far)])]
            continue
        # the next pass from this one's attitude (the first from Jones' normal one): a few readings
        # less barely move it, and it converges in half the iterations. Not from a pass that put
        # features off the Moon: its attitude may be far off.
        start = np.where(np.isfinite(res.angles_rad), res.angles_rad, 0.0)
        reject, score = flag_inconsistent(studentized_residuals(obs, g, res.angles_rad), obs, options.screen_k)
        if reject.size == 0 or pass_no == options.screen_passes:
            break
        screened += [_screened(meas, src[r], f"inconsistent reading: reprojection residual "
                                             f"{np.linalg.norm(resid[r]) * 1e3:.1f} µm = {score[r]:.1f} robust σ")
                     for r in reject]
        log.info("screening pass %d: %d inconsistent readings rejected", pass_no + 1, reject.size)
        rows = rows[~np.isin(rows, src[reject])]
        # a feature left on one photograph is screened too
        fid, counts = np.unique(meas.feature_id[rows], return_counts=True)
        alone = np.isin(meas.feature_id[rows], fid[counts < 2])
        screened += [_screened(meas, r, "feature on one photograph only after screening") for r in rows[alone]]
        rows = rows[~alone]

    if far.size:
        raise SolutionError(site_dir, f"after {options.screen_passes + 1} passes, {far.size} features still lie "
                            "off the lunar surface; check focal_mm and the units of the readings and states")
    chi2 = _chi2_per_dof(resid, obs, res)
    _check_chi2(chi2, meas, options)
    red = Reduction(site, fu, radii, res, seq_names, screened, g, obs, M, resid, states.photo_id, shift,
                    states=states, observation_line=meas.line[src])
    red.summary = summarise(red, tc, dmax)
    red.summary["chi2_per_dof"] = chi2
    red.summary["provenance"] = provenance(site_dir, site)
    return red


def provenance(site_dir, site):
    """What produced a result: version, time, command line, and the SHA-256 of every input file."""
    import datetime
    import hashlib
    import platform
    import sys
    from pipeline import __version__
    files = [Path(site_dir) / f for f in ("site.toml", "states.csv", "measurements.csv", "film_covariance.npz")]
    if site.camera.path:
        files.append(Path(site.camera.path))
    truth = Path(site_dir) / "truth.json"
    seed = None
    if truth.is_file():
        try:
            import json
            seed = json.loads(truth.read_text()).get("seed")
        except ValueError:
            pass
    return {"lunarshape": __version__, "python": platform.python_version(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": " ".join(["lunarshape", *sys.argv[1:]]) if Path(sys.argv[0]).name == "lunarshape" else
            " ".join(sys.argv),
            "site_dir": str(Path(site_dir).resolve()), "simulation_seed": seed,
            "inputs_sha256": {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}}


def _check_solution(res, site_dir, options):
    """A diverged, non-converged or singular attitude is an error with a diagnosis, not a result."""
    cov = res.covariance
    free = res.solved.ravel()
    if not (np.all(np.isfinite(res.angles_rad)) and np.all(np.isfinite(cov))):
        raise SolutionError(site_dir, "the attitude solution is not finite: the condition equations are singular")
    if np.any(np.diag(cov)[free] <= 0):
        raise SolutionError(site_dir, "the attitude's covariance is singular: the readings do not determine "
                            "swing and tilt (features on too few photographs, or all in one place)")
    if not res.converged:
        last = np.max(np.abs(res.history[-1]["corrections_rad"])) if res.history else float("nan")
        raise SolutionError(site_dir, f"the attitude did not converge in {options.max_iter} iterations (last "
                            f"correction {last:.3g} rad): the readings, states and camera are inconsistent")
    big = np.abs(res.angles_rad[res.solved])
    if big.size and big.max() > 1.0:
        raise SolutionError(site_dir, f"the attitude solution has an angle of {big.max():.3f} rad; Jones' "
                            "reduction is for near-vertical photographs (angles of a few hundredths of a rad) — "
                            "check the readings' orientation (a right, b in the direction of flight)")


def _outside_the_moon(radii, obs, st, site_dir, max_fraction):
    """Indices of features whose radius is off the lunar surface or not below every station seeing it."""
    r = radii.radius_km
    station_r = np.linalg.norm(st[:, :3], axis=1)
    lowest = np.full(r.size, np.inf)
    np.minimum.at(lowest, obs.feature, station_r[obs.photo])
    lo, hi = SURFACE_RADIUS_RANGE_KM
    bad = ~np.isfinite(r) | (r < lo) | (r > hi) | (r >= lowest - 1.0)
    if bad.mean() > max_fraction:
        raise SolutionError(site_dir, f"{bad.sum()} of {r.size} features lie off the lunar surface (radii "
                            f"{np.nanmin(r):.1f}–{np.nanmax(r):.1f} km, expected {lo:g}–{hi:g} km): check "
                            "focal_mm, the units of the readings (mm) and of the states (km, km/s)")
    return np.flatnonzero(bad)


def _chi2_per_dof(resid_mm, obs, res):
    """χ² of the reprojection residuals per degree of freedom (2 per reading − 3 per feature − angles)."""
    n_f = int(obs.feature.max()) + 1
    dof = max(2 * obs.a_mm.size - 3 * n_f - int(res.solved.sum()), 1)
    return float(np.sum((resid_mm / obs.sigma_mm[:, None]) ** 2) / dof)


def summarise(red, time_correction, max_distortion_mm):
    r = red.radii
    n = r.radius_km.size
    return {
        "site": red.site.name,
        "n_features": int(n),
        "n_readings": int(red.observations.a_mm.size),
        "n_condition_equations": red.attitude.n_equations,
        "iterations": len(red.attitude.history),
        "converged": red.attitude.converged,
        "weighted_rms_m": red.attitude.weighted_rms_km * 1e3,
        **radii_summary(r),
        "time_correction": bool(time_correction),
        "time_shift_added_s": red.time_shift_s,
        "time_corrections_s": {p: float(d) for p, d in zip(red.photo_ids, red.attitude.dt_s)},
        "max_distortion_correction_um": max_distortion_mm * 1e3,
        "n_screened": len(red.screened),
    }


def radii_summary(r):
    """The summary's statistics of a site's radii (:class:`~pipeline.jones.radii.FeatureRadii`)."""
    n = r.radius_km.size
    return {"mean_radius_km": float(r.radius_km.mean()),
            "sigma_mean_m": float(r.radius_km.std(ddof=1) / np.sqrt(n) * 1e3) if n > 1 else None,
            "sigma_site_mean_m": r.sigma_site_mean_m,
            "median_sigma_mean_m": float(np.median(r.sigma_mean_m)),
            "median_sigma_independent_m": float(np.median(r.sigma_independent_m)),
            "fraction_sigma_below_45m": float(np.mean(r.sigma_mean_m < 45.0))}
