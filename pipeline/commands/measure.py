"""``lunarshape measure``: find, carry and read features on the scans of a site
(:func:`pipeline.measuring.measure.measure_site`)."""
from pathlib import Path
from pipeline.commands.argtypes import add_scan_scale, nonneg_float, positive_int, significance
from pipeline.errors import InputError
from pipeline.measuring.options import MeasureOptions, SCREEN_ALPHA


# ----------------------------------------------------------------------------------------- command
def _cmd_measure(a):
    from pipeline.io.publish import OutputSet
    from pipeline.io.site import read_site
    from pipeline.measuring.measure import measure_site
    from pipeline.io.samples import resolve_camera
    from pipeline.io.cameras import load_camera
    site = read_site(a.site_dir)
    if a.camera:
        cam = load_camera(resolve_camera(a.camera))
        if cam.name != site.camera.name:
            raise InputError(a.camera, f"camera {cam.name!r}, but the site {a.site_dir} was taken with "
                             f"{site.camera.name!r} (site.toml): its scans would be misread")
    from contour.measure_plots import write_pictures
    opt = MeasureOptions(per_photo=a.per_photo, second_pass=not a.no_second_pass, relief=a.relief,
                         screen_alpha=a.alpha, pictures=write_pictures)
    with OutputSet(a.out, "measure", inputs=[a.site_dir]) as stage:
        _, problems, s = measure_site(a.site_dir, stage, a.scale, opt)
    print(f"{site.name}: {s['n_features']} features, {s['n_readings']} readings on {s['n_photos_measured']} "
          f"photograph(s); {s['n_rejected']} readings rejected (matching.csv); {len(problems)} problem(s) "
          f"(problems.csv)")
    for f in ("measurements.csv", "matching.csv", "chips.png"):
        print(f"  {Path(a.out) / f}")


def register(sub):
    """Add ``lunarshape measure`` to the command line (called by :func:`pipeline.cli.build_parser`)."""
    s = sub.add_parser("measure", help="find, carry and read features on the scans of a site",
                       description="Reduce the film of every photograph under SITE_DIR/scans/<photo>/, select "
                                   "point-like features on each (about 15 new per photograph, denser near the "
                                   "principal line), carry each to every photograph it falls on by correlation "
                                   "and least-squares matching, screen blunders by forward intersection, and "
                                   "write a site directory ready for `lunarshape reduce`: measurements.csv, "
                                   "matching.csv, chips.png. Reads no truth file.")
    s.add_argument("site_dir", help="site directory: site.toml, states.csv, camera file, scans/<photo>/")
    s.add_argument("--out", required=True, help="output site directory (new, or written by lunarshape; replaced whole)")
    add_scan_scale(s)
    s.add_argument("--camera", help="the camera the scans were taken with (a file or a name in samples/cameras); "
                                    "refused when it is not the site's")
    s.add_argument("--per-photo", type=positive_int, default=MeasureOptions.per_photo,
                   help="new features selected per photograph (Jones: about 15)")
    s.add_argument("--relief", type=nonneg_float, default=MeasureOptions.relief, metavar="SCALES",
                   help="model a bump of relief at each window's centre, of this many blob scales, one height "
                        "per feature seen through each photograph's parallax (default %(default)s: on IP-5 at "
                        "¼ scale, exact times, mean radius +6.3 → +2.3 m, pointing 1.98 → 1.63 m RMS); "
                        "0: the affine plane alone")
    s.add_argument("--alpha", type=significance, default=SCREEN_ALPHA,
                   help="significance of the blunder screen's χ²₂ test of each reading by forward intersection "
                        "(default %(default)g: at 0.001 a 5σ displacement near the parallax escapes up to 4 times "
                        "in 10; at 0.01 under 2, at 0.2–0.9 %% of the good readings rejected)")
    s.add_argument("--no-second-pass", action="store_true",
                   help="skip the second pass after a first attitude solution")
    s.set_defaults(func=_cmd_measure)
