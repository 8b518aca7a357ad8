"""The report of ``lunarshape adjust``: a site by the bundle adjustment beside Jones' reduction."""
import html
import json
from pathlib import Path

import numpy as np

from pipeline.geometry.camera import JONES_ANGLES
from pipeline.io.files import atomic_write
from contour.accuracy import accuracy_statement
from contour.chart import CONTOUR_INTERVAL_M
from contour.report import _table


def _truth_rows(bundle, jones, truth):
    """Against truth.json (a simulated site): the mean radius error, the per-feature RMS and χ², both ways."""
    if truth is None:
        return []
    rows = []
    stats = {}
    for name, red in (("bundle", bundle), ("Jones", jones)):
        tr = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
        err = (red.radii.radius_km - tr) * 1e3
        stats[name] = (err.mean(), red.radii.sigma_site_mean_m, np.sqrt(np.mean(err ** 2)),
                       red.radii.chi2(err) / err.size)
    b, j = stats["bundle"], stats["Jones"]
    rows.append(("truth: error of the mean radius (m), and in its own σ", f"{b[0]:+.1f} ({b[0] / b[1]:+.2f} σ)",
                 f"{j[0]:+.1f} ({j[0] / j[1]:+.2f} σ)", ""))
    rows.append(("truth: per-feature radius error RMS (m)", f"{b[2]:.1f}", f"{j[2]:.1f}", f"{b[2] / j[2]:.2f}"))
    rows.append(("truth: χ²/n of the errors against the full covariance", f"{b[3]:.2f}", f"{j[3]:.2f}", ""))
    return rows


def _attitude_rows(bundle, jones, truth):
    doc = bundle.document
    sig_j = jones.attitude.sigma_rad()
    rows = []
    for i, name in enumerate(jones.sequences):
        b = doc.get("sequences", {}).get(name)
        for k, ang in enumerate(JONES_ANGLES):
            tv = truth["attitude"][name][f"{ang}_rad"] if truth else None
            jv = jones.attitude.angles_rad[i, k] if jones.attitude.solved[i, k] else None
            bv, bs = (b[f"{ang}_rad"], b[f"sigma_{ang}_rad"]) if b else (None, None)
            if bv is not None and bs is None:                 # held, as Jones holds it
                rows.append((name, ang, f"{bv:.7f} (held, as Jones)", "not solved (held at 0)",
                             "" if tv is None else f"{tv:.7f}", "", ""))
                continue
            rows.append((name, ang, "" if bv is None else f"{bv:.7f} ± {bs:.1e}",
                         "" if jv is None else f"{jv:.7f} ± {sig_j[i, k]:.1e}",
                         "" if tv is None else f"{tv:.7f}",
                         "" if tv is None or bv is None else f"{(bv - tv) / bs:+.2f}",
                         "" if tv is None or jv is None else f"{(jv - tv) / sig_j[i, k]:+.2f}"))
    return rows


def _photo_rows(bundle):
    rows = []
    for p, d in bundle.document["photographs"].items():
        ang = " / ".join(f"{d[f'{a}_rad']:.6f}" for a in JONES_ANGLES) if f"{JONES_ANGLES[0]}_rad" in d else ""
        rows.append((p, ang, " / ".join(f"{x:.1f}" for x in d["sigma_station_local_m"]),
                     " / ".join(f"{x:.2e}" for x in d["sigma_phi_omega_kappa_rad"])))
    return rows


def _timing_text(doc):
    """How the report's bundle treated the exposure times, pass by pass."""
    cyc = [p["sequence"] for p in doc["passes"] if p.get("timing") == "cycle"]
    text = []
    if len(cyc) < len(doc["passes"]):
        text.append(f"the pass's clock bias adjusted (observed to {doc['time_sigma_s'] * 1e3:.1f} ms) and each station "
                    "within its own time error of the orbit")
    if cyc:
        text.append(f"{'sequence' if len(cyc) == 1 else 'sequences'} {', '.join(map(html.escape, cyc))} on one camera "
                    "cycle within the truncation's bounds (clock bias and rate observed with the cycle's posterior "
                    "covariance)")
    return "; ".join(text)


