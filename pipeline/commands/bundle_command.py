"""``lunarshape calibrate``: the precision simulator and calibration from readings.

    lunarshape calibrate --simulate CONFIG.toml --out DIR     → DIR/precision.json (+ profile)
    lunarshape calibrate MEASUREMENTS_DIR --out DIR            → DIR/camera.toml, calibration.json, …

Registered into the ``lunarshape`` command by :func:`register` (``pipeline/cli.py``'s hook).
Bad input (CONFIG keys, measurement files) stops with the file, key or line, exit 2, and nothing
written; outputs are published whole (:class:`pipeline.io.files.OutputSet`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2–§4.
"""
import logging
from pathlib import Path

import numpy as np

from pipeline.commands.argtypes import nonneg_int, positive_float
from pipeline.errors import InputError

log = logging.getLogger("lunarshape.calibrate")


def register(subparsers):
    s = subparsers.add_parser(
        "calibrate", help="self-calibrating bundle adjustment (Kenefick 1971) and its precision simulator",
        description="With --simulate CONFIG.toml: the precision with which a convergent photographic design "
                    "calibrates the inner cone (precision.json; keys documented in pipeline/bundle/config.py). "
                    "With MEASUREMENTS_DIR (camera.toml, photos.csv, measurements.csv[, points.csv]): the "
                    "self-calibrating bundle adjustment of the block; writes the calibrated camera.toml, "
                    "calibration.json (σ₀, constants, balanced distortion, c′, P(r), φ₀ with σ), distortion.csv, "
                    "distortion.png, exterior.csv, points.csv and residuals.csv.")
    s.add_argument("meas_dir", nargs="?", help="directory of the block's files (omit with --simulate)")
    s.add_argument("--simulate", metavar="CONFIG",
                   help="run the precision simulator on this CONFIG.toml, or on a sample design by name "
                        "(e.g. kenefick-hasselblad-80mm; the names are listed when one is not found)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    s.add_argument("--free", nargs="+", default=["xp", "yp", "c", "k1", "k2", "p1", "p2"],
                   help="inner-cone parameters carried (default: all but k3)")
    s.add_argument("--datum", choices=["minimal", "inner", "none"], default="minimal",
                   help="minimal constraints, inner constraints, or none (a-priori observations fix it)")
    s.add_argument("--balance-radius-mm", type=positive_float, default=None,
                   help="radius where δ′ is zero (default 0.77 of the half-diagonal: 30 mm on 55 × 55 mm)")
    s.add_argument("--robust", choices=["huber", "cauchy", "snooping"],
                   help="huber / cauchy: robust weights and a first cut at 4 robust σ, then Baarda's data snooping "
                        "(w-test of every reading at α₀ = 0.001, rejected ones taken back when they pass); "
                        "snooping: the w-test alone. Rejected readings are listed with their line and w")
    s.add_argument("--trials", type=nonneg_int, help="Monte Carlo trials (overrides the CONFIG's [montecarlo] trials)")
    s.add_argument("--model", choices=["forward", "kenefick"], default="forward",
                   help="observation equations: each reading predicted through the inverse of the distortion "
                        "(forward, default: unbiased), or Kenefick's eq. 1 with the distortion at the measured "
                        "coordinates (biases k1, k2 and c′; kept to reproduce the paper)")
    s.set_defaults(func=_cmd_calibrate)


