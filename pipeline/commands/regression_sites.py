"""Regression on mean radius: every sample site against ``samples/regression.json``.

For each site the file keeps the truth (the simulated features' mean radius) and the last accepted
result with its standard deviation σ — the σ of the site mean radius from the error model
(``sigma_site_mean_m``: readings, exposure times, attitude, with the correlated parts kept
together); a change of the site mean larger than σ fails. The all-site figure (mean radius, equatorial ellipse) is compared in
the same way with its standard errors. ``--accept`` records the current results after an intended
change.
"""
import datetime
import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline import __version__
from pipeline.commands.batch_tasks import run_site, stack
from pipeline.geometry.figure import fit_surface, mean_radius
from pipeline.io.samples import SAMPLES, sample_sites
from pipeline.io.files import write_json
from pipeline.io.progress import quiet

log = logging.getLogger("lunarshape.regression")
REGRESSION_FILE = SAMPLES / "regression.json"


def current_results(out_root, seed=1, sites=None):
    results = []
    for s in tqdm(sites or sample_sites(), desc="regression sites", unit="site", disable=quiet()):
        results.append(run_site(s, out_root, seed=seed, charts=False))
    return results


def measure(results, out_root):
    doc = {"sites": {}}
    for r in results:
        truth = json.loads((Path(r["out"]) / "input" / "truth.json").read_text())
        doc["sites"][r["site"]] = {
            "truth_mean_radius_km": truth["mean_radius_km"],
            "mean_radius_km": r["summary"]["mean_radius_km"],
            "sigma_m": r["summary"]["sigma_site_mean_m"],
            "n_features": r["summary"]["n_features"],
        }
    xyz, sig = stack(results)
    m, sm = mean_radius(np.linalg.norm(xyz, axis=1))
    e = fit_surface(xyz, "ellipse")
    doc["all_sites"] = {"mean_radius_km": m, "sigma_mean_m": sm,
                        "ellipse_a_km": e.axes_km[0], "sigma_ellipse_a_km": e.sigma["a_km"],
                        "ellipse_b_km": e.axes_km[1], "sigma_ellipse_b_km": e.sigma["b_km"]}
    return doc


def compare(current, accepted):
    """Lines of the comparison and the list of failures."""
    lines, failures = [], []
    for site, c in current["sites"].items():
        a = accepted["sites"].get(site)
        vs_truth = (c["mean_radius_km"] - c["truth_mean_radius_km"]) * 1e3
        if a is None:
            failures.append(f"{site}: no accepted result in {REGRESSION_FILE.name}")
            continue
        d = (c["mean_radius_km"] - a["mean_radius_km"]) * 1e3
        ok = abs(d) <= a["sigma_m"]
        lines.append(f"{site:7s} mean {c['mean_radius_km']:.4f} km  accepted {a['mean_radius_km']:.4f} "
                     f"change {d:+7.2f} m (σ {a['sigma_m']:.1f} m)  vs truth {vs_truth:+7.1f} m  "
                     f"{'ok' if ok else 'CHANGED'}")
        if not ok:
            failures.append(f"{site}: mean radius changed by {d:+.2f} m, more than σ = {a['sigma_m']:.1f} m")
    ca, aa = current["all_sites"], accepted.get("all_sites", {})
    for key, skey in (("mean_radius_km", None), ("ellipse_a_km", "sigma_ellipse_a_km"),
                      ("ellipse_b_km", "sigma_ellipse_b_km")):
        if key not in aa:
            failures.append(f"all sites: no accepted {key}")
            continue
        sig = aa["sigma_mean_m"] * 1e-3 if skey is None else aa[skey]
        d = ca[key] - aa[key]
        ok = abs(d) <= sig
        lines.append(f"all     {key:15s} {ca[key]:.4f} km  accepted {aa[key]:.4f}  change {d * 1e3:+.2f} m "
                     f"(σ {sig * 1e3:.1f} m)  {'ok' if ok else 'CHANGED'}")
        if not ok:
            failures.append(f"all sites: {key} changed by {d * 1e3:+.2f} m, more than σ = {sig * 1e3:.1f} m")
    return lines, failures


def run_regression(out_root, accept=False, seed=1):
    results = current_results(out_root, seed)
    cur = measure(results, out_root)
    if accept:
        doc = {"description": "accepted mean radii of the sample sites (lunarshape regression --accept)",
               "seed": seed, "version": __version__,
               "accepted_on": datetime.date.today().isoformat(), **cur}
        write_json(REGRESSION_FILE, doc)
        return [f"recorded {len(cur['sites'])} sites in {REGRESSION_FILE}"], []
    if not REGRESSION_FILE.exists():
        return [], [f"{REGRESSION_FILE}: missing; run `make regression-accept` to record one"]
    accepted = json.loads(REGRESSION_FILE.read_text())
    if accepted.get("seed") != seed:
        return [], [f"{REGRESSION_FILE}: recorded with seed {accepted.get('seed')}, asked for {seed}"]
    return compare(cur, accepted)
