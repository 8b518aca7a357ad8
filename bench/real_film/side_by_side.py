"""The real crop beside a rendered framelet's edge data at the same pixel size and orientation.

    python bench/real_film/side_by_side.py FRAMELET.png --scale 0.5 --out side_by_side.png
                                           [--camera lo-moderate-80mm] [--b-start-mm B]

``lo.crp.jpg`` (ISIS3, a framelet of a USGS 50 µm scan: 6.944 µm a pixel at spacecraft scale) on
the left; on the right the same 2.78 × 2.66 mm of film from a framelet rendered at ``--scale 0.5``
(25 µm / 0.5 = 50 µm on the 35 mm film: the same pixel), turned as the crop lies — edge data above,
the format below, the film along the columns. The rendered framelet's scan truth
(``scan_truth.json`` beside it) gives its transform; the window starts ``--b-start-mm`` after the
scan line's start (default 0: where the crop's scan starts, column 53).
"""
import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from framelets.edges import remap_points
from framelets.film import FilmFormat
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES

REAL = Path(__file__).resolve().parents[2] / "tests" / "data" / "real" / "lo.crp.jpg"
#: the crop's layout (FINDINGS §1): the format edge at row ≈ 240, the scan over columns 53–436
CROP_EDGE_ROW, CROP_SCAN = 240.0, (53, 436)


def rendered_view(path, film, shape, px_mm, b0_mm, edge_row=CROP_EDGE_ROW, scan=CROP_SCAN):
    """A rendered framelet resampled, through its true transform, onto a grid laid as the crop lies:
    row y ↔ out = (``edge_row`` − y)·px, column x ↔ b = ``b0_mm`` + (x − ``scan[0]``)·px; 255 beyond
    columns ``scan`` and the framelet, as beside the crop's scan. Returns (uint8 view, its scan truth)."""
    truth = json.loads((Path(path).parent / "scan_truth.json").read_text())
    fr = next(f for f in truth["framelets"] if f["file"] == Path(path).name)
    T = np.array(fr["pixel_to_photo"])
    A = np.vstack([T, [0, 0, 1]])
    Ti = np.linalg.inv(A)[:2]
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    y, x = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    out = (edge_row - y) * px_mm
    a = film.edge_side * (film.format_edge_a_mm + out)
    b = b0_mm + (x - scan[0]) * px_mm
    u = Ti[0, 0] * a + Ti[0, 1] * b + Ti[0, 2]
    v = Ti[1, 0] * a + Ti[1, 1] * b + Ti[1, 2]
    view = remap_points(img, u, v)
    inside = (x >= scan[0]) & (x <= scan[1]) & (v >= 0) & (v <= img.shape[0] - 1)
    return np.where(inside, view, 255.0).astype(np.uint8), fr


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("framelet")
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--camera", default="lo-moderate-80mm")
    ap.add_argument("--b-start-mm", type=float, default=None)
    ap.add_argument("--out", default="side_by_side.png")
    a = ap.parse_args(argv)
    film = FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / f"{a.camera}.toml"))
    real = cv2.imread(str(REAL), cv2.IMREAD_GRAYSCALE)
    px_mm = film.scan_pixel_mm / film.magnification / a.scale
    truth = json.loads((Path(a.framelet).parent / "scan_truth.json").read_text())
    fr = next(f for f in truth["framelets"] if f["file"] == Path(a.framelet).name)
    b_scan = film.first_framelet_b_mm + fr["index"] * film.framelet_pitch_mm
    # the window starts where the framelet's scan line does, as the crop's (column 53)
    b0 = b_scan + (a.b_start_mm or 0.0)
    ours, _ = rendered_view(a.framelet, film, real.shape, px_mm, b0)
    gap = np.full((real.shape[0], 12), 128, np.uint8)
    pic = np.hstack([real, gap, ours])
    pic = cv2.resize(pic, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    bar = np.zeros((30, pic.shape[1]), np.uint8)
    cv2.putText(bar, "real: lo.crp.jpg (USGS 50 um scan, ISIS3)", (8, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, 255, 1,
                cv2.LINE_AA)
    cv2.putText(bar, f"rendered: {Path(a.framelet).parent.name}/{Path(a.framelet).name}, same pixel",
                (2 * real.shape[1] + 32, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, 255, 1, cv2.LINE_AA)
    cv2.imwrite(a.out, np.vstack([bar, pic]))
    print(f"wrote {a.out}: real | rendered, {px_mm * 1e3:.3f} µm a pixel at spacecraft scale")


if __name__ == "__main__":
    main()