def adjust_report(bundle, jones, out_dir, dm=None):
    """Write ``report.html`` of an ``adjust`` set: both reductions of the same readings side by side."""
    out = Path(out_dir)
    s, j = bundle.summary, jones.summary
    truth_path = Path(bundle.site.directory) / "truth.json"
    truth = json.loads(truth_path.read_text()) if truth_path.exists() else None
    doc = bundle.document

    def both(label, key, fmt, ratio=False):
        bv, jv = s.get(key), j.get(key)
        return (label, fmt.format(bv), fmt.format(jv), f"{bv / jv:.2f}" if ratio and jv else "")

    rows = [both("features", "n_features", "{}"), both("readings used", "n_readings", "{}"),
            ("equations", f"{s['n_condition_equations']} collinearity (2 per reading)",
             f"{j['n_condition_equations']} condition equations", ""),
            ("iterations", f"{s['iterations']} ({'converged' if s['converged'] else 'NOT converged'})",
             f"{j['iterations']} ({'converged' if j['converged'] else 'NOT converged'})", ""),
            both("χ²/n of the readings' residuals", "chi2_per_dof", "{:.3f}"),
            ("mean radius (km) ± σ of the site mean (m)", f"{s['mean_radius_km']:.4f} ± {s['sigma_site_mean_m']:.1f}",
             f"{j['mean_radius_km']:.4f} ± {j['sigma_site_mean_m']:.1f}",
             f"{s['sigma_site_mean_m'] / j['sigma_site_mean_m']:.2f}"),
            *([("σ of the site mean were the sequences' rolls known (m)",
                f"{s['sigma_site_mean_rolls_known_m']:.1f}", "", "")]
              if s.get("sigma_site_mean_rolls_known_m") is not None else []),
            both("median σ of a feature's radius (m)", "median_sigma_mean_m", "{:.1f}", True),
            both("of which its own readings (m)", "median_sigma_independent_m", "{:.1f}", True),
            both("features with σ < 45 m", "fraction_sigma_below_45m", "{:.0%}"),
            both("residual RMS at the ground (m; bundle: the readings', Jones: the condition equations')",
                 "weighted_rms_m", "{:.1f}"),
            both("readings screened", "n_screened", "{}")]
    rows += _truth_rows(bundle, jones, truth)
    pass_rows = [(p["sequence"], len(p["photos"]), f"{p['time_bias_s'] * 1e3:+.2f} ± {p['sigma_time_bias_s'] * 1e3:.2f}")
                 for p in doc["passes"]]
    att = _attitude_rows(bundle, jones, truth) if bundle.document["attitude_per"] == "sequence" else []
    outputs = ["features.csv", "summary.json", "adjustment.json", "screening.csv", "contour.png", "contour.svg",
               "depth.tif", "convergence.png", "sigma_mean.png", "residuals.png", "bundle_minus_jones.png",
               "jones/report.html", "jones/features.csv", "jones/attitude.json"]
    outputs = [f for f in outputs + ["attitude.json", "view3d.png"] if (out / f).exists()]
    links = " · ".join(f'<a href="{f}">{f}</a>' for f in outputs)
    scr = _table([(x["feature_id"], x["photo_id"], x["line"], x["reason"]) for x in bundle.screened[:200]],
                 ["feature", "photograph", "line", "reason"]) if bundle.screened else "<p>nothing screened</p>"
    notes = "".join(f"<li>{html.escape(str(n))}</li>" for n in doc["notes"]) or "<li>none</li>"
    name = html.escape(bundle.site.name)
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>lunarshape adjust — {name}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #999;padding:2px 8px;font-size:90%}}img{{max-width:100%}}
.pair{{display:flex;gap:1em}}.pair figure{{flex:1;margin:0}}</style></head><body>
<h1>Site {name} — bundle adjustment beside Jones' reduction</h1>
<p>The same readings, reduced two ways. <b>Bundle</b>: collinearity of every reading (Kenefick 1971 eq. 1, the
lens distortion removed as Jones removes it), each sequence's stations bound to one orbit through its Table I state
(Light 1972b eq. 5c) with {_timing_text(doc)}, the attitude per {html.escape(doc['attitude_per'])}, the points free;
adjusted in the site's local level frame; σ of the radii from the points' posterior covariance, of the readings'
stated σ (as Jones' are: σ₀ is reported, not applied).
<b>Jones</b>: the condition equations (Jones 1969 eqs. 8–18), its complete set in <a href="jones/report.html">jones/</a>.</p>
<p>Files: {links}</p>
<h2>Side by side</h2>{_table(rows, ["quantity", "bundle", "Jones", "bundle / Jones"])}
<h2>Contour charts</h2><div class="pair"><figure><img src="contour.png" alt="bundle contour chart">
<figcaption>bundle</figcaption></figure><figure><img src="jones/contour.png" alt="Jones contour chart">
<figcaption>Jones</figcaption></figure></div>
<p>Map accuracy (bundle): {html.escape(accuracy_statement(float(np.median(bundle.radii.sigma_mean_m)), CONTOUR_INTERVAL_M))}.</p>
<h2>Radii: bundle − Jones</h2><img src="bundle_minus_jones.png" alt="bundle minus Jones radius per feature">
<h2>Attitude</h2>{_table(att, ["sequence", "angle", "bundle (rad ± σ)", "Jones (rad ± σ)", "truth (rad)",
    "bundle z", "Jones z"]) if att else
    _table(_photo_rows(bundle), ["photograph", "swing / tilt / roll (rad)", "σ station e / n / u (m)",
                                 "σ φ / ω / κ (rad)"])}
<h2>Passes (one per sequence)</h2>{_table(pass_rows, ["sequence", "photographs", "clock bias (ms)"])}
<h2>Convergence</h2><img src="convergence.png" alt="sigma0 per iteration">
<h2>Standard deviations of the radii</h2><img src="sigma_mean.png" alt="sigma">
<h2>Residuals</h2><img src="residuals.png" alt="residuals">
<h2>3-D view of the site</h2>{'<img src="view3d.png" alt="3-D view">' if (out / "view3d.png").is_file() else
    "<p>No 3-D view: off-screen rendering was not available (see the log).</p>"}
<h2>Notes of the adjustment</h2><ul>{notes}</ul>
<h2>Screened and rejected readings</h2>{scr}
</body></html>
"""
    atomic_write(out / "report.html", page)
