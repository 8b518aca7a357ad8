"""How right a reduction of a simulated site was: its results against the simulation's truth.

Read only once the estimation is done — ``measure`` and ``reduce`` never see ``truth.json`` or the
scans' ``scan_truth.json`` — by ``lunarshape run`` and ``batch`` (the report's truth rows, the
command's last lines, ``truth_comparison.json``) and by the benchmarks (``bench/measure_accuracy.py``).

The truth of a feature:

* of the simulation's own features (a reduction of its readings): ``truth.json``'s radius;
* of a feature the measuring chose on the scans: the ground point where the ray through its pixel
  on its reference photograph — through the *true* framelet transform, state and attitude — meets
  the true terrain (LDEM_4 + the site's crater field, :func:`pipeline.synthetic.terrain.intersect_rays`),
  projected into every other photograph with the true states and attitude for its readings' truth
  (:func:`true_readings`).

Compared (:func:`compare`): each solved attitude angle's error and z = error / σ; the mean radius
against the truth at the same features, with the site mean's σ; the per-feature radius error RMS
and χ²/n against each feature's σ of the mean; for scans, the readings' errors against their σ
(:func:`reading_stats`).
"""
import csv
import json
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import image_vector, project, rotation
from pipeline.geometry.frames import moon_stabilized_matrix
from pipeline.io.site import read_site
from pipeline.synthetic.terrain import CraterField, intersect_rays

#: χ²₂ at 99.73 % (the 2-D "within 3σ" of a reading)
CHI2_2_9973 = 11.829


def _csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def true_readings(site_dir, measured_dir, surfaces=("terrain",)):
    """Per reading of measurements.csv: measured (a, b), σ, true (a, b), range (km), is-reference.

    Returns (rows, X, truth): X the features' true ground points (selenographic, km). With
    ``surfaces`` = ("terrain", "drawn") the files are read once and rows and X are dicts by
    surface: "drawn" puts the reference rays on the ground as the renderer draws it (the terrain
    at the lattice's nodes, bilinear between them: :func:`pipeline.synthetic.scene.drawn_radius_km`)
    rather than on the terrain itself — how much of an error is the truth's own definition."""
    site_dir, measured_dir = Path(site_dir), Path(measured_dir)
    site = read_site(site_dir)
    truth = json.loads((site_dir / "truth.json").read_text())
    cam = site.camera
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
    craters = CraterField.generate(**truth["craters"])
    seq = site.sequence_of
    rot = {p: rotation(*(truth["attitude"][seq[p]][k] for k in ("swing_rad", "tilt_rad", "roll_rad"))) for p in seq}
    station = {p: np.array(truth["photos"][p]["state_true"][:3]) for p in seq}
    st_cache = {}

    def scan_truth(p):
        if p not in st_cache:
            st_cache[p] = json.loads((site_dir / "scans" / p / "scan_truth.json").read_text())
        return st_cache[p]

    def radius_fn(surface):
        if surface == "terrain":
            return None
        if surface == "drawn":
            from framelets.render import RenderOptions
            from pipeline.synthetic.scene import drawn_radius_km
            return lambda lat, lon: drawn_radius_km(lat, lon, craters, RenderOptions().ground_step_m)
        raise ValueError(f"surface {surface!r}: 'terrain' or 'drawn'")

    refs = {r["feature_id"]: r for r in _csv(measured_dir / "matching.csv") if r["status"] == "reference"}
    fids = list(refs)
    origins, dirs = [], []
    for fid in fids:
        r = refs[fid]
        fr = scan_truth(r["photo_id"])["framelets"][int(r["framelet"]) - 1]
        T = np.array(fr["pixel_to_photo"])
        a, b = T @ [float(r["u_px"]), float(r["v_px"]), 1.0]
        ai, bi = cam.distortion.undistort(a, b)
        dirs.append((image_vector(ai, bi, cam.focal_mm) @ rot[r["photo_id"]].T) @ M)
        origins.append(station[r["photo_id"]])
    meas = _csv(measured_dir / "measurements.csv")
    rows, Xs = {}, {}
    for surface in surfaces:
        fn = radius_fn(surface)
        P = intersect_rays(np.array(origins), np.array(dirs), craters, radius_fn=fn)[0] if fids else np.zeros((0, 3))
        X = dict(zip(fids, P))
        out = []
        for r in meas:
            fid, p = r["feature_id"], r["photo_id"]
            rho = (X[fid] - station[p]) @ M.T
            a, b = project(rho, rot[p], cam.focal_mm)
            a, b = cam.distortion.distort(a, b)
            out.append((fid, p, float(r["a_mm"]), float(r["b_mm"]), float(r["sigma_mm"]), float(a), float(b),
                        float(np.linalg.norm(rho)), refs[fid]["photo_id"] == p))
        rows[surface], Xs[surface] = out, X
    if tuple(surfaces) == ("terrain",):
        return rows["terrain"], Xs["terrain"], truth
    return rows, Xs, truth


