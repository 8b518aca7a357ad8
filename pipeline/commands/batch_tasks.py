"""Many sites at once on Dask: a local cluster by default, an existing one given its address.

Each site (simulate + reduce) is one task; the tasks return their features as data, so the workers
need not share a filesystem with the client. The figure is then fitted over all sites together.

With ``from_scans`` the grain is a photograph: per site a simulation task, then one task per
photograph (render its framelets, reduce its film), then the site's task (measure on the scans,
reusing those film reductions, and reduce), which waits on its photographs only — so the
photographs of all sites spread over the workers and a site is measured as soon as its own are
done, while the others' photographs go on (:func:`_photo_priority` orders them). The scans are
files: on an existing cluster OUT must be on a filesystem every worker sees.

A site that fails (bad input, a solution refused, or a fault) fails alone: its task's error is
returned as a failure record — the site, the error's type and message — and the other sites go on.
"""
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger("lunarshape.batch")


def run_site(site, out_root, seed=1, exact_times=False, charts=True, out_dir=None):
    """Simulate and reduce one sample site into ``out_dir`` (default ``out_root/site``); returns its
    summary and features."""
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    from pipeline.commands.site_outputs import published_input, write_outputs
    from pipeline.synthetic.simulate import SimOptions, simulate
    out = Path(out_dir) if out_dir is not None else Path(out_root) / site
    # no progress bars inside the tasks: the batch shows one bar over the sites
    inp = simulate(site, out / "input", SimOptions(seed=seed, truncate_times=not exact_times))
    red = reduce_site(inp, ReduceOptions(progress=False))
    from pipeline.synthetic.truth_check import compare_site
    truth = compare_site(red, inp)                       # after the reduction, never read by it
    published_input(red, out, Path(out_root) / site)
    write_outputs(red, out, ReduceOptions(charts=charts), truth=truth)
    return _site_result(site, red, out, truth)


def _site_result(site, red, out, truth=None):
    """What a site task returns to the client: its summary and features as data, and its
    comparison with the truth (:func:`pipeline.synthetic.truth_check.compare`)."""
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
            "n_photos": r.n_photos.tolist(), "truth": truth}


def simulate_site(site, out, seed=1, exact_times=False):
    """Simulate a sample site into ``out/input``; returns the input directory and its photo ids."""
    from pipeline.io.site import read_site
    from pipeline.synthetic.simulate import SimOptions, simulate
    inp = simulate(site, Path(out) / "input", SimOptions(seed=seed, truncate_times=not exact_times))
    s = read_site(inp)
    return str(inp), [p for ps in s.sequences.values() for p in ps]


def film_photo(site_dir, photo, scale, seed=1):
    """Render one photograph's framelets and reduce its film (a task of the photograph grain).

    Returns (photo id, :class:`framelets.photo.PhotoReduction` or None). A failed film reduction
    is None: the site's measuring, finding no reduction of the photograph, tries it again and
    reports its problem with the others (a failure is rare; its message is kept in one place)."""
    from framelets.film import FilmFormat
    from framelets.photo import reduce_photo
    from pipeline.synthetic.render import RenderOptions, render_site
    from pipeline.errors import InputError
    from pipeline.io.site import read_site
    render_site(site_dir, RenderOptions(scale=scale, seed=seed, progress=False), photos=[photo])
    film = FilmFormat.from_camera(read_site(site_dir).camera)
    try:
        return photo, reduce_photo(Path(site_dir) / "scans" / photo, film, None, progress=False)
    except InputError:
        return photo, None


def measure_reduce_site(site, site_dir, out, final, charts, *photos):
    """Measure a site on its scans with its photographs' film reductions, reduce it, write its
    outputs into ``out`` (to be published as ``final``)."""
    from pipeline.measuring.options import MeasureOptions
    from pipeline.measuring.measure import measure_site
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    from pipeline.commands.site_outputs import published_input, write_outputs
    reductions = {p: red for p, red in photos if red is not None}
    from contour.measure_plots import write_pictures
    meas, _, _ = measure_site(site_dir, Path(out) / "from-scans", None,
                              MeasureOptions(progress=False, pictures=write_pictures),
                              reductions=reductions)
    red = reduce_site(meas, ReduceOptions(progress=False))
    from pipeline.synthetic.truth_check import compare_site
    truth = compare_site(red, site_dir, meas)            # after the reduction: the truth of what it measured
    published_input(red, out, final)
    write_outputs(red, out, ReduceOptions(charts=charts), truth=truth)
    return _site_result(site, red, out, truth)


