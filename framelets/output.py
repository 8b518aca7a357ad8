"""Files of a reduced photograph: transforms, marks with residuals, problems, the composite."""
from pathlib import Path

import cv2
import numpy as np

from pipeline.io import atomic_write, write_csv, write_json


def composite(red, film, mm_per_px=0.02):
    """Mosaic of the framelets in photo coordinates (a right, b up); missing, refused and unusable
    framelets are left black (masked): an unusable framelet's transform does not say where its
    pixels belong."""
    w = film.sweep_a_mm[1] - film.sweep_a_mm[0]
    b0 = film.first_framelet_b_mm
    b1 = b0 + (film.n_framelets - 1) * film.framelet_pitch_mm + film.scan_length_mm
    cols, rows = int(np.ceil(w / mm_per_px)), int(np.ceil((b1 - b0) / mm_per_px))
    out = np.zeros((rows, cols), np.uint8)
    # composite pixel (x, y) → photo (a, b): a = a0 + x·s, b = b1 − y·s
    C = np.array([[mm_per_px, 0.0, film.sweep_a_mm[0]], [0.0, -mm_per_px, b1]])
    for f in red.framelets:
        if not f.usable:
            continue
        img = cv2.imdecode(np.fromfile(str(red.photo_dir / f.file), np.uint8), cv2.IMREAD_GRAYSCALE)
        A = f.pixel_to_photo_affine()
        # composite → framelet pixels: inverse(A) ∘ C
        Ai = np.linalg.inv(A[:, :2])
        M = np.hstack([Ai @ C[:, :2], (Ai @ (C[:, 2] - A[:, 2]))[:, None]])
        warped = cv2.warpAffine(img, M, (cols, rows), flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP,
                                borderValue=0)
        # each framelet owns its own scan line (the overlap goes to the later one)
        ys = np.arange(rows)
        b = b1 - ys * mm_per_px
        bs = film.first_framelet_b_mm + f.index * film.framelet_pitch_mm
        own = (b >= bs) & (b < bs + film.scan_length_mm)
        out[own] = warped[own]
    return out, C


def _entry(f, red, film):
    """One framelet of ``transforms.json``: every one says ``usable``, with a ``reason`` when not."""
    e = {"file": f.file, "index": f.index, "direction": f.direction,
         "pixel_to_photo": f.pixel_to_photo_affine().tolist(), "usable": bool(f.usable)}
    if not f.usable:
        e["reason"] = f.reason
    e.update({"magnification": float(f.magnification(film, red_scale(red, film))),
              "n_marks": int(f.n_marks), "n_ties": int(f.n_ties),        # kept by the adjustment
              "sigma_corner_um": float(f.sigma_corner_um),
              # scan level = gain · transmittance^gamma, from the framelet's gray scales
              "tone": f.marks.tone.to_dict() if f.marks.tone is not None else None})
    return e


def write_photo_reduction(red, film, out_dir):
    """Write ``transforms.json``, ``marks.csv``, ``problems.csv``, ``composite.png`` (+ .json).

    ``transforms.json`` has one entry per reduced framelet (one per place: ``index`` is unique),
    each with ``usable`` and, when false, ``reason``; files that were not reduced at all (out of
    range, refused as duplicates or foreign, unreadable) are under ``refused`` and in
    ``problems.csv``. ``marks.csv`` lists the marks the adjustment used (``used`` 1) and those it
    rejected as outliers (``used`` 0), each with its residual.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "transforms.json", {
        "photo_dir": str(red.photo_dir), "edge_data_offset_mm": red.edge_offset_mm,
        "adjustment_rms_um": red.rms_um,
        "framelets": [_entry(f, red, film) for f in red.framelets],
        "refused": list(red.refused),
        "problems": red.problems})
    write_csv(out / "marks.csv", ["file", "kind", "number", "u_px", "v_px", "a_mm", "b_mm", "residual_a_um",
                                  "residual_b_um", "used"],
              [(m["file"], m["kind"], m["number"], m["u_px"], m["v_px"], m["a_mm"], m["b_mm"],
                m["residual_a_um"], m["residual_b_um"], used)
               for ms, used in ((red.marks, 1), (red.rejected_marks, 0)) for m in ms])
    write_csv(out / "problems.csv", ["file", "problem"], [(p["file"], p["problem"]) for p in red.problems])
    img, C = composite(red, film)
    ok, buf = cv2.imencode(".png", img)
    atomic_write(out / "composite.png", buf.tobytes())
    write_json(out / "composite.json", {"composite_px_to_photo_mm": C.tolist()})
    return out


def red_scale(red, film):
    rows, _ = red.framelets[0].shape
    return rows / film.framelet_shape_px(1.0)[0]