def reading_stats(rows, focal_mm):
    """The readings' errors against their σ (rows of :func:`true_readings`), for all readings, the
    matched ones and the references: fraction within 3σ (each coordinate, and 2-D), χ² per
    coordinate, pointing RMS and median at lunar scale (m), median σ (m), largest error (σ)."""
    e = np.array([[r[2] - r[5], r[3] - r[6]] for r in rows])
    s = np.array([r[4] for r in rows])
    rng = np.array([r[7] for r in rows])
    ref = np.array([r[8] for r in rows])
    m_per_mm = rng / focal_mm * 1e3
    out = {}
    for name, sel in (("all", np.ones(len(rows), bool)), ("matched", ~ref), ("reference", ref)):
        if not sel.any():
            continue
        es, ss = e[sel], s[sel]
        z2 = (es ** 2).sum(1) / ss ** 2
        out[name] = {"n": int(sel.sum()),
                     "within_3sigma_each": float(np.mean(np.all(np.abs(es) <= 3 * ss[:, None], 1))),
                     "within_3sigma_2d": float(np.mean(z2 <= CHI2_2_9973)),
                     "chi2_per_coordinate": float(np.mean(z2) / 2),
                     "pointing_rms_m": float(np.sqrt(np.mean((es * m_per_mm[sel, None]) ** 2))),
                     "pointing_median_m": float(np.median(np.hypot(*es.T) * m_per_mm[sel] / np.sqrt(2))),
                     "sigma_median_m": float(np.median(ss * m_per_mm[sel])),
                     "max_error_sigma": float(np.sqrt(z2.max() / 2))}
    return out


def compare(red, truth, true_radius_km, surface, readings=None):
    """The reduction ``red`` (:class:`~pipeline.jones.procedure.Reduction`) against the truth.

    Parameters
    ----------
    red : Reduction
    truth : dict
        ``truth.json`` of the simulated site (its ``attitude``).
    true_radius_km : ndarray (n_features,)
        The true radius of each of ``red.feature_ids``.
    surface : str
        Where those radii come from, for the reader.
    readings : dict, optional
        :func:`reading_stats` of the measured readings (a run from scans).

    Returns
    -------
    dict
        ``attitude`` (per sequence and angle: estimate, σ, truth, error, z), ``mean_radius``
        (estimate, truth, error, σ of the site mean, error / σ), ``features`` (n, radius error RMS,
        mean error, χ²/n against each feature's σ of the mean and against the full covariance),
        ``surface``, ``readings``.
    """
    sig = red.attitude.sigma_rad()
    att = {}
    for i, s in enumerate(red.sequences):
        for k, a in enumerate(("swing", "tilt", "roll")):
            if red.attitude.solved[i, k]:
                v, t = float(red.attitude.angles_rad[i, k]), float(truth["attitude"][s][f"{a}_rad"])
                att[f"{s}.{a}"] = {"estimate_rad": v, "sigma_rad": float(sig[i, k]), "truth_rad": t,
                                   "error_rad": v - t, "z": (v - t) / float(sig[i, k])}
    rad = red.radii
    tr = np.asarray(true_radius_km, float)
    err_m = (rad.radius_km - tr) * 1e3
    mean_err = float(rad.radius_km.mean() - tr.mean()) * 1e3
    s_site = float(rad.sigma_site_mean_m)
    return {"surface": surface,
            "attitude": att,
            "mean_radius": {"estimate_km": float(rad.radius_km.mean()), "truth_km": float(tr.mean()),
                            "error_m": mean_err, "sigma_site_mean_m": s_site,
                            "error_over_sigma": mean_err / s_site if s_site > 0 else float("nan")},
            "features": {"n": int(tr.size), "radius_error_rms_m": float(np.sqrt(np.mean(err_m ** 2))),
                         "radius_error_mean_m": float(err_m.mean()),
                         "chi2_per_feature": float(np.mean((err_m / rad.sigma_mean_m) ** 2)),
                         # own readings and the part common to the site together (Woodbury)
                         "chi2_full_covariance": float(rad.chi2(err_m) / tr.size) if tr.size else None},
            "readings": readings}


def compare_site(red, site_dir, measured_dir=None):
    """:func:`compare` for a simulated site ``site_dir`` (its ``truth.json``): the truth of its own
    features, or with ``measured_dir`` (``lunarshape measure``'s output) of the features measured on
    its scans (:func:`true_readings`), with the readings' statistics."""
    site_dir = Path(site_dir)
    if measured_dir is None:
        truth = json.loads((site_dir / "truth.json").read_text())
        tr = [truth["features"][f]["radius_km"] for f in red.feature_ids]
        return compare(red, truth, tr, "truth.json's features")
    rows, X, truth = true_readings(site_dir, measured_dir)
    tr = [float(np.linalg.norm(X[f])) for f in red.feature_ids]
    stats = reading_stats(rows, read_site(site_dir).camera.focal_mm)
    return compare(red, truth, tr, "the true terrain at the measured features (their reference rays)", stats)


def reduction_stats(measured_dir, X, truth):
    """The benchmarks' reduction of ``measured_dir`` against the truth points ``X`` (selenographic
    km by feature): swing and tilt errors with σ and z, mean radius error, radius RMS."""
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    red = reduce_site(measured_dir, ReduceOptions(charts=False, progress=False))
    tr = np.array([np.linalg.norm(X[f]) for f in red.feature_ids])
    c = compare(red, truth, tr, "terrain")
    angles = {k: {"error_rad": v["error_rad"], "sigma_rad": v["sigma_rad"], "z": v["z"]} for k, v in c["attitude"].items()}
    return red, {"angles": angles, "n_features": c["features"]["n"], "mean_radius_error_m": c["mean_radius"]["error_m"],
                 "sigma_site_mean_m": c["mean_radius"]["sigma_site_mean_m"],
                 "radius_rms_m": c["features"]["radius_error_rms_m"], "screened": len(red.screened)}
