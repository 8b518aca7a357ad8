"""The measuring on scans (``lunarshape measure``) against the renderer's truth.

    python bench/measure_accuracy.py SITE_DIR MEASURED_DIR [--json FILE] [--no-reduce] [--blunders]

SITE_DIR is the rendered site (``truth.json``, ``scans/<photo>/scan_truth.json``), MEASURED_DIR the
output of ``lunarshape measure`` (``measurements.csv``, ``matching.csv``). The truth of an
automatically chosen feature: the ground point where the ray through its pixel on its reference
photograph (through the *true* framelet transform, true state and attitude) meets the true terrain
(LDEM_4 + the site's crater field, :func:`pipeline.synthetic.terrain.intersect_rays`), projected into every
other photograph with the true states and attitude, lens distortion applied. Reported:

* features, readings, against the site's Jones Table I count (``samples/sites/<site>.toml``);
* the readings' errors against their σ: fraction within 3σ (each coordinate, and 2-D:
  |e|² / σ² ≤ χ²₂(99.73 %) = 11.83), χ²/n; pointing RMS at lunar scale (m);
* ``drawn_surface``: the same truth on the ground as the renderer draws it (bilinear between the
  15 m lattice's nodes, :func:`pipeline.synthetic.scene.drawn_radius_km`) — the features' true heights on it
  against the terrain's, and the matched readings' pointing RMS against it;
* the reduction of MEASURED_DIR (``reduce_site``): swing, tilt errors and z, the mean radius
  against the truth surface at the measured features;
* ``--blunders``: 5 % of the readings (not the references) displaced by 5–50σ in a random
  direction, screened again with the reduced attitude (:func:`pipeline.measuring.closure.screen`): the
  fraction of the displaced rejected and of the clean kept, and the reduction of what is left;
  each displacement's detectability (Baarda's non-centrality in its feature's intersection,
  :func:`noncentralities`), the fraction rejected of those the test detects with 99 % power, the
  number its power predicts rejected, and every displaced reading kept, described; separately,
  2 % of the features carried to the wrong crater of a look-alike pair (:func:`lookalike_stats`),
  the same figures.
"""
import argparse
import csv
import json
import tomllib
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import project, rotation
from pipeline.geometry.frames import moon_stabilized_matrix
from pipeline.io.samples import SAMPLES
from pipeline.io.site import read_site, read_states
from pipeline.io.files import write_json
from pipeline.synthetic.truth_check import (CHI2_2_9973, reading_stats, reduction_stats,  # noqa: F401 (re-exported)
                                            true_readings)



def lambda_for_power(alpha, power=0.99):
    """The non-centrality λ from which the screen's χ²₂ test at ``alpha`` rejects a displacement
    with ``power`` (the issue's "≥ 99 % rejected"): 35.25 at 0.1 %, 27.41 at 1 %; Baarda's usual
    β₀ = 80 % is at 19.66 and 13.88."""
    from scipy.optimize import brentq
    from scipy.stats import ncx2
    from pipeline.measuring.closure import chi2_2_bound
    bound = chi2_2_bound(alpha)
    return float(brentq(lambda lam: ncx2.sf(bound, 2, lam) - power, 0.0, 1e3, xtol=1e-10))


def _csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def separation_stats(rows, focal_mm):
    """Matched readings' errors (m at lunar scale) by the number of photographs between the reading
    and its feature's reference (photo ids ending in their number): RMS across (a) and along (b)
    the track, and the mean along it — the relief inside a window shows as an along-track error
    that grows with the base."""
    ref = {r[0]: r[1] for r in rows if r[8]}
    out = {}
    for r in rows:
        if r[8]:
            continue
        k = abs(int(r[1][1:]) - int(ref[r[0]][1:]))
        out.setdefault(k, []).append(np.array([r[2] - r[5], r[3] - r[6]]) * r[7] / focal_mm * 1e3)
    return {k: {"n": len(v), "rms_a_m": float(np.sqrt(np.mean(np.array(v)[:, 0] ** 2))),
                "rms_b_m": float(np.sqrt(np.mean(np.array(v)[:, 1] ** 2))), "mean_b_m": float(np.mean(np.array(v)[:, 1]))}
            for k, v in sorted(out.items())}


