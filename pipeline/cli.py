"""The ``lunarshape`` command: one subcommand per stage of the pipeline."""
import argparse
import logging
import sys
from pathlib import Path

from pipeline.commands.argtypes import bounded, positive_float, positive_int, scan_scale
from pipeline.errors import InputError

log = logging.getLogger("lunarshape")

DESCRIPTION = """\
lunarshape — Lunar Orbiter film to the shape of the Moon.

Stages: simulate a sample site (or bring your own site directory: site.toml, states.csv,
measurements.csv), reduce it by Jones' (1969) condition equations to the camera attitude and the
selenocentric radius of every feature, fit the figure over any set of features, draw contour charts.
"""


def _cmd_simulate(a):
    from pipeline.io.files import OutputSet, sample_recipe
    from pipeline.synthetic.simulate import SimOptions, simulate
    sample_recipe(a.site)                  # an unknown site is an error before the output is touched
    with OutputSet(a.out, "simulate") as stage:
        simulate(a.site, stage, SimOptions(seed=a.seed, truncate_times=not a.exact_times,
                                           feature_scale=a.feature_scale))
    print(f"wrote synthetic site {a.site} to {a.out}")


def _reduce_opts(a):
    from pipeline.jones.reduce import ReduceOptions
    tc = None if a.time_correction == "auto" else a.time_correction == "on"
    return ReduceOptions(time_correction=tc, reference_km=a.reference_km, charts=not a.no_charts,
                         orbit_tolerance_km=a.orbit_tolerance_km)


def _cmd_reduce(a):
    from pipeline.io.files import OutputSet
    from pipeline.jones.reduce import reduce_site, write_outputs
    opts = _reduce_opts(a)
    with OutputSet(a.out, "reduce", inputs=[a.site_dir]) as stage:
        red = reduce_site(a.site_dir, opts)
        write_outputs(red, stage, opts)
    _print_result(red, a.out)


def _print_result(red, out):
    s = red.summary
    print(f"{s['site']}: {s['n_features']} features, {s['n_condition_equations']} condition equations, "
          f"{s['iterations']} iterations; mean radius {s['mean_radius_km']:.4f} km "
          f"(σ {s['sigma_site_mean_m']:.1f} m from the error model; scatter of the radii / √n "
          f"{s['sigma_mean_m']:.1f} m); {s['n_screened']} readings screened")
    for p in ("attitude.json", "features.csv", "contour.png", "report.html"):
        if (Path(out) / p).exists():
            print(f"  {Path(out) / p}")


def _cmd_run(a):
    from pipeline.io.files import OutputSet, sample_recipe
    from pipeline.jones.reduce import published_input, reduce_site, write_outputs
    from pipeline.synthetic.simulate import SimOptions, simulate
    sample_recipe(a.site)
    out = Path(a.out or Path("out") / a.site)
    with OutputSet(out, "run") as stage:
        inp = simulate(a.site, stage / "input", SimOptions(seed=a.seed, truncate_times=not a.exact_times))
        log.info("simulated %s into %s", a.site, out / "input")
        if a.from_scans:
            from pipeline.synthetic.render import RenderOptions, render_site
            from pipeline.measuring.fromscans import measure_from_scans
            render_site(inp, RenderOptions(scale=a.scale, seed=a.seed))
            inp, problems = measure_from_scans(inp, stage / "from-scans", a.scale, seed=a.seed)
            log.info("film reduction of the scans: %d problem(s) reported in %s", len(problems),
                     out / "from-scans" / "film_reduction.json")
        opts = _reduce_opts(a)
        red = reduce_site(inp, opts)
        published_input(red, stage, out)      # the input as found in the published set
        write_outputs(red, stage, opts)
    _print_result(red, out)


