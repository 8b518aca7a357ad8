"""The whole chain scans → film reduction → attitude → radii against the measurement-level run.

For a simulated site whose scans are rendered (``lunarshape render SITE_DIR``), reduce the site twice
— from its simulated measurements (the spine's measurement level) and from the scans through the
film reduction (:func:`pipeline.fromscans.measure_from_scans`) — and compare both with the truth:
angle errors and their z, site-mean radius error, per-feature RMS, χ²/n.

    python bench/from_scans_accuracy.py SITE_DIR [--scale 1.0] [--out DIR] [--json FILE]
"""
import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from pipeline.fromscans import measure_from_scans  # noqa: E402
from pipeline.io import write_json  # noqa: E402
from pipeline.reduce import ReduceOptions, reduce_site  # noqa: E402
from site_accuracy import evaluate  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--out", help="where the from-scans site directory goes (default SITE_DIR/../from-scans)")
    ap.add_argument("--json", help="write both evaluations to this JSON file")
    a = ap.parse_args()
    site_dir = Path(a.site_dir)
    out = Path(a.out) if a.out else site_dir.parent / f"{site_dir.name}-from-scans"
    truth = json.loads((site_dir / "truth.json").read_text())
    fs_dir, problems = measure_from_scans(site_dir, out, a.scale)
    opts = ReduceOptions(charts=False, progress=False)
    doc = {"measurement level": evaluate(reduce_site(site_dir, opts), truth),
           "from scans": evaluate(reduce_site(fs_dir, opts), truth), "film problems": len(problems)}
    if a.json:
        write_json(a.json, doc)
    for name in ("measurement level", "from scans"):
        r = doc[name]
        ang = "  ".join(f"{k} {v['error_rad']:+.2e} (z {v['z']:+.1f})" for k, v in r["angles"].items())
        print(f"{name:18s} {ang}  mean {r['mean_error_m']:+.2f} m (σ {r['sigma_site_mean_m']:.1f})  "
              f"RMS {r['rms_m']:.1f} m  χ²/n {r['chi2_per_n']:.2f}  screened {r['screened']}")


if __name__ == "__main__":
    main()