def simulate_strip(config, out):
    """``lunarshape adjust --simulate CONFIG --out DIR`` (registered by :mod:`pipeline.commands.adjust_site`):
    the simulated Apollo strip adjusted four ways, into ``DIR/adjust.json``."""
    from pipeline.io.files import OutputSet, resolve_sample, write_json
    from pipeline.synthetic.apollo import study
    from pipeline.synthetic.config import read_strip
    cfg = resolve_sample(config, "adjust")
    d = read_strip(cfg)
    log.info("simulating %s: %d frames at %.1f km, %d points a frame", cfg.name, d.frames, d.altitude_km,
             d.points_per_frame)
    with OutputSet(out, "adjust", inputs=[cfg]) as stage:
        doc = study(d)
        doc["config"] = str(cfg)
        write_json(stage / "adjust.json", doc)
        write_strip_block(d, stage / "block")
    print(f"{cfg.stem}: {doc['frames']} frames, {doc['points']} points, {doc['readings']} readings")
    print(f"  {'constraints':24s} {'σ₀':>5s} {'station radial σ / RMS err':>27s} {'point height σ / RMS err':>25s} "
          f"{'planimetric σ / RMS err':>24s} (m)")
    for case, r in doc.items():
        if isinstance(r, dict):
            print(f"  {case:24s} {r['sigma0']:5.2f} {r['station_radial_sigma_m_median']:14.1f} / "
                  f"{r['station_radial_error_rms_m']:8.1f}   {r['point_radius_sigma_m_median']:12.1f} / "
                  f"{r['point_radius_error_rms_m']:8.1f}   {r['point_planimetric_sigma_m_median']:12.1f} / "
                  f"{r['point_planimetric_error_rms_m']:8.1f}")
    print(f"  {Path(out) / 'adjust.json'}\n  {Path(out) / 'block'}/ (the strip as files: lunarshape adjust "
          f"{Path(out) / 'block'} --out DIR)")


#: σ₀ beyond which an adjustment is refused, not published: its residuals are that many times their σ
MAX_SIGMA0 = 10.0
#: a residual this many of its σ is warned of without --robust: Gaussian errors reach it with
#: probability e^(−18) ≈ 1.5e-8 per reading (its two coordinates), 2e-9 per distance
BLUNDER_SIGMA = 6.0


def worst_observations(res, n=3):
    """The largest normalised residuals of each kind of observation — readings, altimeter distances,
    stellar attitudes, stations off their orbit — as (residual / σ, text naming the file and line
    where known), largest first."""
    from pipeline.bundle.orbitbound import range_rows
    from pipeline.bundle.stellar import stellar_rows
    b, o = res.block, res.original

    def at(lines, k):
        return "" if lines is None else f":{int(lines[k])}"
    out = []                                                     # (normalised residual, text)
    e = np.where(res.used, np.hypot(res.residuals_mm[:, 0], res.residuals_mm[:, 1]) / o.sigma_mm, 0.0)
    out += [(e[k], f"measurements.csv{at(o.line, k)} ({o.point_ids[o.point[k]]} on {o.photo_ids[o.photo[k]]})")
            for k in np.argsort(-e)[:n]]
    if b.ranges is not None:
        F = np.abs(range_rows(b.ranges, b.exterior, b.points)[0][:, 0])
        out += [(F[k], f"ranges.csv{at(b.ranges.line, k)} ({b.photo_ids[b.ranges.photo[k]]})")
                for k in np.argsort(-F)[:n]]
    for g in b.stellar_groups():
        F = np.linalg.norm(stellar_rows(g, b.exterior, g.calibration)[0], axis=1)
        out += [(F[k], f"stellar.csv{at(g.line, k)} ({b.photo_ids[g.photos[k]]})") for k in np.argsort(-F)[:n]]
    for ps in b.passes:
        X, _, _ = ps.stations()
        L = np.linalg.cholesky(np.linalg.inv(ps.station_cov_km2))
        F = np.linalg.norm(np.einsum("nba,nb->na", L, b.exterior[ps.photos, 3:] - X), axis=1)
        k = int(np.argmax(F))
        out.append((F[k], f"the station of {b.photo_ids[ps.photos[k]]} off pass {ps.name}'s orbit"))
    return [(float(score), f"{text} {score:.1f}σ") for score, text in sorted(out, key=lambda x: -x[0])[:2 * n]]