def _measured_features(measured_dir):
    """measurements.csv as :class:`pipeline.measuring.measure.Feature` objects (reference readings marked)."""
    from pipeline.measuring.measure import Feature, Reading
    refs = {r["feature_id"]: r["photo_id"] for r in _csv(Path(measured_dir) / "matching.csv") if r["status"] == "reference"}
    feats = {}
    for r in _csv(Path(measured_dir) / "measurements.csv"):
        fid = r["feature_id"]
        f = feats.setdefault(fid, Feature(fid, refs[fid], 0, np.zeros(2), None))
        s = float(r["sigma_mm"])
        f.readings[r["photo_id"]] = Reading(0, np.zeros(2), np.array([float(r["a_mm"]), float(r["b_mm"])]),
                                            np.eye(2) * s * s, s,
                                            "reference" if refs[fid] == r["photo_id"] else "accepted")
    return feats


def noncentralities(geom, feats, displacement, X):
    """Baarda's non-centrality λ = dᵀ W Q_vv W d of each planted displacement d in its feature's
    forward intersection as planted (all its readings; Förstner 1987): E[T] = 2 + λ for the
    screen's χ²₂ statistic T = vᵀ Q_vv⁻¹ v. A move along the parallax goes mostly into the
    feature's height, leaving little in the residuals, so λ can be far below |d|²/σ².

    Parameters
    ----------
    geom : SiteGeometry (the reduced attitude);  feats : {feature id: Feature} with the planted
    readings in place;  displacement : {(feature id, photo id): (2,) d in mm};  X : {feature id:
    (3,) true ground point, km} (where the partials are taken).

    Returns
    -------
    {(feature id, photo id): λ}
    """
    from pipeline.geometry.site_geometry import reading_jacobians, residual_cofactors
    out = {}
    for fid in sorted({k[0] for k in displacement}):
        f = feats[fid]
        ps = [p for p, r in f.readings.items() if r.status in ("accepted", "reference")]
        J = reading_jacobians(geom, ps, np.repeat(np.asarray(X[fid], float)[None], len(ps), 0))[1]
        C = np.array([f.readings[p].cov_mm for p in ps])
        W = np.linalg.inv(C)
        N_inv = np.linalg.inv(np.einsum("nia,nij,njb->ab", J, W, J))
        Q = residual_cofactors(J, np.broadcast_to(N_inv, (len(ps), 3, 3)), C)
        for i, p in enumerate(ps):
            if (fid, p) in displacement:
                Wd = W[i] @ displacement[(fid, p)]
                out[(fid, p)] = float(Wd @ Q[i] @ Wd)
    return out


