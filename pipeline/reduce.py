"""`lunarshape reduce`: one site directory → attitude, radii, charts and report (Jones' steps 1–8)."""
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .attitude import Geometry, Observations, solve_attitude, time_constraint_basis, ANGLES
from .errors import InputError
from .filmcov import read_film_covariance
from .frames import moon_stabilized_matrix
from .io import (FEATURE_COLUMNS, read_measurements, read_site, read_states, write_csv, write_json)
from .orbit import propagate_each
from .radii import feature_coordinates
from .screening import flag_inconsistent, studentized_residuals, intersect, reprojection_residuals

log = logging.getLogger("lunarshape.reduce")


@dataclass
class ReduceOptions:
    time_correction: bool = None    # None: on when the site declares truncated times
    max_iter: int = 20
    screen_k: float = 5.0
    screen_passes: int = 5
    min_ref_base_km: float = 1.0
    reference_km: float = 1735.0    # reference sphere of the contour chart
    charts: bool = True
    progress: bool = True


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


def _observations(feature_ids, photo_index, a, b, sigma):
    """Observations sorted by feature with contiguous feature indices 0..n−1."""
    order = np.argsort(feature_ids, kind="stable")
    fu, finv = np.unique(feature_ids[order], return_inverse=True)
    return fu, order, Observations(finv, photo_index[order], a[order], b[order], sigma[order])


def load_inputs(site_dir):
    """Read and check every input of a site before anything is computed or written."""
    site = read_site(site_dir)
    states = read_states(Path(site_dir) / "states.csv", site)
    meas, duplicates = read_measurements(Path(site_dir) / "measurements.csv", site.camera, states.photo_id)
    return site, states, meas, duplicates


def reduce_site(site_dir, options=ReduceOptions()):
    """Run Jones' reduction of one site directory; returns a :class:`Reduction` (nothing written)."""
    site, states, meas, duplicates = load_inputs(site_dir)
    film_cov = read_film_covariance(site_dir)
    if film_cov is not None:
        log.info("film reduction's covariance read from %s: readings correlated within each photograph",
                 Path(site_dir) / "film_covariance.npz")
    screened = [dict(d, reason="duplicated reading: " + d["reason"]) for d in duplicates]
    seq_names = list(site.sequences)
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)

    # step 2: states in the moon-stabilized frame, at the exposure times (+0.05 s for truncated times)
    shift = site.time_truncation_s / 2.0
    st, t = states.state, states.time_s + shift
    if shift:
        st = propagate_each(st, np.full(len(t), shift))
        log.info("exposure times truncated to %.2f s: added %.3f s to each (Jones 1969)",
                 site.time_truncation_s, shift)
    geom = Geometry((st[:, :3] - site.datum_position_km) @ M.T, st[:, 3:] @ M.T,
                    np.array([seq_names.index(s) for s in states.sequence]), site.camera.focal_mm, t)

    # step 3: screening — features on one photograph, lens distortion
    pidx = states.index()
    photo_index = np.array([pidx[p] for p in meas.photo_id])
    fid, counts = np.unique(meas.feature_id, return_counts=True)
    keep = ~np.isin(meas.feature_id, fid[counts < 2])
    for i in np.flatnonzero(~keep):
        screened.append({"feature_id": meas.feature_id[i], "photo_id": meas.photo_id[i],
                         "line": int(meas.line[i]), "reason": "feature on one photograph only"})
    a, b = site.camera.distortion.undistort(meas.a_mm, meas.b_mm)
    dmax = float(np.max(np.hypot(a - meas.a_mm, b - meas.b_mm)))
    log.info("lens distortion removed from %d readings (largest correction %.1f µm)", a.size, dmax * 1e3)
    rows = np.flatnonzero(keep)

    n_seq = len(seq_names)
    solve_roll = False
    if n_seq > 1:
        seq_of_reading = geom.sequence[photo_index]
        pairs = np.unique(np.stack([meas.feature_id[rows], seq_of_reading[rows].astype(str)], 1), axis=0)
        f_of_pair, n_seq_of_f = np.unique(pairs[:, 0], return_counts=True)
        shared = f_of_pair[n_seq_of_f > 1]
        solve_roll = len(shared) >= 3
        log.info("%d sequences solved together; %d features common to more than one: roll %s",
                 n_seq, len(shared), "solved" if solve_roll else "not observable, held at 0")
    tc = options.time_correction if options.time_correction is not None else site.time_truncation_s > 0
    sigma_t = site.time_truncation_s / np.sqrt(12.0)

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
                             reading_cov=reading_cov,
                             progress=f"{site.name} attitude, pass {pass_no + 1}" if options.progress else False)
        g = Geometry(geom.position_km + geom.velocity_km_s * res.dt_s[:, None], geom.velocity_km_s,
                     geom.sequence, geom.focal_mm, geom.time_s)
        P = time_constraint_basis(geom)[1] if tc else None
        radii = feature_coordinates(obs, g, res.angles_rad, site.datum_position_km, M, res.covariance,
                                    sigma_t, P)
        resid = reprojection_residuals(obs, g, res.angles_rad, intersect(obs, g, res.angles_rad))
        reject, score = flag_inconsistent(studentized_residuals(obs, g, res.angles_rad), obs, options.screen_k)
        if reject.size == 0 or pass_no == options.screen_passes:
            break
        for r in reject:
            i = src[r]
            screened.append({"feature_id": meas.feature_id[i], "photo_id": meas.photo_id[i],
                             "line": int(meas.line[i]),
                             "reason": f"inconsistent reading: reprojection residual "
                                       f"{np.linalg.norm(resid[r]) * 1e3:.1f} µm = {score[r]:.1f} robust σ"})
        log.info("screening pass %d: %d inconsistent readings rejected", pass_no + 1, reject.size)
        rows = rows[~np.isin(rows, src[reject])]
        # a feature left on one photograph is screened too
        fid, counts = np.unique(meas.feature_id[rows], return_counts=True)
        alone = np.isin(meas.feature_id[rows], fid[counts < 2])
        for r in rows[alone]:
            screened.append({"feature_id": meas.feature_id[r], "photo_id": meas.photo_id[r],
                             "line": int(meas.line[r]),
                             "reason": "feature on one photograph only after screening"})
        rows = rows[~alone]

    red = Reduction(site, fu, radii, res, seq_names, screened, g, obs, M, resid, states.photo_id, shift)
    red.summary = summarise(red, tc, dmax)
    return red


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
        "mean_radius_km": float(r.radius_km.mean()),
        "sigma_mean_m": float(r.radius_km.std(ddof=1) / np.sqrt(n) * 1e3) if n > 1 else None,
        "sigma_site_mean_m": r.sigma_site_mean_m,
        "median_sigma_mean_m": float(np.median(r.sigma_mean_m)),
        "fraction_sigma_below_45m": float(np.mean(r.sigma_mean_m < 45.0)),
        "time_correction": bool(time_correction),
        "time_shift_added_s": red.time_shift_s,
        "time_corrections_s": {p: float(d) for p, d in zip(red.photo_ids, red.attitude.dt_s)},
        "max_distortion_correction_um": max_distortion_mm * 1e3,
        "n_screened": len(red.screened),
    }


