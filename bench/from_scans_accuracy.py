"""The whole chain scans → film reduction → attitude → radii against the measurement-level run.

For a simulated site whose scans are rendered (``lunarshape render SITE_DIR``), reduce the site twice
— from its simulated measurements (the spine's measurement level) and from the scans through the
film reduction with the features at their true pixels plus pointing noise
(:func:`pipeline.synthetic.truth_readings.readings_from_truth`; the measuring itself: bench/measure_accuracy.py) — and compare both with the truth:
angle errors and their z, site-mean radius error, per-feature RMS, χ²/n.

    python bench/from_scans_accuracy.py SITE_DIR [--scale 1.0] [--out DIR] [--json FILE]
                                        [--pointing-m 4.0] [--draws N]

``--pointing-m 0.05`` leaves the film reduction's error nearly alone; ``--draws N`` adds a Monte
Carlo over N draws of the pointing noise (seeds 10, 11, …) through the same film reductions and
reports the RMS of each quantity's z (1 for honest σ).
"""
import argparse
import json

import numpy as np
from pathlib import Path

from pipeline.moon import POINTING_M
from pipeline.synthetic.truth_readings import readings_from_truth
from pipeline.io.files import write_json
from pipeline.jones.procedure import ReduceOptions, reduce_site
from site_accuracy import evaluate


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out", help="where the from-scans site directory goes (default SITE_DIR/../from-scans)")
    ap.add_argument("--json", help="write both evaluations to this JSON file")
    ap.add_argument("--pointing-m", type=float, default=POINTING_M, help="pointing noise at lunar scale (m)")
    ap.add_argument("--draws", type=int, default=0, help="Monte Carlo draws of the pointing noise")
    a = ap.parse_args()
    site_dir = Path(a.site_dir)
    out = Path(a.out) if a.out else site_dir.parent / f"{site_dir.name}-from-scans"
    truth = json.loads((site_dir / "truth.json").read_text())
    cache = {}
    fs_dir, problems = readings_from_truth(site_dir, out, a.scale, pointing_m=a.pointing_m, reductions=cache)
    opts = ReduceOptions(charts=False, progress=False)
    doc = {"measurement level": evaluate(reduce_site(site_dir, opts), truth),
           "from scans": evaluate(reduce_site(fs_dir, opts), truth), "film problems": len(problems)}
    if a.draws:
        z = []
        for seed in range(10, 10 + a.draws):
            d, _ = readings_from_truth(site_dir, out.parent / f"{out.name}-draw", a.scale, seed=seed,
                                      pointing_m=a.pointing_m, progress=False, reductions=cache)
            r = evaluate(reduce_site(d, opts), truth)
            z.append([v["z"] for v in r["angles"].values()] + [r["mean_error_m"] / r["sigma_site_mean_m"]])
        z = np.array(z)
        names = list(doc["from scans"]["angles"]) + ["site mean"]
        doc["monte carlo"] = {"draws": a.draws, "z_rms": dict(zip(names, np.sqrt((z ** 2).mean(0)).tolist())),
                              "z_mean": dict(zip(names, z.mean(0).tolist()))}
    if a.json:
        write_json(a.json, doc)
    for name in ("measurement level", "from scans"):
        r = doc[name]
        ang = "  ".join(f"{k} {v['error_rad']:+.2e} (z {v['z']:+.1f})" for k, v in r["angles"].items())
        print(f"{name:18s} {ang}  mean {r['mean_error_m']:+.2f} m (σ {r['sigma_site_mean_m']:.1f})  "
              f"RMS {r['rms_m']:.1f} m  χ²/n {r['chi2_per_n']:.2f}  screened {r['screened']}")
    if a.draws:
        mc = doc["monte carlo"]
        print(f"{a.draws} draws of the pointing noise: z RMS " +
              ", ".join(f"{k} {v:.2f}" for k, v in mc["z_rms"].items()) + "; z mean " +
              ", ".join(f"{k} {v:+.2f}" for k, v in mc["z_mean"].items()))


if __name__ == "__main__":
    main()