def _cmd_batch(a):
    from pipeline.commands.batch import check_scheduler, run_batch, stack, write_all_features
    from pipeline.geometry.figure import figure_document
    from contour.figure_plot import figure_plot
    from pipeline.io.files import OutputSet, sample_recipe, write_csv, write_json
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
        print(f"{r['site']:8s} {s['n_features']:4d} features  mean radius {s['mean_radius_km']:.4f} km  "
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


def _cmd_figure(a):
    import os
    import numpy as np
    from pipeline.errors import SolutionError
    from pipeline.geometry.figure import figure_document
    from contour.figure_plot import figure_plot
    from pipeline.io.files import OutputSet, read_features, write_json
    seen = {}
    for f in a.features:
        key = os.path.realpath(f)
        if key in seen:
            raise InputError(f, f"given twice (also as {seen[key]}): its features would count double")
        seen[key] = f
    with OutputSet(a.out, "figure", inputs=a.features) as stage:
        xyz, sig, first = [], [], {}
        for f in a.features:
            keys, x, s, lines = read_features(f)
            for k, ln in zip(keys, lines):
                if k in first:
                    raise InputError(f, f"feature {k[1]!r} of site {k[0]!r} again (first in {first[k][0]} line "
                                     f"{first[k][1]}); expected each feature once — the same site given twice?", ln)
                first[k] = (f, ln)
            xyz.append(x)
            sig.append(s)
        xyz, sig = np.vstack(xyz), np.concatenate(sig)
        if len(xyz) < 10:
            raise InputError(a.features[0], f"{len(xyz)} features: the figure fits need at least 10")
        if a.weighted and np.any(sig <= 0):
            raise InputError(a.features[0], "a sigma_mean_m is not positive: cannot weight by 1/σ²")
        try:
            doc = figure_document(xyz, sigma_m=sig if a.weighted else None, robust=a.robust)
            write_json(stage / "figure.json", doc)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError) as e:
            if isinstance(e, InputError):
                raise
            raise SolutionError(a.features[0], f"the figure fits failed ({type(e).__name__}: {e}): the "
                                "features do not determine a surface") from None
        figure_plot(xyz, doc, stage / "figure.png")
    out = Path(a.out)
    print(f"{doc['n_features']} features: mean radius {doc['mean_radius_km']:.4f} km ± {doc['sigma_mean_m']:.1f} m")
    for name, f in doc["fits"].items():
        print(f"  {name:22s} " + "  ".join(
            f"{ax} {f[ax + '_km']:.3f} ± {f['sigma'][ax + '_km']:.3f}" if f["sigma"].get(ax + "_km") is not None
            else f"{ax} undetermined" for ax in "abc") + f" km  rms {f['rms_m']:.0f} m"
            + (f"  (not determined by the data: {', '.join(f['undetermined'])})" if f["undetermined"] else ""))
    print(f"  {out / 'figure.json'}\n  {out / 'figure.png'}")


def _cmd_render(a):
    from pipeline.synthetic.render import Degradation, RenderOptions, render_site
    deg = Degradation.heavy() if a.heavy else Degradation()
    from pipeline.geometry.camera import load_camera
    from pipeline.io.files import read_site, resolve_camera
    cam = load_camera(resolve_camera(a.camera)) if a.camera else None
    site = read_site(a.site_dir)
    if not (Path(a.site_dir) / "truth.json").is_file():
        raise InputError(Path(a.site_dir) / "truth.json", "not found: render draws a simulated site "
                         "(lunarshape simulate writes truth.json)")
    known = [p for ps in site.sequences.values() for p in ps]
    unknown = [p for p in (a.photos or []) if p not in known]
    if unknown:
        raise InputError(Path(a.site_dir) / "site.toml", f"photograph(s) {unknown} are not of this site; "
                         f"expected some of {known}")
    out = render_site(a.site_dir, RenderOptions(scale=a.scale, seed=a.seed, degradation=deg), photos=a.photos,
                      camera=cam)
    where = Path(out[0]).parent if out else Path(a.site_dir) / "scans"
    print(f"rendered {len(out)} photograph(s) of {a.site_dir} into {where}")


def _cmd_framelets(a):
    from framelets.film import FilmFormat
    from framelets.output import write_photo_reduction
    from framelets.photo import reduce_photo
    from pipeline.geometry.camera import load_camera
    from pipeline.io.files import OutputSet, resolve_camera
    cam = load_camera(resolve_camera(a.camera or "lo-moderate-80mm"))
    film = FilmFormat.from_camera(cam)
    with OutputSet(a.out, "framelets", inputs=[a.photo_dir]) as stage:
        red = reduce_photo(a.photo_dir, film, a.scale)
        write_photo_reduction(red, film, stage)
    out = Path(a.out)
    usable = [f for f in red.framelets if f.usable]
    print(f"{Path(a.photo_dir).name}: {len(usable)} of {film.n_framelets} framelets reduced and usable, "
          f"{len(red.framelets) - len(usable)} unusable (masked; no reading is taken from them), "
          f"{len(red.marks)} marks, adjustment RMS {red.rms_um:.2f} µm; {len(red.problems)} problem(s) reported")
    for p in red.problems:
        print(f"  {p['file']}: {p['problem']}")
    print(f"  {out / 'transforms.json'}\n  {out / 'marks.csv'}\n  {out / 'composite.png'}")


