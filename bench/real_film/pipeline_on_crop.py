"""The film reduction's own detectors on a piece of real film: ``lo.crp.jpg`` read as a framelet.

    python bench/real_film/pipeline_on_crop.py [IMAGE] [--out marks_pipeline.png]

``lunarshape marks`` reads a piece of film with detectors written for any piece of it
(:mod:`framelets.realmarks`); the film reduction reads whole framelets with its own
(:mod:`framelets.detect`), which take a first map of film mm to pixels from the framelet's format
edges. A crop has one format edge and no place on the film, so the first map here comes from that
edge (found by :func:`framelets.realmarks_edge.find_format_edge`, the frame edge at a = +27.519 mm on
the edge-data side) with b = 0 at the crop's first column; the crop (edge data above, film along
the columns, ISIS3 ``lo.crp.jpg``: a 50 µm USGS scan, 6.944 µm a pixel) is turned to the film
reduction's canonical frame (columns toward +a, rows along +b). Then :func:`framelets.detect.find_teeth`
and :func:`framelets.detect.find_gray_scales` (wedge reference points, numbers, levels) run as on a
framelet, with the crop's no-data (the flat 255 beside the scan) masked. Prints what they found and
draws it on the crop.
"""
import argparse
import warnings
from pathlib import Path

import cv2
import numpy as np

from framelets.detect import find_gray_scales, find_teeth
from framelets.edges import Line
from framelets.film import FilmFormat
from framelets.realmarks_base import nodata_mask
from framelets.realmarks_edge import find_format_edge
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES

REPO = Path(__file__).resolve().parents[2]
CROP = REPO / "tests" / "data" / "real" / "lo.crp.jpg"
SCALE = 0.5                      # the 50 µm product: 25 µm / 0.5


def read_crop(path, film):
    """The crop turned to the canonical frame, its validity, the first map and the format edge.

    Returns (canon float32 in [0, 1], valid, approx(a, b) → (u, v), edge Line, to_crop(u, v) → (x, y)).
    """
    crop = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if crop is None:
        raise SystemExit(f"{path}: cannot read the image")
    px_mm = film.scan_pixel_mm / film.magnification / SCALE
    with warnings.catch_warnings(), np.errstate(all="ignore"):     # as find_marks: empty slices of flat rows
        warnings.simplefilter("ignore", RuntimeWarning)
        found = find_format_edge(crop.astype(float), px_mm)
    if found is None or found[0] != 0:
        raise SystemExit(f"{path}: no format edge with the edge data above (as lo.crp.jpg lies)")
    edge = found[1]                                   # y = a_px + b x in the crop
    H = crop.shape[0]
    canon = np.ascontiguousarray(crop.T[:, ::-1]).astype(np.float32) / 255.0     # v = x, u = H − 1 − y
    valid = np.ascontiguousarray(~nodata_mask(crop).T[:, ::-1])
    e_b = np.array([-edge.b, 1.0]) / np.hypot(edge.b, 1.0)     # +b: along the edge, toward +x
    e_a = np.array([e_b[1], -e_b[0]])                          # +a: outward, toward the edge data
    p0 = np.array([H - 1 - edge.a_px, 0.0])                    # the edge at the first column
    k = 1.0 / px_mm
    a_edge = film.format_edge_a_mm

    def approx(a, b):
        return p0 + k * ((a - a_edge) * e_a + b * e_b)

    line = Line(p0, e_b, edge.rms_px, edge.n_columns, edge.rise_px / 1.8)
    return canon, valid, approx, line, (lambda u, v: (v, H - 1 - u))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("image", nargs="?", default=str(CROP))
    ap.add_argument("--out", default="marks_pipeline.png")
    a = ap.parse_args(argv)
    film = FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))
    canon, valid, approx, edge, to_crop = read_crop(a.image, film)
    # a crop has no place along the film: the notch table's b is tried at offsets a third of the
    # notches' search (±0.25 mm) apart over one pitch; the detector finds the notch, the table gives
    # only its shape and number
    teeth, seen = [], []
    pitch = float(np.median(np.diff(film.sawteeth[film.sawteeth[:, 0] % 2 == 0, 3])))
    for off in np.arange(0.0, pitch, 0.15):
        shifted = lambda a_mm, b_mm, off=off: approx(a_mm, b_mm - off)
        for t in find_teeth(canon, film, SCALE, shifted, (edge, edge), edge_width_px=edge.width_px, valid=valid):
            if all(np.nanmax(np.abs(t.corners_px - u.corners_px)) > 2.0 for u in seen):
                seen.append(t)
                teeth.append(t)
    wedges = find_gray_scales(canon, film, SCALE, approx, valid=valid)
    pic = cv2.cvtColor(cv2.imread(a.image, cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR)
    pic = cv2.resize(pic, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    dot = lambda p, c: cv2.circle(pic, tuple(int(round(2 * q)) for q in to_crop(*p)), 5, c, 1, cv2.LINE_AA)
    print(f"{Path(a.image).name}: format edge tilt {1e3 * np.arctan2(-edge.direction[0], edge.direction[1]):+.2f} mrad "
          "(notch numbers are the trial offset's: a crop has no place on the film)")
    for t in teeth:
        for c, p in zip("ab", t.corners_px):
            if not np.isfinite(p).all():
                print(f"  sawtooth {t.number}, corner {c}: its side is no clean edge (the slanted side's light falls off)")
                continue
            x, y = to_crop(*p)
            print(f"  sawtooth {t.number}, corner {c} ({'square' if c == 'ab'[film.square_corner - 2] else 'slanted'} "
                  f"side): crop ({x:.2f}, {y:.2f}) px (rms of its sides {t.rms_px:.2f} px)")
            dot(p, (0, 200, 0) if c == "b" else (0, 200, 200))
    for g in wedges:
        x, y = to_crop(*g.reference_px)
        levels = " ".join(f"{v * 255:.1f}" for v in g.step_levels)
        print(f"  wedge reference point: crop ({x:.2f}, {y:.2f}) px; number "
              f"{g.number:03d}" if g.number_ok else f"  wedge reference point: crop ({x:.2f}, {y:.2f}) px; number unread",
              f"({g.note or 'read'}); step levels {levels} DN")
        dot(g.reference_px, (0, 0, 255))
        if g.number_ok:
            cv2.putText(pic, f"{g.number:03d}", (int(2 * x) - 60, int(2 * y) + 30), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (0, 0, 255), 1, cv2.LINE_AA)
    if not teeth and not wedges:
        print("  nothing found")
    cv2.imwrite(a.out, pic)
    print(f"  {a.out}")


if __name__ == "__main__":
    main()
