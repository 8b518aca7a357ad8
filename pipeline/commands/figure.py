"""``lunarshape figure``: mean radius, sphere, ellipse, spheroid and triaxial ellipsoid over any
``features.csv`` files (:func:`pipeline.geometry.figure.figure_document`)."""
from pathlib import Path

from pipeline.errors import InputError


def register(sub):
    """Add ``lunarshape figure`` to the command line."""
    s = sub.add_parser("figure", help="figure fits over any features.csv files",
                       description="Mean radius, sphere, equatorial ellipse, spheroid and triaxial "
                                   "ellipsoid (fixed and free centre) over the features of the files.")
    s.add_argument("features", nargs="+", help="features.csv files (of reduce, run or batch)")
    s.add_argument("--out", required=True, help="output directory for figure.json and figure.png (replaced whole)")
    s.add_argument("--weighted", action="store_true", help="weight by 1/sigma_mean_m²")
    s.add_argument("--robust", action="store_true", help="Huber weights against mountains and valleys")
    s.set_defaults(func=_cmd_figure)


def _cmd_figure(a):
    import os
    import numpy as np
    from pipeline.errors import SolutionError
    from pipeline.geometry.figure import figure_document
    from contour.figure_plot import figure_plot
    from pipeline.io.publish import OutputSet
    from pipeline.io.site import read_features
    from pipeline.io.files import write_json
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
