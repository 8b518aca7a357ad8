"""Accuracy of the reduction on every sample site against its simulation's truth.

Prints, per site and configuration (exact times; truncated times without and with Jones' time
correction), the angle errors with their z-scores, the site-mean radius error with the error-model
σ, the per-feature RMS and χ²/n against sigma_mean_m. Writes ``site_accuracy.json``.

    python bench/site_accuracy.py --out out/accuracy [--seed 1]
"""
import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from pipeline.io.samples import sample_sites
from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate

CONFIGS = (("exact", True, None), ("truncated, no time correction", False, False),
           ("truncated, time correction", False, True))


def measure(site, seed, exact, tc, root):
    d = simulate(site, Path(root) / f"{site}-{int(exact)}", SimOptions(seed=seed, truncate_times=not exact))
    truth = json.loads((d / "truth.json").read_text())
    red = reduce_site(d, ReduceOptions(time_correction=tc, charts=False, progress=False))
    return {"site": site, **evaluate(red, truth)}


def evaluate(red, truth):
    """A reduction against the simulation's truth: angle errors (and z), radii, χ²/n."""
    sig = red.attitude.sigma_rad()
    angles = {}
    for i, s in enumerate(red.sequences):
        for k, a in enumerate(("swing", "tilt", "roll")):
            if red.attitude.solved[i, k]:
                e = float(red.attitude.angles_rad[i, k] - truth["attitude"][s][f"{a}_rad"])
                angles[f"{s}.{a}"] = {"error_rad": e, "z": e / sig[i, k]}
    rt = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
    err = (red.radii.radius_km - rt) * 1e3
    return {"iterations": len(red.attitude.history), "angles": angles,
            "mean_error_m": float((red.radii.radius_km.mean() - rt.mean()) * 1e3),
            "sigma_site_mean_m": red.radii.sigma_site_mean_m, "rms_m": float(np.sqrt(np.mean(err ** 2))),
            "chi2_per_n": float(np.mean((err / red.radii.sigma_mean_m) ** 2)),
            # against the full covariance: the part of σ common to the site realised once per site
            "chi2_full_per_n": red.radii.chi2(err) / err.size,
            "fraction_sigma_below_45m": float(np.mean(red.radii.sigma_mean_m < 45)),
            "screened": len(red.screened)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/accuracy")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, exact, tc in CONFIGS:
            print(f"== {name}")
            for site in sample_sites():
                r = measure(site, a.seed, exact, tc, tmp)
                r["config"] = name
                rows.append(r)
                ang = "  ".join(f"{k} {v['error_rad']:+.1e} (z {v['z']:+.1f})" for k, v in r["angles"].items())
                print(f"{site:7s} it {r['iterations']}  mean {r['mean_error_m']:+7.1f} m (σ {r['sigma_site_mean_m']:5.1f})"
                      f"  rms {r['rms_m']:6.1f} m  χ²/n {r['chi2_per_n']:.2f} (full {r['chi2_full_per_n']:.2f})  σ<45 m {100 * r['fraction_sigma_below_45m']:.0f} %"
                      f"  screened {r['screened']}  | {ang}", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "site_accuracy.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out / 'site_accuracy.json'}")


if __name__ == "__main__":
    main()