def write_strip_block(d, out_dir):
    """The simulated strip's readings and constraints as BLOCK_DIR files (:mod:`.lightfiles`)."""
    from pipeline.synthetic.apollo import CALIBRATION_START_OFF_DEG, simulated
    from pipeline.bundle.lightfiles import write_mapping_block
    b, ranges, stellar, passes, truth, start = simulated(d)
    write_mapping_block(out_dir, "apollo-metric-76mm", d.format_mm, b, truth["exterior"], start.exterior, passes, ranges,
                        stellar, (d.timing_in_track_m, 0.1, 0.1),
                        (d.tracking_position_m * 1e-3, d.tracking_velocity_m_s * 1e-3),
                        stellar.calibration + np.radians(CALIBRATION_START_OFF_DEG))


def adjust_block(block_dir, out, robust=None):
    """``lunarshape adjust BLOCK_DIR --out DIR``: a mapping block with Light's constraints from files
    (:mod:`.lightfiles`) adjusted; writes exterior.csv, points.csv, passes.json, termini.csv,
    residuals.csv and adjust.json. Residuals are observed − predicted: a reading's (µm, on the
    photograph) in residuals.csv, a distance's (m) in termini.csv; with ``robust`` each has its
    redundancy number and w."""
    from pipeline.errors import SolutionError
    from pipeline.io.files import OutputSet, write_csv, write_json
    from pipeline.bundle.lightfiles import read_mapping_block
    from pipeline.bundle.orbitbound import PASS, geodetic, terminus_km
    from pipeline.commands.bundle_report import rejected_counts, reliability_cells, with_files
    from pipeline.bundle.rotation import orientation
    from pipeline.bundle.solver import Options, adjust
    block_dir = Path(block_dir)
    with OutputSet(out, "adjust", inputs=[block_dir]) as stage:
        block, camera = read_mapping_block(block_dir)
        datum = "none" if (block.passes or block.exterior_prior is not None or block.point_prior is not None) \
            else "minimal"
        log.info("%s: %d photographs, %d points, %d readings; %d pass(es), %d altimeter distances, %d stellar "
                 "attitudes; datum %s", block_dir, block.n_photos, block.n_points, block.n_obs, len(block.passes),
                 0 if block.ranges is None else block.ranges.photo.size,
                 sum(g.photos.size for g in block.stellar_groups()), datum)
        try:
            res = adjust(block, Options(datum=datum, robust=robust, covariance_photos=tuple(range(block.n_photos)),
                                        covariance_points=tuple(range(block.n_points))))    # a strip's few thousand
        except SolutionError as e:                 # the solver names "block": here it is a directory
            raise SolutionError(block_dir, e.message) from None
        scored = worst_observations(res)
        worst = [t for _, t in scored]
        if not res.converged:
            raise SolutionError(block_dir, "the adjustment did not converge: " + "; ".join(res.diagnostics[-1:])
                                + "; largest normalised residuals: " + "; ".join(worst))
        b = res.block
        if res.sigma0 > MAX_SIGMA0:
            raise SolutionError(block_dir, f"σ₀ = {res.sigma0:.1f}: the observations' residuals are {res.sigma0:.0f}× "
                                "their stated σ — a blunder, a wrong unit or convention, or σ far too small; "
                                "largest normalised residuals: " + "; ".join(worst))
        if res.sigma0 > 2.0:
            log.warning("σ₀ = %.2f: the residuals exceed their stated σ; largest: %s", res.sigma0, "; ".join(worst))
            res.diagnostics.append(f"σ₀ = {res.sigma0:.2f}; largest normalised residuals: " + "; ".join(worst))
        elif robust is None and scored and scored[0][0] > BLUNDER_SIGMA:
            # one blunder among many good observations barely moves σ₀ (a 25σ distance gave 1.6)
            note = (f"a residual of {scored[0][0]:.1f}σ although σ₀ is {res.sigma0:.2f}: a blunder? Adjust again "
                    "with --robust snooping to test and reject it (a blunder also pulls the readings of its "
                    "points); largest normalised residuals: " + "; ".join(worst))
            log.warning("%s", note)
            res.diagnostics.append(note)
        sig_e = np.sqrt(np.array([np.diag(res.exterior_covariance[j]) for j in range(b.n_photos)]))
        write_csv(stage / "exterior.csv", ["photo_id", "phi_rad", "omega_rad", "kappa_rad", "x_km", "y_km", "z_km",
                                           "sigma_phi_rad", "sigma_omega_rad", "sigma_kappa_rad", "sigma_x_m",
                                           "sigma_y_m", "sigma_z_m"],
                  ([p, *map(float, e), *map(float, s[:3]), *map(float, s[3:] * 1e3)]
                   for p, e, s in zip(b.photo_ids, b.exterior, sig_e)))
        # the points the adjustment determined (those dropped are named in the notes)
        kept = np.flatnonzero(~b.point_fixed.all(1))
        lat, lon, h = geodetic(b.points[kept])
        sig_p = np.sqrt(np.array([np.diag(res.point_covariance[i]) for i in kept]))
        write_csv(stage / "points.csv", ["feature_id", "x_km", "y_km", "z_km", "lat_deg", "lon_deg", "height_m",
                                         "sigma_x_m", "sigma_y_m", "sigma_z_m"],
                  ([b.point_ids[i], *map(float, b.points[i]), float(a), float(o), float(z), *map(float, s * 1e3)]
                   for i, a, o, z, s in zip(kept, lat, lon, h, sig_p)))
        passes = []
        for ps, C in zip(b.passes, res.pass_covariance):
            passes.append({"name": ps.name, "photos": [b.photo_ids[j] for j in ps.photos],
                           **{k: float(v) for k, v in zip(PASS, ps.value)},
                           **{f"sigma_{k}": float(np.sqrt(C[i, i])) for i, k in enumerate(PASS)}})
        write_json(stage / "passes.json", {"passes": passes, "units": "km, km/s, s (body-fixed at each epoch)"})
        if block.ranges is not None:
            rg = b.ranges                       # with the adjusted biases: the distance is D − dD
            dD = np.zeros(rg.photo.size)
            dD[rg.bias_of >= 0] = rg.bias_km[rg.bias_of[rg.bias_of >= 0]]
            T = orientation(b.exterior[rg.photo, 0], b.exterior[rg.photo, 1], b.exterior[rg.photo, 2])
            X = terminus_km(b.exterior[rg.photo, 3:], T, rg.distance_km - dD)
            tl, to, th = geodetic(X)
            red_num, w = reliability_cells(res, res.original.n_obs)
            used = np.ones(rg.photo.size, int) if res.ranges_used is None else res.ranges_used.astype(int)
            write_csv(stage / "termini.csv", ["photo_id", "feature_id", "distance_km", "bias_m", "lat_deg", "lon_deg",
                                              "height_m", "residual_m", "used", "redundancy", "w"],
                      ([b.photo_ids[j], b.point_ids[i], float(D), float(e * 1e3), float(a), float(o), float(z),
                        float((D - e - np.linalg.norm(b.points[i] - b.exterior[j, 3:])) * 1e3), u, r_, w_]
                       for j, i, D, e, a, o, z, u, r_, w_ in zip(rg.photo, rg.point, rg.distance_km, dD, tl, to, th,
                                                                 used, red_num[res.original.n_obs:],
                                                                 w[res.original.n_obs:])))
        o = res.original
        v = res.residuals_mm * 1e3
        red_num, w = reliability_cells(res, o.n_obs)
        write_csv(stage / "residuals.csv", ["photo_id", "feature_id", "line", "vx_um", "vy_um", "used",
                                            "redundancy", "w"],
                  zip([o.photo_ids[j] for j in o.photo], [o.point_ids[i] for i in o.point],
                      o.line if o.line is not None else range(o.n_obs), v[:, 0], v[:, 1], res.used.astype(int),
                      red_num[:o.n_obs], w[:o.n_obs]))
        doc = {"block": str(block_dir), "camera": camera.name, "sigma0": float(res.sigma0),
               "redundancy": int(res.redundancy), "converged": bool(res.converged), "iterations": res.history,
               "datum": datum, "rejected": with_files(res.rejected), "notes": list(res.diagnostics)}
        for g, C in zip(b.stellar_groups(), [res.calibration_covariance] if not isinstance(
                res.calibration_covariance, list) else res.calibration_covariance):
            doc.setdefault("stellar_calibration", []).append(
                {"phi_omega_kappa_rad": g.calibration.tolist(), "sigma_rad": np.sqrt(np.diag(C)).tolist()})
        if b.ranges is not None and b.ranges.n_biases:
            doc["altimeter_biases"] = [{"name": nm, "bias_m": float(v * 1e3), "sigma_m": float(sg * 1e3)}
                                       for nm, v, sg in zip(b.ranges.bias_names, b.ranges.bias_km,
                                                            res.range_bias_sigma_km)]
        write_json(stage / "adjust.json", doc)
    print(f"{block_dir}: {b.n_photos} photographs, {b.n_points} points, σ₀ {res.sigma0:.3f} in {len(res.history)} "
          f"iterations, {rejected_counts(res.rejected)}")
    for n in res.diagnostics:
        print(f"  {n}")
    for f in ("exterior.csv", "points.csv", "passes.json", "termini.csv", "adjust.json"):
        if (Path(out) / f).exists():
            print(f"  {Path(out) / f}")


