"""``lunarshape adjust``: the bundle adjustment with Light's constraints — a Lunar Orbiter site
(:mod:`pipeline.commands.adjust_site`), a mapping block or a simulated Apollo strip
(:mod:`pipeline.commands.adjust_block`)."""
import logging
from pathlib import Path

from pipeline.commands.argtypes import add_reference_km
from pipeline.errors import InputError
from pipeline.moon import JONES_REFERENCE_SPHERE_KM

log = logging.getLogger("lunarshape.adjust")


def register(subparsers):
    """Add ``lunarshape adjust`` to the command line."""
    s = subparsers.add_parser(
        "adjust", help="bundle adjustment with Light's constraints: a site directory, or a simulated Apollo strip",
        description="With SITE_DIR: reduce the site by Jones' method and by the bundle adjustment with each "
                    "sequence's stations bound to its orbit through the Table I state (Light 1972b), the "
                    "clock bias of each pass adjusted, the attitude per sequence (as Jones) or per photograph, "
                    "the points free; write the bundle's features.csv, summary.json, attitude.json (with "
                    "--attitude sequence), adjustment.json, chart and report.html beside Jones' complete set "
                    "in OUT/jones/. "
                    "With BLOCK_DIR (camera.toml, photos.csv with pass and time_s columns, measurements.csv, "
                    "orbit.toml, optionally points.csv, ranges.csv, stellar.csv; documented in "
                    "pipeline/bundle/lightfiles.py): a mapping block with Light's constraints; writes "
                    "exterior.csv, points.csv (with latitude, longitude, height), passes.json, termini.csv "
                    "(the altimeter's ground points through PROJ), residuals.csv and adjust.json. "
                    "With --simulate CONFIG.toml (or a sample name, e.g. apollo15-strip): simulate a mapping "
                    "strip — terrain camera, laser altimeter, stellar camera, stations bound to one tracked "
                    "orbit, ground points on LOLA LDEM_4 — and adjust it five ways (the stations from the "
                    "tracked ephemeris alone, bound to the orbit, + the altimeter, + the stellar camera, + "
                    "both); writes adjust.json and the strip as a BLOCK_DIR in OUT/block/.")
    s.add_argument("site_dir", nargs="?", help="a site directory (site.toml, states.csv, measurements.csv, "
                                               "camera file) or a BLOCK_DIR; omit with --simulate")
    s.add_argument("--simulate", metavar="CONFIG",
                   help="a strip CONFIG.toml or a sample name (samples/adjust/, e.g. apollo15-strip)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    s.add_argument("--attitude", choices=("sequence", "photograph"), default="sequence",
                   help="one attitude per sequence, as Jones (default), or one per photograph (weak on a "
                        "single strip: only the points tie the photographs' rotations)")
    s.add_argument("--robust", choices=("huber", "cauchy", "snooping"),
                   help="huber / cauchy: robust weights and a first cut at 4 robust σ, then Baarda's data snooping "
                        "(the w-test of every reading and altimeter distance at α₀ = 0.001, from its redundancy "
                        "number; a rejected reading taken back once it passes); snooping: the w-test alone. "
                        "Every rejection is reported with its line and w (default: none — Jones' screening has "
                        "already run on a site's readings)")
    s.add_argument("--timing", choices=("auto", "independent", "cycle"), default="auto",
                   help="truncated exposure times: independent errors of Δ/√12 each, as Jones; or each "
                        "sequence on one constant camera interval within the truncation's bounds (the "
                        "posterior polygon of the cycle, pipeline/bundle/cycle.py); auto (default): cycle "
                        "where the site's [timing] says constant_cycle = true")
    add_reference_km(s, "contour charts")
    s.add_argument("--no-charts", action="store_true", help="skip the charts, plots and report")
    s.set_defaults(func=_cmd_adjust)


_DEFAULTS = {"attitude": "sequence", "robust": None, "reference_km": JONES_REFERENCE_SPHERE_KM, "no_charts": False, "timing": "auto"}


def _ignored(a, what, names):
    """Say which of the options given do not apply to this form of the command."""
    given = [n for n in names if getattr(a, n, _DEFAULTS[n]) != _DEFAULTS[n]]
    if given:
        log.warning("%s %s not apply to %s: ignored", ", ".join("--" + n.replace("_", "-") for n in given),
                    "does" if len(given) == 1 else "do", what)


def _cmd_adjust(a):
    from pipeline.io.publish import OutputSet
    if a.simulate and a.site_dir:
        raise InputError(a.site_dir, "give either SITE_DIR or --simulate CONFIG, not both")
    if a.simulate:
        from pipeline.commands.adjust_block import simulate_strip
        _ignored(a, "--simulate", ("attitude", "robust", "reference_km", "no_charts", "timing"))
        return simulate_strip(a.simulate, a.out)
    if not a.site_dir:
        raise InputError("adjust", "expected SITE_DIR or --simulate CONFIG.toml")
    if not Path(a.site_dir).is_dir():
        raise InputError(a.site_dir, "not a directory; expected a site directory (site.toml, states.csv, "
                         "measurements.csv) or a mapping block (camera.toml, photos.csv, measurements.csv, "
                         "orbit.toml, …)")
    is_site, is_block = (Path(a.site_dir) / "site.toml").exists(), (Path(a.site_dir) / "photos.csv").exists()
    if not (is_site or is_block):
        raise InputError(a.site_dir, "neither site.toml (a site directory) nor photos.csv (a mapping block) is "
                         "here; expected one of them")
    if not is_site:
        from pipeline.commands.adjust_block import adjust_block
        _ignored(a, "a BLOCK_DIR", ("attitude", "reference_km", "no_charts", "timing"))
        return adjust_block(a.site_dir, a.out, a.robust)
    from pipeline.commands.adjust_site import AdjustOptions, adjust_site_dir, write_adjustment
    opts = AdjustOptions(per=a.attitude, robust=a.robust, reference_km=a.reference_km, charts=not a.no_charts,
                         progress=not getattr(a, "quiet", False), timing=a.timing)
    with OutputSet(a.out, "adjust", inputs=[a.site_dir]) as stage:
        red, jones = adjust_site_dir(a.site_dir, opts)
        write_adjustment(red, jones, stage, opts)
    s, j = red.summary, jones.summary
    print(f"{s['site']}: {s['n_features']} features, {s['n_readings']} readings; bundle (attitude per "
          f"{opts.per}, σ₀ {s['sigma0']:.3f}, {s['iterations']} iterations): mean radius {s['mean_radius_km']:.4f} km "
          f"± {s['sigma_site_mean_m']:.1f} m; Jones: {j['mean_radius_km']:.4f} km ± {j['sigma_site_mean_m']:.1f} m")
    for p in ("features.csv", "adjustment.json", "report.html", "jones/report.html"):
        if (Path(a.out) / p).exists():
            print(f"  {Path(a.out) / p}")
