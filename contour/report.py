"""The HTML report of a reduced site: what was done, the attitude, the radii, the pictures."""
import html
import json
import re
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import JONES_ANGLES
from pipeline.io.files import atomic_write
from contour.accuracy import accuracy_statement
from contour.chart import CONTOUR_INTERVAL_M


def _table(rows, header):
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def _table_ii(red, dm):
    """Jones' Table II points: his photogrammetric and V/H radii beside ours, read off the depth matrix."""
    rows = []
    for c in red.site.comparison:
        ours = ""
        if dm is not None:
            i = int(np.argmin(np.abs(dm.lat_deg - c["lat_deg"])))
            j = int(np.argmin(np.abs(dm.lon_deg - c["lon_deg"])))
            z = dm.elevation_m[i, j]
            if np.isfinite(z):
                ours = f"{dm.reference_km + z / 1e3:.3f}"
        photo = c.get("photo_radius_km")
        diff = (f"{(float(ours) - c['vh_radius_km']) * 1e3:+.0f}" if ours else "")
        rows.append((c["point"], c.get("sequence", ""), f"{c['lat_deg']:.2f}", f"{c['lon_deg']:.2f}",
                     f"{photo:.2f}" if isinstance(photo, (int, float)) else "", f"{c['vh_radius_km']:.2f}",
                     ours or "outside the chart", diff))
    return rows


def _film_section(red):
    """After --from-scans: the film reduction's summary and its problems (film_reduction.json)."""
    p = Path(red.site.directory) / "film_reduction.json"
    if not p.is_file():
        return ""
    try:
        d = json.loads(p.read_text())
    except ValueError:
        return "<h2>Film reduction</h2><p>film_reduction.json could not be read.</p>"
    rows = [(pid, f"{v.get('adjustment_rms_um', float('nan')):.2f}", v.get("n_marks", ""), v.get("n_ties", ""),
             len(v.get("usable_framelets", [])) if isinstance(v.get("usable_framelets"), list) else "",
             "; ".join(f"{k}: {r}" for k, r in v.get("unusable_framelets", {}).items())
             if isinstance(v.get("unusable_framelets"), dict) else "")
            for pid, v in sorted(d.get("photos", {}).items())]
    probs = d.get("problems", [])
    return (f"<h2>Film reduction (scans → photographic coordinates)</h2><p>Scan scale {d.get('scale')}; "
            f"{len(rows)} photographs reduced; {len(probs)} problem(s).</p>"
            + _table(rows, ["photograph", "adjustment RMS (µm)", "marks", "overlap ties", "usable framelets",
                            "unusable framelets"])
            + (_table([(x.get("photo", ""), x.get("file", ""), x.get("problem", "")) for x in probs[:300]],
                      ["photograph", "file", "problem"]) if probs else ""))