def _cmd_calibrate(a):
    if a.simulate and a.meas_dir:
        raise InputError(a.meas_dir, "give either MEASUREMENTS_DIR or --simulate CONFIG, not both")
    if a.simulate:
        if a.robust:
            raise InputError("--robust", "applies to a block of readings (MEASUREMENTS_DIR), not to --simulate, "
                             "whose precision is that of its design (its readings have no blunders)")
        return _simulate(a)
    if not a.meas_dir:
        raise InputError("calibrate", "expected MEASUREMENTS_DIR or --simulate CONFIG.toml")
    return _from_readings(a)


def _simulate(a):
    from pipeline.io.files import OutputSet, resolve_sample, write_csv, write_json
    from pipeline.bundle.calibration import DEFINITIONS
    from pipeline.synthetic.config import read_design
    from pipeline.commands.bundle_report import finite
    from pipeline.bundle.collinearity import INNER
    from pipeline.synthetic.precision import KEYS, monte_carlo, precision
    a.simulate = str(resolve_sample(a.simulate, "calibrate"))
    d = read_design(a.simulate)
    if d.passes * d.exposures_per_pass < 2:
        raise InputError(a.simulate, "the design has one photograph; expected at least two (passes × exposures_per_pass)")
    trials = d.trials if a.trials is None else a.trials
    with OutputSet(a.out, "calibrate", inputs=[a.simulate]) as stage:
        sig, res, block = precision(d)
        raw = _raw_sigmas(res, d)
        doc = {"config": str(a.simulate), "sigma_um": sig, "sigma_um_unscreened": raw, "weak": res.weak,
               "weak_details": res.weak_details, "multiple_correlation": res.inner_multiple_correlation,
               "design": {"photos": block.n_photos, "points": block.n_points, "readings": block.n_obs,
                          "corner_mm": d.corner_mm, "balance_radius_mm": d.balance_radius_mm,
                          "free": list(d.free), "datum": d.datum},
               "diagnostics": res.diagnostics, "definitions": DEFINITIONS,
               "montecarlo": {"trials": 0, "scatter_um": None}}
        if trials:
            mc = monte_carlo(d, trials, d.seed + 1, block, model=a.model)
            doc["montecarlo"] = {"trials": trials, "model": a.model, "scatter_um": {k: mc["scatter_um"][k] for k in KEYS},
                                 "bias_um": mc["bias_um"],
                                 "scatter_over_sigma": {k: (mc["scatter_um"][k] / raw[k] if raw[k] else None)
                                                        for k in KEYS},
                                 "bias_in_sigma_of_mean": {k: (mc["bias_um"][k] / (raw[k] / np.sqrt(trials))
                                                               if raw.get(k) else None) for k in mc["bias_um"]},
                                 "inner_scatter": mc["inner_scatter"],
                                 "inner_predicted_sigma": dict(zip(INNER, np.sqrt(np.diag(res.inner_cofactor)).tolist())),
                                 "inner_scatter_over_sigma": {n: (mc["inner_scatter"][n] / s if s > 0 else None)
                                                              for n, s in zip(INNER, np.sqrt(np.diag(res.inner_cofactor)))},
                                 "inner_mean_error": mc["inner_mean_error"],
                                 "inner_mean_error_in_sigma_of_mean": {
                                     n: (mc["inner_mean_error"][n] / (s / np.sqrt(trials)) if s > 0 else None)
                                     for n, s in zip(INNER, np.sqrt(np.diag(res.inner_cofactor)))}}
        write_json(stage / "precision.json", finite(doc))
        # the design's block with noisy readings, as files: `lunarshape calibrate OUT/block` calibrates it
        from pipeline.bundle.readings import write_block
        write_block(block, stage / "block", Path(a.simulate).stem, d.format_mm, np.random.default_rng(d.seed + 2))
        r = np.linspace(0, d.corner_mm, 9)
        from pipeline.bundle.calibration import balanced, decentering
        _, _, _, g = balanced(block.inner, d.balance_radius_mm, r)
        Q = res.inner_cofactor
        sd = np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", g, Q, g), 0)) * 1e3
        _, sP, _, _ = decentering(np.r_[block.inner[:6], 0, 0], Q, r)
        write_csv(stage / "precision_profile.csv", ["r_mm", "sigma_delta_um", "sigma_P_um"],
                  zip(r, sd, sP * 1e3))
    print(f"precision of {Path(a.simulate).name}: " + ", ".join(
        f"σ {k} {'weak' if v is None else f'{v:.2f} µm'}" for k, v in sig.items()))
    if res.weak:
        print(f"  weak: {', '.join(res.weak)}")
    print(f"  {Path(a.out) / 'precision.json'}\n  {Path(a.out) / 'block'}/ (its block as files: "
          f"lunarshape calibrate {Path(a.out) / 'block'} --out CAL)")


