"""``lunarshape framelets``: one photograph's framelet scans reduced to photographic coordinates
(:func:`framelets.photo.reduce_photo`)."""
from pathlib import Path

from pipeline.commands.argtypes import add_scan_scale


def register(sub):
    """Add ``lunarshape framelets`` to the command line."""
    s = sub.add_parser("framelets", help="reduce a photograph's framelet scans to photographic coordinates",
                       description="Find the edge data's wedges (reference points, typeset numbers, levels), "
                                   "the sawteeth's corners and the format edges on every framelet of PHOTO_DIR, adjust "
                                   "every framelet's transform together, and write transforms.json, marks.csv (with "
                                   "residuals), problems and a composite.")
    s.add_argument("photo_dir", help="directory of one photograph's framelet_NN.png scans")
    s.add_argument("--out", required=True, help="output directory (replaced whole)")
    add_scan_scale(s)
    s.add_argument("--camera", help="camera file or name in samples/cameras (default lo-moderate-80mm; "
                                    "e.g. lo-high-610mm)")
    s.set_defaults(func=_cmd_framelets)


def _cmd_framelets(a):
    from framelets.film import FilmFormat
    from framelets.output import write_photo_reduction
    from framelets.photo import reduce_photo
    from pipeline.io.cameras import load_camera
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import resolve_camera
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
