"""``lunarshape reduce``: a site directory reduced by Jones' method — attitude, radii, chart and
report (:func:`pipeline.jones.procedure.reduce_site`, :mod:`pipeline.commands.site_outputs`)."""
from pathlib import Path

from pipeline.commands.argtypes import add_reference_km, positive_float


def add_reduce_args(sp):
    """The options of Jones' reduction, shared by ``reduce`` and ``run``."""
    sp.add_argument("--time-correction", choices=("auto", "on", "off"), default="auto",
                    help="Jones' step 6, a time correction per photograph (auto: on when the site "
                         "declares truncated exposure times)")
    add_reference_km(sp)
    sp.add_argument("--no-charts", action="store_true", help="skip the charts, plots and report")
    sp.add_argument("--orbit-tolerance-km", type=positive_float, default=1.0,
                    help="how far a state may lie from the two-body orbit through the other states of "
                         "its sequence before it is refused as a wrong row (default 1 km)")


def register(sub):
    """Add ``lunarshape reduce`` to the command line."""
    s = sub.add_parser("reduce", help="reduce a site directory: attitude, radii, chart, report",
                       description="Read SITE_DIR/{site.toml, states.csv, measurements.csv} and the camera "
                                   "file; write attitude.json, features.csv, screening.csv, the contour "
                                   "chart (PNG, SVG, GeoTIFF), plots and report.html to OUT_DIR.")
    s.add_argument("site_dir", help="site directory: site.toml, states.csv, measurements.csv (+ camera file)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    add_reduce_args(s)
    s.set_defaults(func=_cmd_reduce)


def _cmd_reduce(a):
    from pipeline.io.publish import OutputSet
    from pipeline.jones.procedure import reduce_site
    from pipeline.commands.site_outputs import write_outputs
    opts = reduce_options(a)
    with OutputSet(a.out, "reduce", inputs=[a.site_dir]) as stage:
        red = reduce_site(a.site_dir, opts)
        write_outputs(red, stage, opts)
    print_result(red, a.out)


def reduce_options(a):
    from pipeline.jones.procedure import ReduceOptions
    tc = None if a.time_correction == "auto" else a.time_correction == "on"
    return ReduceOptions(time_correction=tc, reference_km=a.reference_km, charts=not a.no_charts,
                         orbit_tolerance_km=a.orbit_tolerance_km)


def print_result(red, out, truth=None):
    """The reduction's last lines: its result, against the truth where there is one
    (:func:`pipeline.synthetic.truth_check.compare`), and its main files."""
    s = red.summary
    print(f"{s['site']}: {s['n_features']} features, {s['n_condition_equations']} condition equations, "
          f"{s['iterations']} iterations; mean radius {s['mean_radius_km']:.4f} km "
          f"(σ {s['sigma_site_mean_m']:.1f} m from the error model; scatter of the radii / √n "
          f"{s['sigma_mean_m']:.1f} m); {s['n_screened']} readings screened")
    if truth:
        m, f = truth["mean_radius"], truth["features"]
        zs = [abs(v["z"]) for v in truth["attitude"].values()]
        line = (f"  against the truth: mean radius {m['error_m']:+.1f} m ({m['error_over_sigma']:+.2f} σ), "
                f"per-feature RMS {f['radius_error_rms_m']:.1f} m, χ²/n {f['chi2_per_feature']:.2f}"
                + (f", attitude |z| ≤ {max(zs):.2f}" if zs else ""))
        r = (truth.get("readings") or {}).get("matched")
        if r:
            line += f"; readings {100 * r['within_3sigma_2d']:.1f} % within 3σ, pointing {r['pointing_rms_m']:.2f} m"
        print(line)
    for p in ("attitude.json", "features.csv", "contour.png", "report.html", "truth_comparison.json"):
        if (Path(out) / p).exists():
            print(f"  {Path(out) / p}")