def _raw_sigmas(res, d):
    from pipeline.bundle.calibration import design_sigmas_um
    return design_sigmas_um(res.block.inner, res.inner_cofactor, d.balance_radius_mm, d.corner_mm)


def _from_readings(a):
    from pipeline.errors import SolutionError
    from pipeline.io.files import OutputSet
    from pipeline.bundle.block import free_set
    from pipeline.commands.bundle_report import rejected_counts, write_calibration
    from pipeline.bundle.solver import Options, adjust
    try:
        free = free_set(a.free)
    except ValueError as e:
        raise InputError("--free", str(e)) from None
    meas = Path(a.meas_dir)
    out = OutputSet(a.out, "calibrate", inputs=[meas])
    try:
        from pipeline.bundle.readings import read_block
        block, camera = read_block(meas, free)
        corner = float(np.hypot(*np.asarray(camera.format_mm) / 2))
        r0 = a.balance_radius_mm if a.balance_radius_mm is not None else round(0.77 * corner, 1)
        if not 0 < r0 <= corner:
            raise InputError("--balance-radius-mm", f"= {r0}: expected a radius in (0, {corner:.1f}] mm (the corner)")
        res = adjust(block, Options(datum=a.datum, robust=a.robust, model=a.model))
        if not res.converged:
            raise SolutionError(meas, "the adjustment did not converge: " + "; ".join(res.diagnostics))
        doc = write_calibration(out.stage, res, camera, r0)
    except BaseException:
        out.abort()
        raise
    out.publish()
    c = doc["c_balanced_mm"]
    print(f"calibrated {camera.name}: σ₀ {res.sigma0:.3f}, mean error {res.mean_error_um:.1f} µm, "
          f"c′ {c['value']:.4f} ± {c['sigma']:.4f} mm (r₀ = {r0:g} mm), {rejected_counts(res.rejected)}")
    for n in res.diagnostics:
        print(f"  {n}")
    print(f"  {Path(a.out) / 'camera.toml'}\n  {Path(a.out) / 'calibration.json'}")
