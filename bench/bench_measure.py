"""Time of the measuring on scans per photograph against the film reduction of the same photographs.

    python bench/bench_measure.py SITE_DIR [--scale 0.25] [--json FILE]

SITE_DIR is a site with rendered scans (``lunarshape render SITE_DIR --scale 0.25``). First the
film reduction of every photograph with scans is timed (:func:`framelets.photo.reduce_photo`), then
the measuring (:func:`pipeline.measure.measure_site`: selection, transfer, matching, screening, the
first attitude solution, the second pass) with those reductions reused, so its time is the
measuring's alone. Printed: seconds per photograph of each and their ratio (goal ≤ 1×).
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from framelets.film import FilmFormat  # noqa: E402
from framelets.photo import reduce_photo  # noqa: E402
from pipeline.io import read_site, write_json  # noqa: E402
from pipeline.measure import MeasureOptions, measure_site  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--json")
    a = ap.parse_args()
    site = read_site(a.site_dir)
    film = FilmFormat.from_camera(site.camera)
    reds, t_film = {}, 0.0
    for pid in [p for ps in site.sequences.values() for p in ps]:
        pdir = Path(a.site_dir) / "scans" / pid
        if not pdir.is_dir():
            continue
        t0 = time.perf_counter()
        reds[pid] = reduce_photo(pdir, film, a.scale, progress=False)
        t_film += time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        _, _, s = measure_site(a.site_dir, Path(tmp) / "m", a.scale, MeasureOptions(progress=False), reductions=reds)
        t_meas = time.perf_counter() - t0
    n = len(reds)
    doc = {"photos": n, "scale": a.scale, "film_s_per_photo": t_film / n, "measure_s_per_photo": t_meas / n,
           "ratio": t_meas / t_film, "n_features": s["n_features"], "n_readings": s["n_readings"]}
    if a.json:
        write_json(a.json, doc)
    print(f"{n} photographs at scale {a.scale:g}: film reduction {doc['film_s_per_photo']:.1f} s/photo, "
          f"measuring {doc['measure_s_per_photo']:.1f} s/photo ({doc['ratio']:.2f}×); "
          f"{s['n_features']} features, {s['n_readings']} readings")


if __name__ == "__main__":
    main()
