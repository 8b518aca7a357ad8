"""Film reduction against the renderer's truth, over every rendered photograph of a site.

Counts gray-scale numbers read correctly / flagged / wrong (separately those whose numerals are cut
off by the framelet edge), and the error of photographic coordinates of random test points on
every framelet and of each framelet's magnification.

    python bench/film_accuracy.py SITE_DIR [--scale 1.0] [--photos A01 A02 ...]
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from framelets.film import FilmFormat  # noqa: E402
from framelets.photo import reduce_photo  # noqa: E402
from pipeline.io import read_site  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--photos", nargs="+")
    a = ap.parse_args()
    site_dir = Path(a.site_dir)
    film = FilmFormat.from_camera(read_site(site_dir).camera)
    tot = dict(photos=0, framelets=0, on_framelet=0, correct=0, flagged=0, wrong=0, cut_off=0, cut_off_right=0)
    errs, mags = [], []
    for pdir in sorted((site_dir / "scans").iterdir()):
        if not (pdir / "scan_truth.json").exists() or (a.photos and pdir.name not in a.photos):
            continue
        truth = json.loads((pdir / "scan_truth.json").read_text())
        red = reduce_photo(pdir, film, a.scale, progress=False)
        tot["photos"] += 1
        rng = np.random.default_rng(0)
        for f in red.framelets:
            t = truth["framelets"][f.index]
            tot["framelets"] += 1
            for g in f.marks.gray_scales:
                px = f.marks.to_file_px(g.reference_px)
                r = min(t["reference_points"], key=lambda r: np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]))
                if g.cut_off:
                    tot["cut_off"] += 1
                    tot["cut_off_right"] += int(g.number_ok and g.number == r["number"])
                    continue
                tot["on_framelet"] += 1
                key = "flagged" if not g.number_ok else "correct" if g.number == r["number"] else "wrong"
                tot[key] += 1
            T = np.array(t["pixel_to_photo"])
            rows, cols = f.shape
            P = np.stack([rng.uniform(0, cols - 1, 50), rng.uniform(0, rows - 1, 50)], 1)
            errs.append(f.file_to_photo(P) - (P @ T[:, :2].T + T[:, 2]))
            mags.append(f.magnification(film, a.scale) / t["magnification"] - 1)
    e = np.vstack(errs) * 1e3
    print(tot)
    print(f"numbers on the framelet read correctly: {tot['correct']}/{tot['on_framelet']}; wrong: {tot['wrong']}; "
          f"cut off, carried correctly: {tot['cut_off_right']}/{tot['cut_off']}")
    print(f"test points: RMS {np.sqrt(np.mean(e ** 2)):.2f} µm, p99 {np.percentile(np.abs(e), 99):.2f} µm; "
          f"magnification error RMS {np.sqrt(np.mean(np.square(mags))):.2e}")


if __name__ == "__main__":
    main()