def attitude_document(red):
    """``attitude.json`` of the SPEC contract."""
    res = red.attitude
    sig = res.sigma_rad()
    seqs = {}
    for i, name in enumerate(red.sequences):
        d = {}
        for k, ang in enumerate(ANGLES):
            solved = bool(res.solved[i, k])
            d[f"{ang}_rad"] = float(res.angles_rad[i, k]) if solved else None
            d[f"sigma_{ang}_rad"] = float(sig[i, k]) if solved else None
        d["iterations"] = [{"iteration": h["iteration"], "weighted_rms_m": h["weighted_rms_m"],
                            **{f"d{ang}_rad": h["corrections_rad"][i][k] for k, ang in enumerate(ANGLES)}}
                           for h in res.history]
        d["photos"] = red.site.sequences[name]
        seqs[name] = d
    cov_names = [f"{s}.{a}" for s in red.sequences for a in ANGLES]
    return {"site": red.site.name, "sequences": seqs, "converged": res.converged,
            "n_condition_equations": res.n_equations, "weighted_rms_m": res.weighted_rms_km * 1e3,
            "covariance_rad2": {"parameters": cov_names, "matrix": res.covariance.tolist()},
            "time_correction_s": red.summary["time_corrections_s"],
            "screened": len(red.screened)}


def write_outputs(red, out_dir, options=ReduceOptions()):
    """Write attitude.json, features.csv, screening.csv, summary.json, plots, chart and report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    r = red.radii
    write_json(out / "attitude.json", attitude_document(red))
    rows = [(red.feature_ids[i], int(r.n_photos[i]), float(r.lat_deg[i]), float(r.lon_deg[i]),
             float(r.radius_km[i]), float(r.sigma_mean_m[i]), *map(float, r.xyz_km[i]),
             float(r.sigma_sample_m[i]) if np.isfinite(r.sigma_sample_m[i]) else "")
            for i in range(r.radius_km.size)]
    write_csv(out / "features.csv", FEATURE_COLUMNS + ["sigma_sample_m"], rows)
    write_csv(out / "screening.csv", ["feature_id", "photo_id", "line", "reason"],
              [(s["feature_id"], s["photo_id"], s["line"], s["reason"]) for s in red.screened])
    write_json(out / "summary.json", red.summary)
    if options.charts:
        from . import plots
        from contour import chart, report
        plots.convergence(red, out / "convergence.png")
        plots.sigma_histogram(red, out / "sigma_mean.png")
        plots.residuals(red, out / "residuals.png")
        chart.site_chart(red, out, reference_km=options.reference_km)
        report.site_report(red, out)
    log.info("wrote %s", out)
    return out
