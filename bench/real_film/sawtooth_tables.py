"""The camera files' sawtooth tables, fitted to the USGS-measured fiducials of real frames.

    python bench/real_film/sawtooth_tables.py [--camera lo-moderate-80mm|lo-high-610mm] [--check]

The USGS measured each notch at its two corners on the frame edge, "a" and "b" (PDS Lunar Orbiter
local data dictionary, ``LO:FIDUCIAL_ID``; FINDINGS §7–§8); the labels of ISIS3's test frames hold
their calibrated coordinates (``tests/data/real/fiducials.csv``). This fits, per camera, the
layout the labels show — one pitch along the film for both edges, one offset per edge, the "a"
corner's offset from the "b" corner — and writes the table of the camera file from it:

    x_b(n) = c_side + p · ⌈n/2⌉,    x_a(n) = x_b(n) + δ_ab,

in the labels' frame (x along the film, y across it, even notches at −y), turned to ours: a = −y,
b = x (a proper rotation: the edge-data, even side at +a).

What comes from where (Lunar Orbiter I's cameras were never calibrated in any source we have):

* the 80 mm camera: p, c_odd, c_even from frame 3083M (LO III medium camera, 6 "b" corners);
* the 610 mm camera: p, c_odd, c_even from frame 3133H (LO III high camera, 28 "b" and 2 "a");
* δ_ab for both from 3133H, the only frame measuring both corners of a notch;
* the frame edges across the film (a of the corners): the labels' half-width, centred on the
  principal point — **our choice**: 3083M has its edges at +27.327 / −27.711 mm, the principal
  point 0.19 mm off the centre, which is that camera's and not to be carried to LO I's.

``--check`` compares the camera file's table with the fit (exit 1 if any corner differs by more
than the table's rounding, 0.5 µm) and prints each label's fiducials against the table.
"""
import argparse
import csv
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
FIDUCIALS = REPO / "tests" / "data" / "real" / "fiducials.csv"
#: camera → (frame whose pitch and offsets it borrows, number of notches)
SOURCES = {"lo-moderate-80mm": ("3083", 84), "lo-high-610mm": ("3133", 286)}
#: the labelled frames of each camera (the medium and the high camera have different layouts)
FRAMES = {"lo-moderate-80mm": ("3083",), "lo-high-610mm": ("3133", "4164")}
#: the frame measuring both corners of its notches
AB_FRAME = "3133"


def read_fiducials(path=FIDUCIALS):
    """Rows of the labels' fiducials: frame, number, corner ('a'/'b'), x_mm, y_mm (labels' frame)."""
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            fid = r["fiducial_id"]
            out.append((r["frame"], int(fid[:-1]), fid[-1], float(r["x_mm"]), float(r["y_mm"])))
    return out


def fit_frame(rows, frame):
    """Least squares x = c_side + p·⌈n/2⌉ (+ δ_ab for an "a" corner) over one frame's fiducials.

    Returns a dict: pitch_mm, c_odd_mm, c_even_mm, delta_ab_mm (None when the frame measures only one
    corner), half_width_mm (mean |y|), rms_um, n.
    """
    R = [r for r in rows if r[0] == frame]
    n = np.array([r[1] for r in R])
    is_a = np.array([r[2] == "a" for r in R], float)
    x = np.array([r[3] for r in R])
    y = np.array([r[4] for r in R])
    odd = (n % 2 == 1).astype(float)
    cols = [(n + 1) // 2, odd, 1 - odd] + ([is_a] if is_a.any() else [])
    A = np.stack(cols, 1).astype(float)
    c, *_ = np.linalg.lstsq(A, x, rcond=None)
    res = x - A @ c
    return {"pitch_mm": float(c[0]), "c_odd_mm": float(c[1]), "c_even_mm": float(c[2]),
            "delta_ab_mm": float(c[3]) if is_a.any() else None, "half_width_mm": float(np.abs(y).mean()),
            "edges_y_mm": (float(y[odd == 1].mean()), float(y[odd == 0].mean())),
            "rms_um": float(np.sqrt(np.mean(res ** 2)) * 1e3), "n": len(R)}


def table_for(camera, rows=None):
    """The (n, 4) table [number, a_mm, b_a_mm, b_b_mm] of a camera, rounded to the µm."""
    rows = read_fiducials() if rows is None else rows
    frame, count = SOURCES[camera]
    f = fit_frame(rows, frame)
    d_ab = fit_frame(rows, AB_FRAME)["delta_ab_mm"]
    n = np.arange(1, count + 1)
    k = (n + 1) // 2
    odd = n % 2 == 1
    b_b = np.where(odd, f["c_odd_mm"], f["c_even_mm"]) + f["pitch_mm"] * k
    a = np.where(odd, -1.0, 1.0) * f["half_width_mm"]           # odd at +y in the labels: −a here
    return np.round(np.stack([n, a, b_b + d_ab, b_b], 1), 3)


def toml_rows(table):
    """The table as the camera file writes it: two notches (one position along b) a line."""
    lines = ["table = [  # [number, a_mm, b_a_mm, b_b_mm]: the frame edge's a, the b of corners \"a\" and \"b\""]
    for i in range(0, len(table), 2):
        pair = ", ".join(f"[{int(r[0])}, {r[1]:.3f}, {r[2]:.3f}, {r[3]:.3f}]" for r in table[i:i + 2])
        lines.append(f"  {pair},")
    lines.append("]")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--camera", choices=sorted(SOURCES), default="lo-moderate-80mm")
    ap.add_argument("--check", action="store_true", help="compare with the camera file instead of printing it")
    a = ap.parse_args(argv)
    rows = read_fiducials()
    if not a.check:
        print(toml_rows(table_for(a.camera, rows)))
        return 0
    import tomllib
    cam = tomllib.loads((REPO / "samples" / "cameras" / f"{a.camera}.toml").read_text())
    ours = np.array(cam["sawteeth"]["table"], float)
    fit = table_for(a.camera, rows)
    worst = float(np.abs(ours - fit).max()) if ours.shape == fit.shape else float("inf")
    print(f"{a.camera}: table against the fit to frame {SOURCES[a.camera][0]}: largest difference "
          f"{worst * 1e3:.1f} µm")
    by_n = {int(r[0]): r for r in ours}
    for frame in FRAMES[a.camera]:
        d = []
        for fr, n, corner, x, y in rows:
            if fr == frame and n in by_n:
                r = by_n[n]
                d.append((-y - r[1], x - (r[2] if corner == "a" else r[3])))
        if d:
            d = np.array(d) * 1e3
            f = fit_frame(rows, frame)
            print(f"  frame {frame}: {len(d)} fiducials, label − table: a {d[:, 0].mean():+.0f} (rms "
                  f"{np.sqrt((d[:, 0] ** 2).mean()):.0f}) µm, b {d[:, 1].mean():+.0f} (rms "
                  f"{np.sqrt((d[:, 1] ** 2).mean()):.0f}) µm; the frame's own pitch {f['pitch_mm']:.5f} mm, "
                  f"off its own line {f['rms_um']:.1f} µm")
    return 0 if worst <= 0.0005 + 1e-9 else 1


if __name__ == "__main__":
    sys.exit(main())
