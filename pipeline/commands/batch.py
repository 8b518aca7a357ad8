"""``lunarshape batch``: many sample sites on Dask (a local cluster, or the user's scheduler), each
published whole, then the figure fitted over all (:mod:`pipeline.commands.batch_tasks`)."""
from pathlib import Path

from pipeline.commands.argtypes import positive_int, scan_scale
from pipeline.errors import InputError
from pipeline.io.samples import sample_sites


def register(sub):
    """Add ``lunarshape batch`` to the command line."""
    sites = ", ".join(sample_sites())
    s = sub.add_parser("batch", help="many sites on Dask, then the figure over all",
                       description="Run sample sites as a Dask computation (a local cluster, or an existing "
                                   "one with --scheduler), then fit the figure over all their features.")
    s.add_argument("sites", nargs="+", help=f"sample sites: {sites}")
    s.add_argument("--out", default="out", help="root directory: OUT/SITE per site (each replaced whole), and "
                                                "OUT/features.csv, figure.json, figure.png over all")
    s.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                                       "(default: a local cluster)")
    s.add_argument("--workers", type=positive_int, default=2, help="workers of the local cluster (default 2)")
    s.add_argument("--seed", type=int, default=1, help="seed of every site's simulation (default 1)")
    s.add_argument("--exact-times", action="store_true", help="do not truncate exposure times")
    s.add_argument("--no-charts", action="store_true", help="skip each site's charts, plots and report")
    s.add_argument("--from-scans", action="store_true",
                   help="render every site's framelet scans and measure the features on them (nothing of the "
                        "truth is read after rendering); one Dask task per photograph renders and reduces its "
                        "film, one per site measures and reduces. On an existing cluster OUT must be on a "
                        "filesystem all workers see")
    s.add_argument("--scale", type=scan_scale, default=0.25,
                   help="scan resolution for --from-scans (1: 25 µm per pixel; default 0.25)")
    s.set_defaults(func=_cmd_batch)


def _cmd_batch(a):
    from pipeline.commands.batch_tasks import check_scheduler, run_batch, stack, write_all_features
    from pipeline.geometry.figure import figure_document
    from contour.figure_plot import figure_plot
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import sample_recipe
    from pipeline.io.files import write_csv, write_json
    for s in a.sites:
        sample_recipe(s)
    if len(set(a.sites)) != len(a.sites):
        raise InputError(a.sites[0], "a site is named twice; expected each site once")
    if a.scheduler:
        check_scheduler(a.scheduler)        # before any output directory is made
    out = Path(a.out)
    # each site's directory is published whole, all of them after everything is computed; a site
    # that failed is reported (batch_failures.csv) and the others published
    sets = {}
    try:
        for s in a.sites:
            sets[s] = OutputSet(out / s, "batch")
        outcome = run_batch(a.sites, out, scheduler=a.scheduler, seed=a.seed, exact_times=a.exact_times,
                            n_workers=a.workers, charts=not a.no_charts,
                            out_dirs={s: st.stage for s, st in sets.items()},
                            from_scans=a.from_scans, scale=a.scale)
        results = [r for r in outcome if not r.get("failed")]
        failures = [r for r in outcome if r.get("failed")]
        if not results:
            raise InputError(a.sites[0], f"every site failed — {failures[0]['site']}: {failures[0]['error']}"
                             + (f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""))
        xyz, sig = stack(results)
        doc = figure_document(xyz)
        for r in results:
            sets[r["site"]].publish()
        for r in failures:
            sets[r["site"]].abort()
    except BaseException:
        for st in sets.values():
            st.abort()
        raise
    write_all_features(results, out / "features.csv")
    write_json(out / "figure.json", doc)
    figure_plot(xyz, doc, out / "figure.png", f"figure over {len(results)} sites")
    fail_csv = out / "batch_failures.csv"
    if failures:
        write_csv(fail_csv, ["site", "error_type", "error"], [(r["site"], r["error_type"], r["error"]) for r in failures])
    elif fail_csv.exists():
        fail_csv.unlink()                  # a stale list from an earlier batch into the same OUT
    for r in results:
        s = r["summary"]
        t = r.get("truth")
        vs = "" if not t else (f"  truth {t['mean_radius']['error_m']:+.1f} m "
                               f"({t['mean_radius']['error_over_sigma']:+.2f} σ), RMS {t['features']['radius_error_rms_m']:.1f} m")
        print(f"{r['site']:8s} {s['n_features']:4d} features  mean radius {s['mean_radius_km']:.4f} km{vs}  "
              f"(worker {r['worker']})")
    for r in failures:
        print(f"{r['site']:8s} FAILED: {r['error_type']}: {r['error']}")
    e = doc["fits"]["ellipse"]

    def val(v, digits, unit):       # a fit the data do not determine has null values and σ
        return "undetermined" if v is None else f"{v:.{digits}f} {unit}"

    sig = e.get("sigma") or {}
    ellipse = ("undetermined by these sites (figure.json says why)" if e.get("a_km") is None else
               f"a = {val(e['a_km'], 3, 'km')} ± {val(sig.get('a_km'), 3, 'km')}, "
               f"b = {val(e['b_km'], 3, 'km')} ± {val(sig.get('b_km'), 3, 'km')}")
    print(f"all sites: {doc['n_features']} features, mean radius {val(doc['mean_radius_km'], 4, 'km')} "
          f"± {val(doc['sigma_mean_m'], 1, 'm')}; ellipse {ellipse}")
    print(f"  {out / 'figure.json'}\n  {out / 'features.csv'}\n  {out / 'figure.png'}")
    if failures:
        # the batch is not whole: exit 2 as for bad input, the failed sites named
        raise InputError(fail_csv, f"{len(failures)} of {len(a.sites)} sites failed "
                         f"({', '.join(r['site'] for r in failures)}); the others are published and the "
                         "figure fitted over them")