def check_scheduler(scheduler, timeout_s=10.0):
    """Refuse at once an address nothing listens on (Dask's client retries a refused port until its
    timeout); an address that answers is left to the client's own handshake."""
    import socket
    from distributed.comm.addressing import parse_address, parse_host_port
    from pipeline.errors import InputError
    try:
        scheme, loc = parse_address(scheduler)
        if scheme not in ("tcp", "tls"):
            return
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise InputError(scheduler, f"not a scheduler address ({e}); expected e.g. tcp://host:8786") from None
    try:
        conn = socket.create_connection((host, port), timeout=timeout_s)
    except OSError as e:
        raise InputError(scheduler, f"no Dask scheduler listens there ({e.strerror or type(e).__name__}); expected "
                         f"the address of a running scheduler, e.g. tcp://host:8786") from None
    if scheme != "tcp":
        conn.close()
        return
    # a Dask server speaks first: its handshake's frame length (8 bytes, little-endian) at once. A
    # service that waits for a request (HTTP) sends nothing, and Dask's client would wait forever.
    try:
        conn.settimeout(min(timeout_s, 5.0))
        head = b""
        while len(head) < 8:
            chunk = conn.recv(8 - len(head))
            if not chunk:
                break
            head += chunk
    except OSError:
        head = None
    finally:
        conn.close()
    if head is None or len(head) < 8 or not 0 < int.from_bytes(head, "little") < 1 << 26:
        raise InputError(scheduler, "something listens there but it is not a Dask scheduler (no Dask handshake "
                         f"within {min(timeout_s, 5.0):g} s); expected the address of a running scheduler, "
                         "e.g. tcp://host:8786")


def _connect(scheduler, n_workers, timeout_s):
    """A Dask client: to ``scheduler`` (checked within ``timeout_s``) or to a new local cluster.

    Dask's own INFO lines (scheduler, nanny and worker start-up) are news only with ``-v``: below
    that its loggers, here and in the worker processes (which inherit the environment), are set
    to warnings."""
    import os
    hush = not logging.getLogger("lunarshape").isEnabledFor(logging.DEBUG)
    if hush:
        os.environ["DASK_LOGGING__DISTRIBUTED"] = "warning"
        import dask
        dask.config.set({"logging.distributed": "warning"})
    from dask.distributed import Client, LocalCluster
    if hush:
        for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.worker",
                     "distributed.core", "distributed.http.proxy"):
            logging.getLogger(name).setLevel(logging.WARNING)
    from pipeline.errors import InputError
    if scheduler:
        check_scheduler(scheduler, timeout_s)
        try:
            client = Client(scheduler, timeout=f"{timeout_s:g}s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(scheduler, f"no Dask scheduler answered within {timeout_s:g} s ({type(e).__name__}: "
                             f"{e}); expected the address of a running scheduler, e.g. tcp://host:8786") from None
        except Exception as e:      # something listens but does not speak Dask (its bytes read as a length)
            raise InputError(scheduler, f"the service there is not a Dask scheduler ({type(e).__name__}: "
                             f"{str(e)[:120]}); expected the address of a running scheduler") from None
        log.info("connected to the Dask scheduler at %s (%d workers)", scheduler,
                 len(client.scheduler_info()["workers"]))
        return client, None
    cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None)
    log.info("started a local Dask cluster with %d workers", n_workers)
    return Client(cluster), cluster


def _failure(site, exc):
    """A failed site's record: what went wrong, in the words of its error; a fault (not bad input)
    is logged with its traceback at debug level."""
    from pipeline.errors import InputError
    if not isinstance(exc, InputError):
        log.debug("%s failed", site, exc_info=exc)
    return {"site": site, "failed": True, "error_type": type(exc).__name__, "error": str(exc)}


def _outcome(fut, site):
    """A finished site future's result, or its failure record."""
    try:
        return fut.result()
    except Exception as e:          # noqa: BLE001 — any site's failure is reported, the batch goes on
        log.error("%s failed: %s: %s", site, type(e).__name__, e)
        return _failure(site, e)