def _screen_and_reduce(measured_dir, red, feats, planted, X, truth, displacement=None):
    """Screen ``feats`` with the reduced attitude, then reduce what is left; the planted readings'
    fate and the reduction's figures. With ``displacement`` ({(feature, photo): d mm}) also each
    planted reading's non-centrality (:func:`noncentralities`): the rate rejected among those the
    test detects with 99 % power (λ ≥ :func:`lambda_for_power`), the number the test's power
    predicts rejected (Σ P(χ²₂(λ) > bound), under the stated σ), and every kept one described.
    The screen tests at the significance the measuring used (``measure.json``)."""
    import tempfile
    from pipeline.measuring.options import SCREEN_ALPHA
    from pipeline.measuring.measure import _copy_site, _rows
    from pipeline.measuring.closure import chi2_2_bound, screen
    from pipeline.geometry.site_geometry import SiteGeometry
    from pipeline.io.site import MEASUREMENT_COLUMNS
    from pipeline.io.files import write_csv
    site = read_site(measured_dir)
    states = read_states(Path(measured_dir) / "states.csv", site)
    att = {s: tuple(red.attitude.angles_rad[i]) for i, s in enumerate(red.sequences)}
    geom = SiteGeometry.of(site, states, {s: tuple(0.0 if not np.isfinite(x) else x for x in v) for s, v in att.items()})
    n_clean = sum(1 for f in feats.values() for p, r in f.readings.items() if r.status == "accepted") - len(planted)
    for f in feats.values():        # start point: the reference ray on a sphere
        r = f.readings[f.ref_photo]
        f.X_km = geom.on_sphere(f.ref_photo, r.ab_mm[0], r.ab_mm[1], 1737.0)
    lam = noncentralities(geom, feats, displacement, X) if displacement else None
    mj = Path(measured_dir) / "measure.json"
    alpha = json.loads(mj.read_text()).get("screen_alpha", SCREEN_ALPHA) if mj.is_file() else SCREEN_ALPHA
    bound = chi2_2_bound(alpha)
    screen(geom, list(feats.values()), robust=False, pass_no=2, alpha=alpha)
    kept = {(f.fid, p) for f in feats.values() if len(f.accepted()) >= 3 for p in f.accepted()}
    rej = {(f.fid, p) for f in feats.values() for p, r in f.readings.items() if r.status != "reference"} - kept
    out = {"screen_alpha": alpha, "n_planted": len(planted),
           "rejected_planted": len(rej & planted) / max(1, len(planted)),
           "clean_rejected": len(rej - planted) / max(1, n_clean)}
    if lam is not None:
        from scipy.stats import ncx2
        detectable = {k for k, v in lam.items() if v >= lambda_for_power(alpha)}
        out["n_detectable"] = len(detectable)
        out["rejected_detectable"] = len(rej & detectable) / max(1, len(detectable))
        out["n_rejected_planted"] = len(rej & planted)
        out["n_rejected_predicted"] = float(sum(ncx2.sf(bound, 2, v) for v in lam.values()))
        out["kept"] = []
        for k in sorted(planted - rej):
            f, d = feats[k[0]], displacement[k]
            out["kept"].append({"feature_id": k[0], "photo_id": k[1], "noncentrality": lam[k],
                                "power": float(ncx2.sf(bound, 2, lam[k])),
                                "displacement_sigma": float(np.linalg.norm(d) / f.readings[k[1]].sigma_match_mm),
                                "angle_from_b_deg": float(np.degrees(np.arctan2(abs(d[0]), abs(d[1])))),
                                "test_chi2": float(f.readings[k[1]].test), "n_photos": len(f.readings)})
    with tempfile.TemporaryDirectory() as tmp:
        _copy_site(Path(measured_dir), site, Path(tmp))
        write_csv(Path(tmp) / "measurements.csv", MEASUREMENT_COLUMNS, _rows(list(feats.values()), 3))
        out["reduction"] = reduction_stats(tmp, X, truth)[1]
    return out


def blunder_stats(site_dir, measured_dir, red, X, truth, seed=5, fraction=0.05):
    """Displace 5 % of the readings by 5–50σ, screen them with the reduced attitude, reduce again."""
    feats = _measured_features(measured_dir)
    rng = np.random.default_rng(seed)
    cand = [(f, p) for f in feats.values() for p, r in f.readings.items() if r.status == "accepted"]
    pick = rng.choice(len(cand), int(round(fraction * sum(len(f.readings) for f in feats.values()))), replace=False)
    displaced = {}
    for i in pick:
        f, p = cand[i]
        r = f.readings[p]
        ang = rng.uniform(0, 2 * np.pi)
        d = rng.uniform(5, 50) * r.sigma_match_mm * np.array([np.cos(ang), np.sin(ang)])
        r.ab_mm = r.ab_mm + d
        displaced[(f.fid, p)] = d
    return _screen_and_reduce(measured_dir, red, feats, set(displaced), X, truth, displaced)


