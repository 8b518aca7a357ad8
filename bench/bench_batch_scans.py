"""Image-to-contour batch on a local Dask cluster: two workers against one, the same sites.

    python bench/bench_batch_scans.py [--sites IP-5 IP-7 IP-9.2] [--scale 0.25] [--json FILE]

Each run is ``lunarshape batch SITES --from-scans`` (:func:`pipeline.batch.run_batch`): per site a
simulation, per photograph a render + film reduction task, per site a measuring + reduction task,
into a fresh temporary directory. Printed: wall time with 1 and with 2 workers and their ratio
(goal ≥ 1.8 on two cores), and each site's mean radius from both runs (they must agree: the
work is deterministic, whichever worker does it).
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from pipeline.batch import run_batch  # noqa: E402
from pipeline.io import write_json  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sites", nargs="+", default=["IP-5", "IP-7", "IP-9.2"])
    ap.add_argument("--scale", type=float, default=0.25)
    ap.add_argument("--json")
    a = ap.parse_args()
    doc = {"sites": a.sites, "scale": a.scale, "runs": {}}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory(prefix="lunarshape-bench-") as tmp:
            t0 = time.perf_counter()
            res = run_batch(a.sites, tmp, n_workers=workers, charts=False, from_scans=True, scale=a.scale,
                            progress=False)
            dt = time.perf_counter() - t0
        failed = [r for r in res if r.get("failed")]
        if failed:                  # a timing of a batch that did not finish its sites says nothing
            raise SystemExit(f"{workers} worker(s): " + "; ".join(f"{r['site']} failed: {r['error']}" for r in failed))
        doc["runs"][workers] = {"wall_s": dt, "mean_radius_km": {r["site"]: r["summary"]["mean_radius_km"] for r in res},
                                "workers_used": sorted({r["worker"] for r in res if r["worker"]})}
        print(f"{workers} worker(s): {dt:.0f} s", flush=True)
    doc["speedup"] = doc["runs"][1]["wall_s"] / doc["runs"][2]["wall_s"]
    for s in a.sites:
        r1, r2 = doc["runs"][1]["mean_radius_km"][s], doc["runs"][2]["mean_radius_km"][s]
        print(f"  {s}: mean radius {r1:.4f} km (1 worker), {r2:.4f} km (2 workers)")
    print(f"speed-up of 2 workers over 1: {doc['speedup']:.2f} (goal ≥ 1.8)")
    if a.json:
        write_json(a.json, doc)


if __name__ == "__main__":
    main()
