"""How well the Apollo strip's altimeter distances are checked: their redundancy numbers, the
smallest blunder the w-test finds with 80 % power, and blunders of 10, 20 and 50 σ planted.

    python bench/altimeter_reliability.py [--frames 60]

The strip of ``samples/adjust/apollo15-strip.toml`` with every constraint (orbit, altimeter,
stellar camera) is adjusted with data snooping (``robust="snooping"``): first clean (the false
rejections against α₀·n), then with three distances moved by k σ each.
"""
import argparse
from dataclasses import replace

import numpy as np

from pipeline.synthetic import apollo
from pipeline.synthetic.config import read_strip
from pipeline.bundle.solver import Options, adjust
from pipeline.io.samples import SAMPLES


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    a = ap.parse_args(argv)
    d = replace(read_strip(SAMPLES / "adjust" / "apollo15-strip.toml"), frames=a.frames)
    _, ranges, stellar, passes, _, start = apollo.simulated(d)
    s = apollo._case(start, passes, ranges, stellar, d, "orbit+altimeter+stellar")
    opts = Options(datum="none", robust="snooping")
    res = adjust(s, opts)
    n = s.n_obs
    r = res.tests.redundancy[n:]
    print(f"{s.n_photos} frames, {n} readings, {r.size} distances; clean: {len(res.rejected)} rejected "
          f"(α₀·n = {opts.alpha * (n + r.size):.1f})")
    print(f"distances' redundancy numbers: {r.min():.3f}–{r.max():.3f} (median {np.median(r):.3f}); smallest "
          f"blunder found with 80 % power δ₀/√r = {4.13 / np.sqrt(np.median(r)):.0f} σ "
          f"= {4.13 / np.sqrt(np.median(r)) * d.altimeter_sigma_m:.0f} m")
    rg = s.ranges
    k = np.random.default_rng(3).choice(rg.photo.size, 3, replace=False)
    for big in (10, 20, 50):
        D = rg.distance_km.copy()
        D[k] += big * rg.sigma_km[k]
        out = adjust(s.copy(ranges=replace(rg, distance_km=D)), opts)
        got = sorted(x["distance"] for x in out.rejected if x["kind"] == "distance")
        print(f"  {big:2d} σ on distances {sorted(k.tolist())}: rejected {got}; σ₀ {out.sigma0:.3f}")


if __name__ == "__main__":
    main()
