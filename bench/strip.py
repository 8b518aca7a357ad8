"""Issue 11's strip study: the simulated Apollo 15-like strip (``samples/adjust/apollo15-strip.toml``)
adjusted over many draws of its errors with each set of Light's constraints, and its adjustment's
time and memory against the number of frames.

    python bench/strip.py montecarlo [--trials 100] [--frames 60] [--cases …] [--json F]
    python bench/strip.py scaling [--frames 100 300 1000] [--json F]

``montecarlo``: one geometry, new errors each trial (:func:`pipeline.synthetic.apollo.montecarlo`); per
case and component (stations in track, across, radially; sampled ground points east, north, up)
the RMS error over the trials, the σ the adjustment states, their ratio (scatter / σ: 1 when the
σ are honest; its own sampling error is about 1/√(2·trials)), and each case's improvement over the
one before it (RMS error before / after).

``scaling``: the strip with every constraint, in a child process per size (its peak memory is its
own): wall time of the adjustment (the simulation not counted), iterations and peak resident memory.
"""
import argparse
import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from pipeline.synthetic.apollo import CASES, _adjust_case, _case, _start, build, montecarlo
from pipeline.synthetic.config import read_strip
from pipeline.io.samples import SAMPLES

SAMPLE = SAMPLES / "adjust" / "apollo15-strip.toml"
COMPONENTS = ("station_in_track", "station_cross_track", "station_radial", "point_east", "point_north", "point_up")


def run_montecarlo(trials, frames, cases):
    d = replace(read_strip(SAMPLE), frames=frames)
    doc = {"trials": trials, "frames": frames, "cases": {}}
    before = None
    for case in cases:
        t0 = time.perf_counter()
        r = montecarlo(d, trials, case, progress=True)
        r["wall_s"] = time.perf_counter() - t0
        if before is not None:
            r["improvement_over_previous"] = {c: before[c]["rms_error_m"] / r[c]["rms_error_m"] for c in COMPONENTS}
        doc["cases"][case] = r
        before = r
        print(f"{case:24s} σ₀ {r['sigma0_mean']:.3f}  " + "  ".join(
            f"{c}: RMS {r[c]['rms_error_m']:6.1f} m σ {r[c]['median_sigma_m']:6.1f} ratio {r[c]['pooled_ratio']:.2f}"
            for c in COMPONENTS), flush=True)
    return doc


def _peak_rss_mb():
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith("VmHWM:"):
            return int(ln.split()[1]) / 1024.0


def _child(frames):
    d = replace(read_strip(SAMPLE), frames=int(frames))
    rng = np.random.default_rng(d.seed)
    b, ranges, stellar, passes, truth = build(d, rng)
    s = _case(_start(b, rng), passes, ranges, stellar, d, "orbit+altimeter+stellar")
    t0 = time.perf_counter()
    res = _adjust_case(s, 0, ())
    wall = time.perf_counter() - t0
    print(json.dumps({"frames": int(frames), "points": int(truth["n_points"]), "readings": int(b.n_obs),
                      "wall_s": wall, "iterations": len(res.history), "sigma0": float(res.sigma0),
                      "peak_rss_mb": _peak_rss_mb()}))


def run_scaling(sizes):
    rows = []
    for n in sizes:
        p = subprocess.run([sys.executable, __file__, "--child", str(n)], capture_output=True, text=True)
        if p.returncode:
            raise SystemExit(p.stderr)
        rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{r['frames']:5d} frames {r['points']:7d} points {r['readings']:8d} readings: {r['wall_s']:7.2f} s, "
              f"{r['iterations']} iterations, σ₀ {r['sigma0']:.3f}, peak {r['peak_rss_mb']:.0f} MB", flush=True)
    return {"scaling": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", nargs="?", choices=["montecarlo", "scaling"])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--frames", type=int, nargs="+", help="montecarlo: one number (default 60); scaling: "
                                                           "several (default 100 300 1000)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return _child(a.child)
    if a.what == "montecarlo":
        doc = run_montecarlo(a.trials, (a.frames or [60])[0], a.cases)
    elif a.what == "scaling":
        doc = run_scaling(a.frames or [100, 300, 1000])
    else:
        ap.error("expected montecarlo or scaling")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
