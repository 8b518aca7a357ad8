"""Time of the measuring on scans per photograph against the film reduction of the same photographs.

    python bench/bench_measure.py SITE_DIR [--scale 0.25] [--json FILE]

SITE_DIR is a site with rendered scans (``lunarshape render SITE_DIR --scale 0.25``). It runs
:func:`pipeline.measuring.measure.measure_site` as ``lunarshape measure`` does: the film reduction of every
photograph with scans, which hands each scan it decodes to the measuring, then the measuring
(selection, transfer, matching, screening, the first attitude solution, the second pass). Its
own clock splits the two (``measure.json`` ``timing_s``): the level images the measuring makes of
the handed scans are counted as measuring. Printed: seconds per photograph of each and their
ratio (goal ≤ 1×).
"""
import argparse
import tempfile
from pathlib import Path

from pipeline.io.files import write_json
from pipeline.measuring.options import MeasureOptions
from pipeline.measuring.measure import measure_site


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--json")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        _, _, s = measure_site(a.site_dir, Path(tmp) / "m", a.scale, MeasureOptions(progress=False))
    t = s["timing_s"]
    n = t["photos_reduced"]
    doc = {"photos": n, "scale": a.scale, "film_s_per_photo": t["film_reduction"] / n,
           "measure_s_per_photo": t["measuring"] / n, "ratio": t["measuring"] / t["film_reduction"],
           "n_features": s["n_features"], "n_readings": s["n_readings"]}
    if a.json:
        write_json(a.json, doc)
    print(f"{n} photographs at scale {a.scale:g}: film reduction {doc['film_s_per_photo']:.1f} s/photo, "
          f"measuring {doc['measure_s_per_photo']:.1f} s/photo ({doc['ratio']:.2f}×); "
          f"{s['n_features']} features, {s['n_readings']} readings")


if __name__ == "__main__":
    main()
