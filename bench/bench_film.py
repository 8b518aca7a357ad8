"""Benchmark: film reduction of one photograph's framelets against merely decoding its files.

Both in the same process, medians of ``--repeats`` runs; peak RSS reported (the reduction keeps one
framelet at full resolution at a time, plus the overlap strips of all).

    python bench/bench_film.py PHOTO_DIR [--scale 1.0] [--repeats 3] [--out out/bench]
"""
import argparse
import json
import resource
import time
from pathlib import Path

import cv2
import numpy as np

from framelets.film import FilmFormat
from framelets.photo import reduce_photo
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("photo_dir")
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="out/bench")
    a = ap.parse_args()
    film = FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))
    files = sorted(Path(a.photo_dir).glob("framelet_*.png"))
    dec, red = [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        for f in files:
            cv2.imdecode(np.fromfile(str(f), np.uint8), cv2.IMREAD_GRAYSCALE)
        dec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        reduce_photo(a.photo_dir, film, a.scale, progress=False)
        red.append(time.perf_counter() - t0)
    r = {"framelets": len(files), "scale": a.scale, "decode_s_median": float(np.median(dec)),
         "reduce_s_median": float(np.median(red)), "ratio": float(np.median(red) / np.median(dec)),
         "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    print(f"{r['framelets']} framelets at scale {a.scale:g}: decode {r['decode_s_median']:.2f} s, film reduction "
          f"{r['reduce_s_median']:.2f} s (medians of {a.repeats}): ratio {r['ratio']:.1f}; peak RSS {r['peak_rss_mb']:.0f} MB")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_film.json").write_text(json.dumps(r, indent=2) + "\n")


if __name__ == "__main__":
    main()