def run_batch(sites, out_root, scheduler=None, seed=1, exact_times=False, n_workers=2, charts=True,
              progress=True, out_dirs=None, timeout_s=10.0, from_scans=False, scale=0.25):
    """Run ``sites`` as a Dask computation and return their results (in the order given): each
    a site's result (:func:`_site_result`) or, for a site that failed, its failure record
    (``"failed": True``, ``error_type``, ``error``).

    ``out_dirs`` (site → directory) writes each site where its caller publishes it from (the
    staging directories of :class:`pipeline.io.publish.OutputSet`); the default is ``out_root/site``.
    A scheduler that does not answer within ``timeout_s`` is an :class:`InputError`.
    """
    from dask.distributed import as_completed
    from tqdm import tqdm
    from pipeline.io.progress import quiet
    out_dirs = out_dirs or {}
    client, cluster = _connect(scheduler, n_workers, timeout_s)
    try:
        if from_scans:
            return _run_from_scans(client, sites, out_root, out_dirs, seed, exact_times, charts, scale,
                                   progress and not quiet())
        futures = {client.submit(run_site, s, str(Path(out_root).resolve()), seed, exact_times, charts,
                                 str(out_dirs[s]) if s in out_dirs else None,
                                 key=f"site-{s}-{seed}-{int(exact_times)}", pure=False): s for s in sites}
        results = {}
        for fut in tqdm(as_completed(futures), total=len(futures), desc="sites", unit="site",
                        disable=not progress or quiet()):
            s = futures[fut]
            results[s] = res = _outcome(fut, s)
            if not res.get("failed"):
                log.info("%s: mean radius %.4f km from %d features", s,
                         res["summary"]["mean_radius_km"], res["summary"]["n_features"])
        return [results[s] for s in sites]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


#: a site's measuring runs as soon as its photographs are done, before any photograph waiting
_MEASURE_PRIORITY = 1 << 40
_SITE_STRIDE = 1 << 20      # more photographs than any site has


def _photo_priority(i_site, k_photo, n_sites):
    """Dask priority (higher first) of photograph ``k_photo`` of the ``i_site``-th site: the sites'
    photographs in order, each site's measuring overlapping the next site's photographs — except the
    last two sites', taken in turn, so that their measurings run side by side at the end instead of
    the last one alone (measured on three sites at ¼ scale: the last site's 30 s left one of two
    workers idle for 53 s of 623)."""
    last_two = max(n_sites - 2, 0)
    if i_site < last_two:
        return (n_sites - i_site) * _SITE_STRIDE - k_photo
    return 2 * _SITE_STRIDE - 2 * k_photo - (i_site - last_two)


def _run_from_scans(client, sites, out_root, out_dirs, seed, exact_times, charts, scale, progress):
    """The photograph-grain graph of :func:`run_batch` with ``from_scans``."""
    from dask.distributed import as_completed
    from tqdm import tqdm
    outs = {s: str(out_dirs.get(s, Path(out_root).resolve() / s)) for s in sites}
    sims = {client.submit(simulate_site, s, outs[s], seed, exact_times, key=f"simulate-{s}-{seed}", pure=False): s
            for s in sites}
    results, site_futures = {}, {}
    bar = tqdm(total=len(sites), desc="sites (from scans)", unit="site", disable=not progress)
    photo_bar = tqdm(total=0, desc="photographs", unit="photo", disable=not progress)
    for fut in as_completed(sims):
        s = sims[fut]
        res = _outcome(fut, s)
        if isinstance(res, dict):                   # the simulation failed: nothing to render
            results[s] = res
            bar.update()
            continue
        site_dir, photos = res
        log.info("%s simulated: %d photographs to render and reduce", s, len(photos))
        i_site = sites.index(s)
        pf = [client.submit(film_photo, site_dir, p, scale, seed, key=f"film-{s}-{p}-{seed}", pure=False,
                            priority=_photo_priority(i_site, k, len(sites)))
              for k, p in enumerate(photos)]
        photo_bar.total += len(pf)
        photo_bar.refresh()
        for f in pf:
            f.add_done_callback(lambda _f: photo_bar.update())
        site_futures[client.submit(measure_reduce_site, s, site_dir, outs[s], str(Path(out_root).resolve() / s),
                                   charts, *pf, key=f"measure-{s}-{seed}", pure=False,
                                   priority=_MEASURE_PRIORITY)] = s
    for fut in as_completed(site_futures):
        s = site_futures[fut]
        results[s] = res = _outcome(fut, s)
        bar.update()
        if not res.get("failed"):
            log.info("%s: mean radius %.4f km from %d features measured on its scans", s,
                     res["summary"]["mean_radius_km"], res["summary"]["n_features"])
    photo_bar.close()
    bar.close()
    return [results[s] for s in sites]


def write_all_features(results, path):
    """One ``features.csv`` over every site; the ``site`` column with ``feature_id`` names each feature."""
    from pipeline.io.site import FEATURE_COLUMNS
    from pipeline.io.files import write_csv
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
