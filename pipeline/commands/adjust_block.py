"""``lunarshape adjust BLOCK_DIR`` and ``lunarshape adjust --simulate CONFIG``: a mapping block with
Light's constraints (orbit, altimeter, stellar attitudes), read from files or simulated as an
Apollo 15-like strip, adjusted and written."""
from pathlib import Path
import numpy as np
import logging

from pipeline.commands.solution_checks import check_solution

log = logging.getLogger("lunarshape.calibrate")
#: how far (°) an adjusted attitude may turn from photos.csv's before the notes say so
ATTITUDE_MOVE_DEG = 2.0


def simulate_strip(config, out):
    """``lunarshape adjust --simulate CONFIG --out DIR`` (registered by :mod:`pipeline.commands.adjust_site`):
    the simulated Apollo strip adjusted five ways (:data:`pipeline.synthetic.apollo.CASES`), into
    ``DIR/adjust.json``."""
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import resolve_sample
    from pipeline.io.files import write_json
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
    from pipeline.io.publish import OutputSet
    from pipeline.io.files import write_csv, write_json
    from pipeline.bundle.lightfiles import read_mapping_block
    from pipeline.bundle.orbitbound import PASS, geodetic, terminus_km
    from pipeline.commands.calibration_output import rejected_counts, reliability_cells, with_files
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
        scored = check_solution(res, block_dir, robust)
        if res.sigma0 > 1.5:                       # accepted, but the stated σ look optimistic
            note = f"σ₀ = {res.sigma0:.2f}; largest normalised residuals: " + "; ".join(t for _, t in scored)
            log.warning("%s", note)
            res.diagnostics.append(note)
        b = res.block
        turned = np.degrees(np.abs(np.angle(np.exp(1j * (b.exterior[:, :3] - block.exterior[:, :3]))))).max(1)
        if turned.max() > ATTITUDE_MOVE_DEG:
            # a block mirrored across its track (b_mm negated) adjusts to σ₀ 1 with its points mirrored
            # too when nothing a priori observes the attitude; the start in photos.csv is the witness
            j = int(np.argmax(turned))
            note = (f"{int((turned > ATTITUDE_MOVE_DEG).sum())} photograph(s) turned more than {ATTITUDE_MOVE_DEG:g}° "
                    f"from their attitude in photos.csv (most: {b.photo_ids[j]}, {turned[j]:.1f}°): a rough start, "
                    "or readings mirrored (a coordinate's sign) or another angle convention? The points move with them")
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
