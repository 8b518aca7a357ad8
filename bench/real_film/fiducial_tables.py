"""The camera files' sawtooth tables against the USGS-measured fiducials of real frames.

    python bench/real_film/fiducial_tables.py [--json FILE]

For each label of ``tests/data/real/lo2isis/`` (3083M: the 80 mm medium camera, LO III; 3133H and
4164H: the 610 mm high camera, LO III and IV), read by :func:`framelets.scanfile.read_label`: every
fiducial the label measured beside the tooth of the same number in our camera file
(``samples/cameras/lo-moderate-80mm.toml`` or ``lo-high-610mm.toml``), both in our photo frame
(a across the film, b along it). The labels' calibrated coordinates run x along the film and y
across it, the even-numbered (edge-data) teeth at negative y: a = −y, b = x. Our table holds each
tooth's apex; the labels measure a corner of the tooth on the frame edge ("a" or "b" after the
number), so the two differ by up to half a tooth's base along b as well as by our invented layout.

Printed per label: the pitch along b of each side (a least-squares line through the label's
fiducials of that side, number → position k = ⌈n/2⌉), ours, and the differences (label − ours) in a
and b for every fiducial, with their mean and rms.
"""
import argparse
import json
from pathlib import Path

import numpy as np

from framelets.scanfile import read_label
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES

REPO = Path(__file__).resolve().parents[2]
LABELS = {"3083_med_isis2_cropped.lbl": "lo-moderate-80mm", "3133_h1_cropped.lbl": "lo-high-610mm",
          "4164H_Full_mirror_cropped.lbl": "lo-high-610mm"}


def compare(label_path, camera_name):
    lab = read_label(label_path)
    cam = load_camera(SAMPLES / "cameras" / f"{camera_name}.toml")
    table = {int(n): (a, b) for n, a, b in cam.raw["sawteeth"]["table"]}
    ours_pitch = float(cam.raw["sawteeth"]["pitch_mm"])
    rows = []
    for fid, x, y in zip(lab.fiducial_id, lab.fiducial_x_mm, lab.fiducial_y_mm):
        n = int("".join(ch for ch in fid if ch.isdigit()))
        a_l, b_l = -float(y), float(x)                          # the label's frame → ours
        a_o, b_o = table.get(n, (np.nan, np.nan))
        rows.append({"fiducial": fid, "number": n, "label_a_mm": a_l, "label_b_mm": b_l, "ours_a_mm": a_o,
                     "ours_b_mm": b_o, "da_mm": a_l - a_o, "db_mm": b_l - b_o})
    pitches = {}
    for side, odd in (("odd (−a)", 1), ("even (+a, edge data)", 0)):
        sel = [r for r in rows if r["number"] % 2 == odd]
        if len(sel) >= 2:
            k = np.array([(r["number"] + 1) // 2 for r in sel], float)
            b = np.array([r["label_b_mm"] for r in sel])
            A = np.stack([np.ones_like(k), k], 1)
            coef, *_ = np.linalg.lstsq(A, b, rcond=None)
            res = b - A @ coef
            pitches[side] = {"pitch_mm": float(coef[1]), "n": len(sel),
                             "rms_off_line_um": float(np.sqrt(np.mean(res ** 2)) * 1e3)}
    da = np.array([r["da_mm"] for r in rows])
    db = np.array([r["db_mm"] for r in rows])
    return {"label": label_path.name, "frame": lab.frame_number, "camera": camera_name, "ours_pitch_mm": ours_pitch,
            "label_pitch": pitches, "n": len(rows),
            "da_mean_mm": float(np.nanmean(da)), "da_rms_mm": float(np.sqrt(np.nanmean(da ** 2))),
            "db_mean_mm": float(np.nanmean(db)), "db_rms_mm": float(np.sqrt(np.nanmean(db ** 2))),
            "fiducials": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the comparison here")
    a = ap.parse_args(argv)
    out = [compare(REPO / "tests" / "data" / "real" / "lo2isis" / f, c) for f, c in LABELS.items()]
    for d in out:
        print(f"{d['label']} (frame {d['frame']}, against {d['camera']}): {d['n']} fiducials")
        for side, p in d["label_pitch"].items():
            print(f"  pitch along b, {side}: {p['pitch_mm']:.5f} mm over {p['n']} (rms off the line "
                  f"{p['rms_off_line_um']:.1f} µm); ours {d['ours_pitch_mm']:.5f} mm")
        print(f"  label − ours: a {d['da_mean_mm']:+.3f} mm (rms {d['da_rms_mm']:.3f}), b {d['db_mean_mm']:+.3f} mm "
              f"(rms {d['db_rms_mm']:.3f})")
        for r in d["fiducials"][:6]:
            print(f"    {r['fiducial']:>5s}: label ({r['label_a_mm']:+8.3f}, {r['label_b_mm']:+8.3f})  ours "
                  f"({r['ours_a_mm']:+8.3f}, {r['ours_b_mm']:+8.3f})  Δ ({r['da_mm']:+.3f}, {r['db_mm']:+.3f})")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
