"""Where the measuring's time goes: cProfile of :func:`pipeline.measuring.measure.measure_site` on a rendered
site, the film reductions done first (so the profile is the measuring's alone).

    python bench/profile_measure.py SITE_DIR [--scale 0.25] [--top 18]
"""
import argparse
import cProfile
import pstats
import tempfile
from pathlib import Path

from framelets.film import FilmFormat
from framelets.photo import reduce_photo
from pipeline.io.site import read_site
from pipeline.measuring.options import MeasureOptions
from pipeline.measuring.measure import measure_site


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--top", type=int, default=18, help="rows of the profile, by own time")
    a = ap.parse_args(argv)
    site_dir = Path(a.site_dir)
    site = read_site(site_dir)
    film = FilmFormat.from_camera(site.camera)
    reds = {p: reduce_photo(site_dir / "scans" / p, film, a.scale, progress=False)
            for ps in site.sequences.values() for p in ps if (site_dir / "scans" / p).is_dir()}
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as t:
        prof.runcall(measure_site, site_dir, Path(t) / "m", a.scale, MeasureOptions(progress=False), reductions=reds)
    pstats.Stats(prof).sort_stats("tottime").print_stats(a.top)


if __name__ == "__main__":
    main()