def _cmd_regression(a):
    from pipeline.io.files import SAMPLES, OutputSet
    from pipeline.commands.regression import run_regression
    if a.accept and "site-packages" in SAMPLES.parts:
        raise InputError(SAMPLES / "regression.json", "--accept records the accepted results in a source "
                         "checkout's samples/regression.json; this is an installed copy's package data. "
                         "Expected a checkout (pip install -e .) to accept new results")
    with OutputSet(a.out, "regression") as stage:
        lines, failures = run_regression(stage, accept=a.accept, seed=a.seed)
    for ln in lines:
        print(ln)
    for f in failures:
        print(f"REGRESSION: {f}", file=sys.stderr)
    if failures:
        sys.exit(1)
    print("regression: all sites agree with the accepted results" if not a.accept else "")


def build_parser():
    from pipeline.io.files import sample_sites
    from pipeline import __version__
    # -q / -v are accepted before or after the command (default SUPPRESS keeps the earlier one)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log every step (and tracebacks of numerical failures)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="warnings and errors only: no progress bars, no step log")
    p = argparse.ArgumentParser(prog="lunarshape", description=DESCRIPTION, parents=[common],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"lunarshape {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add = sub.add_parser

    def add_parser(name, **kw):
        return _add(name, parents=[common], **kw)
    sub.add_parser = add_parser
    sites = ", ".join(sample_sites())

    def reduce_args(sp):
        sp.add_argument("--time-correction", choices=("auto", "on", "off"), default="auto",
                        help="Jones' step 6, a time correction per photograph (auto: on when the site "
                             "declares truncated exposure times)")
        sp.add_argument("--reference-km", type=bounded(float, 1700.0, 1780.0), default=1735.0,
                        help="reference sphere of the contour chart (default Jones' 1735.000 km)")
        sp.add_argument("--no-charts", action="store_true", help="skip the charts, plots and report")
        sp.add_argument("--orbit-tolerance-km", type=positive_float, default=1.0,
                        help="how far a state may lie from the two-body orbit through the other states of "
                             "its sequence before it is refused as a wrong row (default 1 km)")

    s = sub.add_parser("simulate", help="write a synthetic site directory for a sample site",
                       description=f"Simulate a Lunar Orbiter I site of samples/ ({sites}) at the "
                                   "measurement level: states, readings, truth.json.")
    s.add_argument("site", help=f"a sample site: {sites}")
    s.add_argument("--out", required=True, help="site directory to write (replaced whole)")
    s.add_argument("--seed", type=int, default=1, help="seed of the pointing noise and of the features picked (default 1)")
    s.add_argument("--exact-times", action="store_true", help="do not truncate exposure times to 0.1 s")
    s.add_argument("--feature-scale", type=bounded(float, 0.0, 20.0, low_open=True), default=1.0,
                   help="multiply the number of features (default 1)")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("reduce", help="reduce a site directory: attitude, radii, chart, report",
                       description="Read SITE_DIR/{site.toml, states.csv, measurements.csv} and the camera "
                                   "file; write attitude.json, features.csv, screening.csv, the contour "
                                   "chart (PNG, SVG, GeoTIFF), plots and report.html to OUT_DIR.")
    s.add_argument("site_dir", help="site directory: site.toml, states.csv, measurements.csv (+ camera file)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    reduce_args(s)
    s.set_defaults(func=_cmd_reduce)

    s = sub.add_parser("run", help="simulate and reduce one sample site (make SITE)",
                       description=f"Simulate a sample site ({sites}) into OUT/input and reduce it into OUT.")
    s.add_argument("site", help=f"a sample site: {sites}")
    s.add_argument("--out", help="output directory (default out/SITE; replaced whole)")
    s.add_argument("--seed", type=int, default=1, help="seed of the simulation and of the rendering (default 1)")
    s.add_argument("--exact-times", action="store_true", help="do not truncate exposure times")
    s.add_argument("--from-scans", action="store_true",
                   help="render the framelet scans, reduce their film and measure the features on them "
                        "(lunarshape measure: nothing of the truth is read after rendering)")
    s.add_argument("--scale", type=scan_scale, default=0.25,
                   help="scan resolution for --from-scans, relative to 25 µm per pixel (default 0.25: 100 µm, "
                        "about 5 min a site; 1: 25 µm, about an hour)")
    reduce_args(s)
    s.set_defaults(func=_cmd_run)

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

    s = sub.add_parser("figure", help="figure fits over any features.csv files",
                       description="Mean radius, sphere, equatorial ellipse, spheroid and triaxial "
                                   "ellipsoid (fixed and free centre) over the features of the files.")
    s.add_argument("features", nargs="+", help="features.csv files (of reduce, run or batch)")
    s.add_argument("--out", required=True, help="output directory for figure.json and figure.png (replaced whole)")
    s.add_argument("--weighted", action="store_true", help="weight by 1/sigma_mean_m²")
    s.add_argument("--robust", action="store_true", help="Huber weights against mountains and valleys")
    s.set_defaults(func=_cmd_figure)

    s = sub.add_parser("render", help="render the framelet scans of a simulated site",
                       description="Render every photograph of a simulated site (lunarshape simulate) as "
                                   "Lunar Orbiter framelet scans: SITE_DIR/scans/<photo>/framelet_NN.png and "
                                   "scan_truth.json.")
    s.add_argument("site_dir", help="a simulated site directory (lunarshape simulate; it holds truth.json)")
    s.add_argument("--photos", nargs="+", help="only these photographs")
    s.add_argument("--scale", type=scan_scale, default=1.0,
                   help="resolution relative to 25 µm per pixel at 35 mm scale (default 1; 0.25 for quick runs)")
    s.add_argument("--seed", type=int, default=1, help="seed of the film degradations (default 1)")
    s.add_argument("--heavy", action="store_true", help="the documented worse degradation setting")
    s.add_argument("--camera", help="render as taken by another camera of the spacecraft at the same exposures "
                                    "(a camera file, or a name in samples/cameras, e.g. lo-high-610mm); "
                                    "written to SITE_DIR/scans-<camera>/")
    s.set_defaults(func=_cmd_render)

    s = sub.add_parser("framelets", help="reduce a photograph's framelet scans to photographic coordinates",
                       description="Find gray scales (numbers, reference points), sawteeth and format edges on "
                                   "every framelet of PHOTO_DIR, adjust every framelet's transform together, and "
                                   "write transforms.json, marks.csv (with residuals), problems and a composite.")
    s.add_argument("photo_dir", help="directory of one photograph's framelet_NN.png scans")
    s.add_argument("--out", required=True, help="output directory (replaced whole)")
    s.add_argument("--scale", type=scan_scale, default=None,
                   help="scan resolution relative to 25 µm per pixel (default: read from the scans' size; a "
                        "stated one must agree with it)")
    s.add_argument("--camera", help="camera file or name in samples/cameras (default lo-moderate-80mm; "
                                    "e.g. lo-high-610mm)")
    s.set_defaults(func=_cmd_framelets)

    # commands that register themselves: the measuring on scans (measure), the self-calibrating
    # bundle adjustment (calibrate) and Light's constraints (adjust)
    import importlib
    for mod in ("pipeline.measuring.measure", "pipeline.commands.bundle_command", "pipeline.commands.adjust_site"):
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if not mod.startswith(str(e.name)):
                raise
        else:
            m.register(sub)

    s = sub.add_parser("regression", help="compare each site's mean radius with samples/regression.json",
                       description="Simulate and reduce every sample site and compare each site's mean radius "
                                   "and the all-site figure with the accepted results in samples/regression.json "
                                   "(a change larger than the result's σ fails, exit 1).")
    s.add_argument("--out", default="out/regression", help="where the sites are reduced (replaced whole; default out/regression)")
    s.add_argument("--seed", type=int, default=1, help="seed of the simulations (the accepted results use 1)")
    s.add_argument("--accept", action="store_true", help="record the current results as accepted")
    s.set_defaults(func=_cmd_regression)
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None):
    import signal
    import os
    args = build_parser().parse_args(argv)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    if quiet:
        os.environ["LUNARSHAPE_QUIET"] = "1"          # progress bars off, here and in Dask workers
    else:
        os.environ.pop("LUNARSHAPE_QUIET", None)
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("distributed").setLevel(logging.WARNING)
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    for noisy in ("rasterio", "PIL", "fiona", "numba", "asyncio"):     # their DEBUG is not our steps
        logging.getLogger(noisy).setLevel(logging.INFO if verbose else logging.WARNING)
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)   # SIGTERM cleans up as Ctrl-C does
    except ValueError:                                          # not the main thread (tests, embedding)
        previous = None
    try:
        args.func(args)
    except InputError as e:
        print(f"lunarshape: error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print("lunarshape: interrupted; the output directory is left as it was", file=sys.stderr)
        sys.exit(130)
    except BrokenPipeError:
        # the reader of our output went away (``lunarshape … | head``): the outputs are published
        # before anything is printed, so stop quietly, as a Unix tool does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        sys.exit(141)
    finally:
        from pipeline.io.files import abort_unpublished
        abort_unpublished()          # a set an interrupt caught before its ``with`` took charge
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":
    main()
