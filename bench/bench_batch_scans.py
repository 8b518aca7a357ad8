"""Image-to-contour batch on a local Dask cluster: two workers against one, the same sites.

    python bench/bench_batch_scans.py [--sites IP-5 IP-7 IP-9.2] [--scale 0.25] [--pairs 1] [--json FILE]

Each run is ``lunarshape batch SITES --from-scans`` (:func:`pipeline.commands.batch_tasks.run_batch`): per site a
simulation, per photograph a render + film reduction task, per site a measuring + reduction task,
into a fresh temporary directory. Printed: wall time with 1 and with 2 workers and their ratio
(goal ≥ 1.8 on two cores), and each site's mean radius from every run (they must agree: the
work is deterministic, whichever worker does it).

``--pairs N`` runs N pairs, alternating which goes first (1 then 2 workers, then 2 then 1, …), so
that a machine slowing down or speeding up over the runs moves the pairs' ratios in opposite
directions; their median is the figure to quote.
"""
import argparse
import tempfile
import time

import numpy as np

from pipeline.commands.batch_tasks import run_batch
from pipeline.io.files import write_json


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sites", nargs="+", default=["IP-5", "IP-7", "IP-9.2"])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--pairs", type=int, default=1, help="pairs of runs, alternating their order (default 1)")
    ap.add_argument("--json")
    a = ap.parse_args()
    doc = {"sites": a.sites, "scale": a.scale, "pairs": []}
    for j in range(a.pairs):
        pair, order = {}, (1, 2) if j % 2 == 0 else (2, 1)
        for workers in order:
            pair[workers] = _run(a.sites, a.scale, workers)
            print(f"pair {j + 1}: {workers} worker(s): {pair[workers]['wall_s']:.0f} s", flush=True)
        doc["pairs"].append({"runs": pair, "first": order[0], "speedup": pair[1]["wall_s"] / pair[2]["wall_s"]})
        print(f"pair {j + 1}: speed-up {doc['pairs'][-1]['speedup']:.2f}", flush=True)
    runs = [r for p in doc["pairs"] for r in p["runs"].values()]
    for s in a.sites:
        radii = sorted({r["mean_radius_km"][s] for r in runs})
        print(f"  {s}: mean radius {radii[0]:.4f} km" + ("" if len(radii) == 1 else f" … {radii[-1]:.4f} km: RUNS DISAGREE"))
    doc["speedup_median"] = float(np.median([p["speedup"] for p in doc["pairs"]]))
    each = ", ".join(f"{p['speedup']:.2f}" for p in doc["pairs"])
    print(f"speed-up of 2 workers over 1: median {doc['speedup_median']:.2f} of {each} (goal ≥ 1.8)")
    if a.json:
        write_json(a.json, doc)


def _run(sites, scale, workers):
    with tempfile.TemporaryDirectory(prefix="lunarshape-bench-") as tmp:
        t0 = time.perf_counter()
        res = run_batch(sites, tmp, n_workers=workers, charts=False, from_scans=True, scale=scale, progress=False)
        dt = time.perf_counter() - t0
    failed = [r for r in res if r.get("failed")]
    if failed:                  # a timing of a batch that did not finish its sites says nothing
        raise SystemExit(f"{workers} worker(s): " + "; ".join(f"{r['site']} failed: {r['error']}" for r in failed))
    return {"wall_s": dt, "mean_radius_km": {r["site"]: r["summary"]["mean_radius_km"] for r in res},
            "workers_used": sorted({r["worker"] for r in res if r["worker"]})}


if __name__ == "__main__":
    main()