def _measure_section(red, out):
    """After measuring on the scans: what the matching did (matching.csv of the site directory)."""
    import csv
    import os
    d = Path(red.site.directory)
    p = d / "matching.csv"
    if not p.is_file():
        return ""
    with open(p, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    from collections import Counter
    status = Counter(r["status"] for r in rows)
    # reasons without their numbers, so that alike rejections count together
    reasons = Counter(re.sub(r"[-+]?\d+(\.\d+)?", "N", r["reason"]) for r in rows if r["status"] == "rejected")
    sig = np.array([float(r["sigma_mm"]) for r in rows if r["status"] == "accepted"], float) * 1e3
    rel = os.path.relpath(d, out)
    meta = {}
    try:
        meta = json.loads((d / "measure.json").read_text())
    except (OSError, ValueError):
        pass
    noise = meta.get("matching_noise") or {}
    model = (f"σ² = {noise['k']:.2f}·σ²_LSM + ({noise['floor_um']:.2f} µm)² from the features' closure"
             if noise else "the matching's own covariance (no second pass)")
    chips = d / "chips.png"
    comps = sorted((d / "composites").glob("*.jpg"))
    resid = d / "matching_residuals.png"
    pictures = ""
    if resid.is_file():
        pictures += (f'<p>Closure residuals of the accepted readings (each photograph\'s rotation and time '
                     f'step solved with the ground points):</p><img src="{html.escape(rel)}/matching_residuals.png" '
                     f'alt="matching residuals">')
    if comps:
        pictures += ("<p>Each photograph's composite with its readings (circles accepted, crosses rejected, "
                     "squares the features' references); click for the full picture:</p><p>" +
                     "".join(f'<a href="{html.escape(rel)}/composites/{c.name}"><img src="{html.escape(rel)}/'
                             f'composites/{c.name}" alt="composite {c.stem}" width="170"></a> ' for c in comps)
                     + "</p>")
    return (f"<h2>Measuring on the scans</h2><p>{status.get('reference', 0)} features selected and kept, "
            f"{status.get('accepted', 0)} readings matched and accepted, {status.get('rejected', 0)} rejected "
            f"(every one in <a href=\"{html.escape(rel)}/matching.csv\">matching.csv</a> with its reason). "
            f"Median σ of an accepted reading {np.median(sig) if sig.size else float('nan'):.2f} µm on the film; "
            f"error model {html.escape(model)}.</p>"
            + _table(sorted(reasons.items(), key=lambda x: -x[1]), ["rejected because", "readings"])
            + (f'<p>Chips of a sample of features across their photographs (green: accepted, red: rejected):</p>'
               f'<img src="{html.escape(rel)}/chips.png" alt="feature chips">' if chips.is_file() else "")
            + pictures)


def _truth_section(t):
    """How right the reduction was, against the simulation's truth (read after the reduction)."""
    m, f = t["mean_radius"], t["features"]
    zs = [abs(a["z"]) for a in t["attitude"].values()]
    rows = [("truth of the features", t["surface"]),
            ("mean radius: estimate − truth", f"{m['error_m']:+.1f} m, σ of the site mean {m['sigma_site_mean_m']:.1f} m "
             f"({m['error_over_sigma']:+.2f} σ)"),
            ("per-feature radius error RMS", f"{f['radius_error_rms_m']:.1f} m over {f['n']} features "
             f"(mean {f['radius_error_mean_m']:+.1f} m)"),
            ("χ²/n of the radius errors against each feature's σ of the mean",
             f"{f['chi2_per_feature']:.2f} (each feature alone: the part common to the site is realised once, so "
             "this may lie far from 1)")]
    if f.get("chi2_full_covariance") is not None:
        rows.append(("χ²/n against the full covariance", f"{f['chi2_full_covariance']:.2f} (own readings and the "
                     f"common part together; 1 ± {3 * np.sqrt(2 / max(f['n'], 1)):.2f} when the error model holds)"))
    if zs:
        rows.append(("attitude: largest |z| = |error| / σ", f"{max(zs):.2f} of {len(zs)} angles"))
    r = (t.get("readings") or {}).get("matched")
    if r:
        rows.append(("measured readings against their truth", f"{100 * r['within_3sigma_2d']:.1f} % within 3σ, "
                     f"χ² per coordinate {r['chi2_per_coordinate']:.2f}, pointing RMS {r['pointing_rms_m']:.2f} m "
                     f"on the Moon ({r['n']} matched readings)"))
    return ("<h2>Against the truth</h2><p>The simulation's truth, read only after the reduction (measuring and "
            "reducing never see it): how right this reduction was.</p>" + _table(rows, ["quantity", "value"]))


def site_report(red, out_dir, dm=None, manifest=".lunarshape.json", truth=None):
    """Write ``report.html`` beside the outputs. ``truth``: the reduction against a simulation's
    truth (:func:`pipeline.synthetic.truth_check.compare`), shown in the attitude table and a
    section of its own; ``manifest``: where the published set's ``.lunarshape.json`` is, relative to
    the report (a set inside another, as ``adjust``'s ``jones/``, points to its parent's)."""
    out = Path(out_dir)
    s = red.summary
    sig = red.attitude.sigma_rad()
    att_rows = []
    for i, name in enumerate(red.sequences):
        for k, ang in enumerate(JONES_ANGLES):
            if not red.attitude.solved[i, k]:
                att_rows.append((name, ang, "not solved (held at 0)", "", "", ""))
                continue
            val, sg = red.attitude.angles_rad[i, k], sig[i, k]
            tv = truth["attitude"].get(f"{name}.{ang}") if truth else None
            att_rows.append((name, ang, f"{val:.8f}", f"{sg:.2e}",
                             "" if tv is None else f"{tv['truth_rad']:.8f}",
                             "" if tv is None else f"{tv['z']:+.2f}"))
    rad = red.radii
    summary_rows = [
        ("features", s["n_features"]), ("readings used", s["n_readings"]),
        ("condition equations", s["n_condition_equations"]),
        ("iterations", f"{s['iterations']} ({'converged' if s['converged'] else 'NOT converged'})"),
        ("weighted residual RMS", f"{s['weighted_rms_m']:.1f} m"),
        ("mean radius", f"{s['mean_radius_km']:.4f} km ± {s['sigma_site_mean_m']:.1f} m (σ of the site mean from "
                        "the error model: readings, exposure times and attitude, correlated parts together — "
                        "the σ to quote)"),
        ("scatter of the radii / √n", f"{s['sigma_mean_m']:.1f} m (spread of the terrain over the site, not an "
                                      "error of the mean: the features are not repeated measurements of one radius)"),
        ("χ²/n of the readings' residuals", f"{s.get('chi2_per_dof', float('nan')):.2f} (about 1 when sigma_mm "
                                            "describes the readings' errors)"),
        ("median σ of the mean per feature", f"{s['median_sigma_mean_m']:.1f} m, of which its own readings "
                                             f"{s['median_sigma_independent_m']:.1f} m; the rest is common to the "
                                             "site's features (attitude, exposure times)"),
        ("features with σ of the mean < 45 m", f"{100 * s['fraction_sigma_below_45m']:.0f} %"),
        ("time correction (Jones step 6)", "solved" if s["time_correction"] else "not solved"),
        ("time added to truncated times", f"{s['time_shift_added_s']:.3f} s"),
        ("largest lens-distortion correction", f"{s['max_distortion_correction_um']:.1f} µm"),
        ("readings screened", s["n_screened"]),
    ]
    truth_html = _truth_section(truth) if truth else ""
    tc_rows = [(p, f"{s['time_corrections_s'][p]:+.4f}") for p in red.photo_ids] if s["time_correction"] else []
    prov = s.get("provenance", {})
    prov_rows = [("lunarshape", prov.get("lunarshape", "")), ("python", prov.get("python", "")),
                 ("run", prov.get("date", "")), ("command", prov.get("command", "")),
                 ("site directory", prov.get("site_dir", "")),
                 ("simulation seed", prov.get("simulation_seed") if prov.get("simulation_seed") is not None else "—")]
    prov_rows += [(f"SHA-256 of {k}", v) for k, v in prov.get("inputs_sha256", {}).items()]
    t2 = _table_ii(red, dm)
    outputs = ["attitude.json", "features.csv", "screening.csv", "summary.json", "contour.png", "contour.svg",
               "depth.tif", "convergence.png", "sigma_mean.png", "residuals.png", manifest]
    outputs += [f for f in ("view3d.png",) if (out / f).exists()]      # none where no OpenGL rendered it
    links = " · ".join(f'<a href="{f}">{f}</a>' for f in outputs)
    scr = _table([(x["feature_id"], x["photo_id"], x["line"], x["reason"]) for x in red.screened[:200]],
                 ["feature", "photograph", "line", "reason"]) if red.screened else "<p>nothing screened</p>"
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>lunarshape — {html.escape(red.site.name)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #999;padding:2px 8px;font-size:90%}}img{{max-width:100%}}</style></head><body>
<h1>Site {html.escape(red.site.name)} — {html.escape(red.site.mission)}</h1>
<p>Jones (1969) reduction: states in the moon-stabilized frame of the datum photograph
{html.escape(red.site.datum_photo)}, lens distortion removed, attitude from the condition equations
(eqs. 8–18), radii from every photograph of each feature, averaged.</p>
<p>Files of this reduction: {links}</p>
<h2>Summary</h2>{_table(summary_rows, ["quantity", "value"])}
<h2>Attitude</h2>{_table(att_rows, ["sequence", "angle", "estimate (rad)", "σ (rad)", "truth (rad)", "z"])}
{truth_html}
<h2>Contour chart</h2><img src="contour.png" alt="contour chart">
<p>Map accuracy: {html.escape(accuracy_statement(float(np.median(rad.sigma_mean_m)), CONTOUR_INTERVAL_M))}.</p>
<h2>Jones' Table II points</h2>{_table(t2, ["point", "sequence", "lat (°)", "lon (°)", "Jones: photogrammetric radius (km)",
    "Jones: V/H sensor radius (km)", "this reduction at the point (km)", "this − V/H (m)"]) if t2 else
    "<p>The site names no Table II points.</p>"}
<p>Depth matrix as GeoTIFF: <a href="depth.tif">depth.tif</a>; features: <a href="features.csv">features.csv</a>.</p>
<h2>Convergence (Jones Fig. 8)</h2><img src="convergence.png" alt="convergence">
<h2>Standard deviations of the mean (Jones Fig. 9)</h2><img src="sigma_mean.png" alt="sigma">
<h2>Residuals</h2><img src="residuals.png" alt="residuals">
<h2>Time corrections (Jones' step 6)</h2>{_table(tc_rows, ["photograph", "correction (s)"]) if tc_rows else
    "<p>Not solved for this reduction.</p>"}
{_film_section(red)}
{_measure_section(red, out)}
<h2>3-D view of the site</h2>{'<img src="view3d.png" alt="3-D view of the features and the interpolated surface">'
    if (out / "view3d.png").is_file() else "<p>No 3-D view: off-screen rendering was not available (see the log).</p>"}
<h2>Screened readings</h2>{scr}
<h2>Provenance</h2>{_table(prov_rows, ["", ""])}
</body></html>
"""
    atomic_write(out / "report.html", doc)