def lookalike_stats(site_dir, measured_dir, red, X, truth, seed=6, fraction=0.02, offset_m=(150.0, 600.0)):
    """2 % of the features carried to the wrong crater of a look-alike pair: from the reference's
    nearer neighbour on, every reading on one side of the reference (later or earlier photographs)
    is moved to where a twin point 150–600 m away on the ground falls (the true projection's
    difference added to the reading, its matching error kept) — a consistent wrong transfer over
    two or more photographs, the hard case for a closure check. Screened and reduced again."""
    site = read_site(site_dir)
    cam = site.camera
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
    seq = site.sequence_of
    order = {p: i for i, p in enumerate(p for ps in site.sequences.values() for p in ps)}
    rot = {p: rotation(*(truth["attitude"][seq[p]][k] for k in ("swing_rad", "tilt_rad", "roll_rad"))) for p in seq}
    station = {p: np.array(truth["photos"][p]["state_true"][:3]) for p in seq}

    def proj(p, Xk):
        a, b = project((Xk - station[p]) @ M.T, rot[p], cam.focal_mm)
        return np.array(cam.distortion.distort(a, b))

    feats = _measured_features(measured_dir)
    rng = np.random.default_rng(seed)
    cand = [f for f in feats.values() if len(f.readings) >= 4]
    planted = set()
    for i in rng.choice(len(cand), max(1, int(round(fraction * len(feats)))), replace=False):
        f = cand[i]
        ref = order[f.ref_photo]
        others = sorted((p for p in f.readings if p != f.ref_photo), key=lambda p: order[p])
        later = [p for p in others if order[p] > ref]
        earlier = [p for p in others if order[p] < ref]
        side = later if len(later) >= len(earlier) else earlier[::-1]
        if len(side) < 2:
            continue
        Xt = X[f.fid]
        up = Xt / np.linalg.norm(Xt)
        e = np.cross(up, rng.normal(size=3))
        twin = Xt + e / np.linalg.norm(e) * rng.uniform(*offset_m) * 1e-3
        for p in side:              # all of one side: the wrong crater from the first transfer on
            f.readings[p].ab_mm = f.readings[p].ab_mm + proj(p, twin) - proj(p, Xt)
            planted.add((f.fid, p))
    out = _screen_and_reduce(measured_dir, red, feats, planted, X, truth)
    out["n_features"] = len({f for f, _ in planted})
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("measured_dir")
    ap.add_argument("--json")
    ap.add_argument("--no-reduce", action="store_true")
    ap.add_argument("--blunders", action="store_true")
    a = ap.parse_args()
    rows_by, X_by, truth = true_readings(a.site_dir, a.measured_dir, surfaces=("terrain", "drawn"))
    rows, X = rows_by["terrain"], X_by["terrain"]
    site = read_site(a.site_dir)
    recipe = SAMPLES / "sites" / f"{site.name}.toml"
    jones = tomllib.loads(recipe.read_text())["n_features"] if recipe.exists() else None
    doc = {"site": site.name, "n_features": len(X), "n_features_jones_table_I": jones,
           "n_readings": len(rows), "readings": reading_stats(rows, site.camera.focal_mm)}
    rows_d, X_d = rows_by["drawn"], X_by["drawn"]
    dh_m = np.array([(np.linalg.norm(X_d[f]) - np.linalg.norm(X[f])) * 1e3 for f in X])
    doc["drawn_surface"] = {"height_minus_terrain_mean_m": float(dh_m.mean()),
                            "height_minus_terrain_rms_m": float(np.sqrt(np.mean(dh_m ** 2))),
                            "height_minus_terrain_max_abs_m": float(np.abs(dh_m).max()),
                            "matched_pointing_rms_m": reading_stats(rows_d, site.camera.focal_mm)["matched"]["pointing_rms_m"]}
    if not a.no_reduce:
        red, doc["reduction"] = reduction_stats(a.measured_dir, X, truth)
        if a.blunders:
            doc["blunders"] = blunder_stats(a.site_dir, a.measured_dir, red, X, truth)
            doc["lookalikes"] = lookalike_stats(a.site_dir, a.measured_dir, red, X, truth)
    if a.json:
        write_json(a.json, doc)
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
