"""``lunarshape render``: the framelet scans of a simulated site (:mod:`pipeline.synthetic.render`)."""
from pathlib import Path

from pipeline.commands.argtypes import scan_scale
from pipeline.errors import InputError


def register(sub):
    """Add ``lunarshape render`` to the command line."""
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


def _cmd_render(a):
    from pipeline.synthetic.render import Degradation, RenderOptions, render_site
    deg = Degradation.heavy() if a.heavy else Degradation()
    from pipeline.io.cameras import load_camera
    from pipeline.io.site import read_site
    from pipeline.io.samples import resolve_camera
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
