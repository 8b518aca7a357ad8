"""Files of a reduced photograph: transforms, marks with residuals, problems, the composite."""
from pathlib import Path

import cv2
import numpy as np

from pipeline.io import atomic_write, write_csv, write_json


def composite(red, film, mm_per_px=0.02):
    """Mosaic of the framelets in photo coordinates (a right, b up), missing framelets left black."""
    w = film.sweep_a_mm[1] - film.sweep_a_mm[0]
    b0 = film.first_framelet_b_mm
    b1 = b0 + (film.n_framelets - 1) * film.framelet_pitch_mm + film.scan_length_mm
    cols, rows = int(np.ceil(w / mm_per_px)), int(np.ceil((b1 - b0) / mm_per_px))
    out = np.zeros((rows, cols), np.uint8)
    # composite pixel (x, y) → photo (a, b): a = a0 + x·s, b = b1 − y·s
    C = np.array([[mm_per_px, 0.0, film.sweep_a_mm[0]], [0.0, -mm_per_px, b1]])
    for f in red.framelets:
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


def write_photo_reduction(red, film, out_dir):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "transforms.json", {
        "photo_dir": str(red.photo_dir), "edge_data_offset_mm": red.edge_offset_mm,
        "adjustment_rms_um": red.rms_um,
        "framelets": [{"file": f.file, "index": f.index, "direction": f.direction,
                       "pixel_to_photo": f.pixel_to_photo_affine().tolist(),
                       "magnification": float(f.magnification(film, red_scale(red, film))),
                       "n_marks": sum(1 for m in red.marks if m["file"] == f.file),
                       # scan level = gain · transmittance^gamma, from the framelet's gray scales
                       "tone": f.marks.tone.to_dict() if f.marks.tone is not None else None}
                      for f in red.framelets],
        "problems": red.problems})
    write_csv(out / "marks.csv", ["file", "kind", "number", "u_px", "v_px", "a_mm", "b_mm", "residual_a_um",
                                  "residual_b_um"],
              [(m["file"], m["kind"], m["number"], m["u_px"], m["v_px"], m["a_mm"], m["b_mm"],
                m["residual_a_um"], m["residual_b_um"]) for m in red.marks])
    write_csv(out / "problems.csv", ["file", "problem"], [(p["file"], p["problem"]) for p in red.problems])
    img, C = composite(red, film)
    ok, buf = cv2.imencode(".png", img)
    atomic_write(out / "composite.png", buf.tobytes())
    write_json(out / "composite.json", {"composite_px_to_photo_mm": C.tolist()})
    return out


def red_scale(red, film):
    rows, _ = red.framelets[0].shape
    return rows / film.framelet_shape_px(1.0)[0]
