"""Image to contour over the sample sites, the hard way: render, hide the truth, measure, evaluate.

For each site and each timing (``--times``: truncated, exact or both): simulate, render
at ``--scale``, move ``truth.json`` and every ``scan_truth.json`` out of the site directory, run
``lunarshape measure`` (nothing of the truth in reach), put the truth back, then evaluate the
measured site as ``bench/measure_accuracy.py`` does (readings against their truth, the reduction's
attitude and mean radius against the truth surface at the measured features, the blunder screen).
Over all sites of a timing: the ellipse fitted to the measured features against the ellipse of
the true surface at the same features (their difference over the fits' combined standard error).

    python bench/measure_sites.py [--sites IP-1 IP-2 ...] [--scale 0.25] [--times both] [--work DIR]
                                  [--json FILE]
"""
import argparse
import json
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
from tqdm import tqdm

from measure_accuracy import (blunder_stats, lookalike_stats, reading_stats, reduction_stats,
                              separation_stats, true_readings)
from pipeline.geometry.figure import fit_surface
from pipeline.io.samples import SAMPLES, sample_sites
from pipeline.io.site import read_site
from pipeline.io.files import write_json

BIN = Path(sys.executable).parent


def _run(*args):
    subprocess.run([str(BIN / "lunarshape"), "-q", *map(str, args)], check=True)


def hide_truth(site_dir, vault):
    """Move every truth file of ``site_dir`` under ``vault`` (same relative paths); returns them."""
    moved = []
    for f in [site_dir / "truth.json", *sorted((site_dir / "scans").glob("*/scan_truth.json"))]:
        dest = vault / f.relative_to(site_dir)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(f), dest)
        moved.append((f, dest))
    return moved


def _rendered(site_dir):
    """True when every photograph of the site has its scans (and their truth) under scans/."""
    if not (site_dir / "site.toml").exists():
        return False
    s = read_site(site_dir)
    return all((site_dir / "scans" / p / "scan_truth.json").exists() for ps in s.sequences.values() for p in ps)


def one_site(site, work, scale, exact, seed, keep_scans=False, measure_args=()):
    d = work / f"{site}-{'exact' if exact else 'trunc'}"
    t0 = time.perf_counter()
    if keep_scans and _rendered(d / "site"):
        # rendered before (e.g. a 25 µm site, an hour and more): measured again from the same scans
        shutil.rmtree(d / "measured", ignore_errors=True)
    else:
        _simulate_and_render(site, work, d, scale, exact, seed)
    return _measure(site, d, exact, time.perf_counter() - t0, measure_args)


def _simulate_and_render(site, work, d, scale, exact, seed):
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    _run("simulate", site, "--out", d / "site", "--seed", seed, *(["--exact-times"] if exact else []))
    other = work / f"{site}-trunc" / "site" / "scans"
    if exact and other.is_dir():
        # the scans do not depend on how the times were recorded (same truth, same film): reuse them
        shutil.copytree(other, d / "site" / "scans")
    else:
        _run("render", d / "site", "--scale", scale, "--seed", seed)


def _measure(site, d, exact, t_render, measure_args=()):
    moved = hide_truth(d / "site", d / "vault")
    try:
        t0 = time.perf_counter()
        _run("measure", d / "site", "--out", d / "measured", *measure_args)
        t_measure = time.perf_counter() - t0
    finally:
        for f, dest in moved:
            shutil.move(str(dest), f)
    rows, X, truth = true_readings(d / "site", d / "measured")
    s = read_site(d / "site")
    jones = tomllib.loads((SAMPLES / "sites" / f"{site}.toml").read_text())["n_features"]
    red, rstats = reduction_stats(d / "measured", X, truth)
    doc = {"site": site, "exact_times": exact, "n_features": len(X), "n_features_jones_table_I": jones,
           "n_readings": len(rows), "readings": reading_stats(rows, s.camera.focal_mm)["matched"],
           "readings_by_separation": separation_stats(rows, s.camera.focal_mm),
           "reduction": rstats, "blunders": blunder_stats(d / "site", d / "measured", red, X, truth),
           "lookalikes": lookalike_stats(d / "site", d / "measured", red, X, truth),
           "render_s": t_render, "measure_s": t_measure,
           "matching_noise": json.loads((d / "measured" / "measure.json").read_text()).get("matching_noise")}
    xyz = red.radii.xyz_km
    true_xyz = np.array([X[f] for f in red.feature_ids])
    return doc, xyz, true_xyz


def ellipse_check(xyz, true_xyz):
    e, t = fit_surface(xyz, "ellipse"), fit_surface(true_xyz, "ellipse")
    out = {}
    for k, ax in (("a_km", 0), ("b_km", 1)):
        d = float(e.axes_km[ax] - t.axes_km[ax])
        s = float(np.hypot(e.sigma[k], t.sigma[k]))
        out[k] = {"measured": float(e.axes_km[ax]), "truth": float(t.axes_km[ax]), "difference_km": d,
                  "sigma_km": s, "z": d / s}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sites", nargs="+", default=sample_sites())
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--times", choices=("truncated", "exact", "both"), default="truncated",
                    help="exposure times as recorded (truncated to 0.1 s), exact, or both; the exact-time "
                         "runs reuse the truncated runs' scans from --work when they are there")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", default="out/bench/measure-sites")
    ap.add_argument("--json")
    ap.add_argument("--keep-scans", action="store_true",
                    help="measure again a site already rendered under --work (its scans kept) instead of rendering it anew")
    ap.add_argument("--measure-args", default="", help='more arguments of lunarshape measure, e.g. "--relief 1.5"')
    a = ap.parse_args()
    work = Path(a.work).resolve()
    doc = {"scale": a.scale, "sites": [], "ellipse": {}}
    for exact in {"truncated": [False], "exact": [True], "both": [False, True]}[a.times]:
        xyz, txyz = [], []
        for site in tqdm(a.sites, desc=f"sites ({'exact' if exact else 'truncated'} times)", unit="site"):
            d, x, t = one_site(site, work, a.scale, exact, a.seed, a.keep_scans, a.measure_args.split())
            doc["sites"].append(d)
            xyz.append(x)
            txyz.append(t)
            r, red = d["readings"], d["reduction"]
            print(f"{site:7s} {'exact' if exact else 'trunc'}: {d['n_features']} features (Table I "
                  f"{d['n_features_jones_table_I']}), {r['within_3sigma_2d']:.1%} within 3σ, χ²/n "
                  f"{r['chi2_per_coordinate']:.2f}, pointing {r['pointing_rms_m']:.2f} m; mean radius "
                  f"{red['mean_radius_error_m']:+.1f} m (σ {red['sigma_site_mean_m']:.1f}); blunders "
                  f"{d['blunders']['rejected_planted']:.1%} ({d['blunders']['rejected_detectable']:.1%} of the "
                  f"{d['blunders']['n_detectable']} detectable), look-alikes {d['lookalikes']['rejected_planted']:.1%}; " +
                  ", ".join(f"{k} z {v['z']:+.1f}" for k, v in red["angles"].items()), flush=True)
            if a.json:
                write_json(a.json, doc)
        if len(xyz) > 1:
            doc["ellipse"]["exact" if exact else "truncated"] = ell = ellipse_check(np.vstack(xyz), np.vstack(txyz))
            print("ellipse over the sites: " + ", ".join(f"{k} {v['measured']:.3f} vs {v['truth']:.3f} km "
                                                           f"(z {v['z']:+.1f})" for k, v in ell.items()))
    if a.json:
        write_json(a.json, doc)


if __name__ == "__main__":
    main()
