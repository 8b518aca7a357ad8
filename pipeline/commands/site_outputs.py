"""The published files of a site's reduction (Jones' or the bundle's): ``attitude.json``,
``features.csv``, ``screening.csv``, ``summary.json``, the plots, the contour chart and the report."""
from pathlib import Path
import numpy as np
from pipeline.geometry.camera import JONES_ANGLES
from pipeline.io.site import FEATURE_COLUMNS
from pipeline.io.files import write_csv, write_json
from pipeline.jones.procedure import ReduceOptions, log


def attitude_document(red):
    """``attitude.json`` of the SPEC contract."""
    res = red.attitude
    sig = res.sigma_rad()
    seqs = {}
    for i, name in enumerate(red.sequences):
        d = {}
        for k, ang in enumerate(JONES_ANGLES):
            solved = bool(res.solved[i, k])
            d[f"{ang}_rad"] = float(res.angles_rad[i, k]) if solved else None
            d[f"sigma_{ang}_rad"] = float(sig[i, k]) if solved else None
        d["iterations"] = [{"iteration": h["iteration"], "weighted_rms_m": h["weighted_rms_m"],
                            **{f"d{ang}_rad": h["corrections_rad"][i][k] for k, ang in enumerate(JONES_ANGLES)}}
                           for h in res.history]
        d["photos"] = red.site.sequences[name]
        seqs[name] = d
    cov_names = [f"{s}.{a}" for s in red.sequences for a in JONES_ANGLES]
    return {"site": red.site.name, "sequences": seqs, "converged": res.converged,
            "n_condition_equations": res.n_equations, "weighted_rms_m": res.weighted_rms_km * 1e3,
            "covariance_rad2": {"parameters": cov_names, "matrix": res.covariance.tolist()},
            "time_correction_s": red.summary["time_corrections_s"],
            "screened": len(red.screened)}


def published_input(red, stage_dir, final_dir):
    """Make the provenance's ``site_dir``, an input under the staging directory ``stage_dir``, name
    where it will be found once the set is published as ``final_dir``."""
    site_dir = Path(red.summary["provenance"]["site_dir"])
    try:
        rel = site_dir.relative_to(Path(stage_dir).resolve())
    except ValueError:
        return                            # an input outside the set (lunarshape reduce): as it is
    red.summary["provenance"]["site_dir"] = str(Path(final_dir).resolve() / rel)


def write_outputs(red, out_dir, options=ReduceOptions(), manifest=".lunarshape.json", truth=None):
    """Write attitude.json, features.csv, screening.csv, summary.json, plots, chart and report
    (``manifest``: the set's ``.lunarshape.json`` relative to ``out_dir``, for the report's link).

    ``truth``: the reduction against the simulation's truth
    (:func:`pipeline.synthetic.truth_check.compare`), written as ``truth_comparison.json`` and shown
    in the report; by default that of a simulated site's own features where its ``truth.json`` is
    beside the readings (a run from scans passes the truth of the features it measured)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if truth is None and (Path(red.site.directory) / "truth.json").is_file():
        from pipeline.synthetic.truth_check import compare_site
        truth = compare_site(red, red.site.directory)       # read after the reduction, never by it
    write_json(out / "attitude.json", attitude_document(red))
    write_tables(red, out)
    if truth is not None:
        from pipeline.io.files import finite
        write_json(out / "truth_comparison.json", finite(truth))
    if options.charts:
        from contour import plots
        from contour import report
        plots.convergence(red, out / "convergence.png")
        dm = write_pictures(red, out, options.reference_km)
        report.site_report(red, out, dm, manifest, truth)
    log.debug("wrote %s", out)           # the staging directory: the command logs where it is published
    return out


def write_tables(red, out):
    """features.csv, screening.csv and summary.json of a reduction (Jones' or the bundle's)."""
    r = red.radii
    # after SPEC's columns: Jones' sample σ, and the site, which with feature_id names a feature
    # uniquely across sites (every site numbers its features F0001, …)
    rows = [(red.feature_ids[i], int(r.n_photos[i]), float(r.lat_deg[i]), float(r.lon_deg[i]),
             float(r.radius_km[i]), float(r.sigma_mean_m[i]), *map(float, r.xyz_km[i]),
             float(r.sigma_sample_m[i]) if np.isfinite(r.sigma_sample_m[i]) else "", red.site.name)
            for i in range(r.radius_km.size)]
    write_csv(out / "features.csv", FEATURE_COLUMNS + ["sigma_sample_m", "site"], rows)
    write_csv(out / "screening.csv", ["feature_id", "photo_id", "line", "reason"],
              [(s["feature_id"], s["photo_id"], s["line"], s["reason"]) for s in red.screened])
    write_json(out / "summary.json", red.summary)


def write_pictures(red, out, reference_km):
    """σ histogram, residuals, the contour chart (PNG, SVG, GeoTIFF) and the 3-D view; returns the
    depth matrix."""
    from contour import plots
    from contour import chart
    plots.sigma_histogram(red, out / "sigma_mean.png")
    plots.residuals(red, out / "residuals.png")
    dm = chart.site_chart(red, out, reference_km=reference_km)
    try:
        from contour.view3d import site_view_3d
        r = red.radii
        site_view_3d(dm, r.lat_deg, r.lon_deg, r.radius_km, out / "view3d.png",
                     title=f"Site {red.site.name}: {r.radius_km.size} features and the interpolated surface")
    except Exception as e:       # no OpenGL here: the reduction stands, the report says what is missing
        log.warning("no 3-D view of %s (off-screen rendering failed: %s: %s)", red.site.name, type(e).__name__, e)
    return dm

