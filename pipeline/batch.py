"""Many sites at once on Dask: a local cluster by default, an existing one given its address.

Each site (simulate + reduce) is one task; the tasks return their features as data, so the workers
need not share a filesystem with the client. The figure is then fitted over all sites together.
"""
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger("lunarshape.batch")


def run_site(site, out_root, seed=1, exact_times=False, charts=True, out_dir=None):
    """Simulate and reduce one sample site into ``out_dir`` (default ``out_root/site``); returns its
    summary and features."""
    from .reduce import ReduceOptions, reduce_site, write_outputs
    from .simulate import SimOptions, simulate
    out = Path(out_dir) if out_dir is not None else Path(out_root) / site
    # no progress bars inside the tasks: the batch shows one bar over the sites
    inp = simulate(site, out / "input", SimOptions(seed=seed, truncate_times=not exact_times, progress=False))
    red = reduce_site(inp, ReduceOptions(progress=False))
    write_outputs(red, out, ReduceOptions(charts=charts))
    r = red.radii
    try:
        from distributed import get_worker
        worker = get_worker().address
    except (ImportError, ValueError):
        worker = None
    return {"site": site, "summary": red.summary, "out": str(out), "worker": worker,
            "feature_id": [str(f) for f in red.feature_ids], "xyz_km": r.xyz_km.tolist(),
            "sigma_mean_m": r.sigma_mean_m.tolist(), "lat_deg": r.lat_deg.tolist(),
            "lon_deg": r.lon_deg.tolist(), "radius_km": r.radius_km.tolist(),
            "n_photos": r.n_photos.tolist()}


def run_batch(sites, out_root, scheduler=None, seed=1, exact_times=False, n_workers=2, charts=True,
              progress=True, out_dirs=None, timeout_s=10.0):
    """Run ``sites`` as a Dask computation and return their results (in the order given).

    ``out_dirs`` (site → directory) writes each site where its caller publishes it from (the
    staging directories of :class:`pipeline.io.OutputSet`); the default is ``out_root/site``.
    A scheduler that does not answer within ``timeout_s`` is an :class:`InputError`.
    """
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm
    from .errors import InputError
    from .io import quiet
    cluster = None
    out_dirs = out_dirs or {}
    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{timeout_s:g}s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(scheduler, f"no Dask scheduler answered within {timeout_s:g} s ({type(e).__name__}: "
                             f"{e}); expected the address of a running scheduler, e.g. tcp://host:8786") from None
        log.info("connected to the Dask scheduler at %s (%d workers)", scheduler,
                 len(client.scheduler_info()["workers"]))
    else:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        log.info("started a local Dask cluster with %d workers", n_workers)
    try:
        futures = {client.submit(run_site, s, str(Path(out_root).resolve()), seed, exact_times, charts,
                                 str(out_dirs[s]) if s in out_dirs else None,
                                 key=f"site-{s}-{seed}-{int(exact_times)}", pure=False): s for s in sites}
        results = {}
        for fut in tqdm(as_completed(futures), total=len(futures), desc="sites", unit="site",
                        disable=not progress or quiet()):
            res = fut.result()
            results[res["site"]] = res
            log.info("%s: mean radius %.4f km from %d features", res["site"],
                     res["summary"]["mean_radius_km"], res["summary"]["n_features"])
        return [results[s] for s in sites]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_all_features(results, path):
    """One ``features.csv`` over every site; the ``site`` column with ``feature_id`` names each feature."""
    from .io import FEATURE_COLUMNS, write_csv
    rows = []
    for r in results:
        for i, f in enumerate(r["feature_id"]):
            rows.append((f, r["n_photos"][i], r["lat_deg"][i], r["lon_deg"][i], r["radius_km"][i],
                         r["sigma_mean_m"][i], *r["xyz_km"][i], r["site"]))
    write_csv(path, FEATURE_COLUMNS + ["site"], rows)


def stack(results):
    xyz = np.vstack([np.array(r["xyz_km"]) for r in results])
    sig = np.concatenate([np.array(r["sigma_mean_m"]) for r in results])
    return xyz, sig
