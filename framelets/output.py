"""Files of a reduced photograph: transforms, marks with residuals, problems, the composite."""
from pathlib import Path

import cv2
import numpy as np

from pipeline.io.files import atomic_write, write_csv, write_json


def composite(red, film, mm_per_px=0.02, load=None):
    """Mosaic of the framelets in photo coordinates (a right, b up); missing, refused and unusable
    framelets are left black (masked): an unusable framelet's transform does not say where its
    pixels belong. ``load(framelet)`` gives a framelet's image (uint8) when the caller has it
    decoded already; by default it is read from its file."""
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
        img = (load(f) if load is not None else
               cv2.imdecode(np.fromfile(str(red.photo_dir / f.file), np.uint8), cv2.IMREAD_GRAYSCALE))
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
    """Write ``transforms.json``, ``marks.csv``, ``problems.csv``, ``composite.png`` (+ .json) and
    ``composite_marks.png`` (a small overview with the marks, :func:`marks_overview`).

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
    write_csv(out / "marks.csv", ["file", "kind", "number", "corner", "u_px", "v_px", "a_mm", "b_mm", "residual_a_um",
                                  "residual_b_um", "used"],
              [(m["file"], m["kind"], m["number"], m["corner"], m["u_px"], m["v_px"], m["a_mm"], m["b_mm"],
                m["residual_a_um"], m["residual_b_um"], used)
               for ms, used in ((red.marks, 1), (red.rejected_marks, 0)) for m in ms])
    write_csv(out / "problems.csv", ["file", "problem"], [(p["file"], p["problem"]) for p in red.problems])
    img, C = composite(red, film)
    ok, buf = cv2.imencode(".png", img)
    atomic_write(out / "composite.png", buf.tobytes())
    write_json(out / "composite.json", {"composite_px_to_photo_mm": C.tolist()})
    ok, buf = cv2.imencode(".png", marks_overview(red, film))
    atomic_write(out / "composite_marks.png", buf.tobytes())
    return out


def marks_overview(red, film, mm_per_px=0.08):
    """A small composite (0.08 mm per pixel: about 700 × 800) with the marks the film reduction
    found drawn where its adjustment put them: green the used, red the rejected ones (circles
    sawtooth corners, squares gray-scale references), unusable framelets' bands hatched in red, a key."""
    img, C = composite(red, film, mm_per_px)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    rows, cols = img.shape

    def px(a, b):
        return int(round((a - C[0, 2]) / C[0, 0])), int(round((b - C[1, 2]) / C[1, 1]))

    for f in red.framelets:
        if f.usable:
            continue
        bs = film.first_framelet_b_mm + f.index * film.framelet_pitch_mm
        y1, y0 = px(0, bs)[1], px(0, bs + film.scan_length_mm)[1]
        for x in range(-rows, cols, 12):
            cv2.line(out, (x, y1), (x + (y1 - y0), y0), (40, 40, 200), 1)
    for ms, colour in ((red.marks, (60, 200, 60)), (red.rejected_marks, (40, 40, 255))):
        for m in ms:
            x, y = px(m["a_mm"], m["b_mm"])
            if m["kind"] == "sawtooth":
                cv2.circle(out, (x, y), 4, colour, 1)
            else:
                cv2.rectangle(out, (x - 3, y - 3), (x + 3, y + 3), colour, 1)
    cv2.rectangle(out, (0, 0), (cols, 34), (0, 0, 0), -1)
    cv2.putText(out, "marks used (green) / rejected (red): o sawtooth corner, [] gray-scale reference",
                (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.putText(out, "red hatching: framelet unusable (see transforms.json)", (6, 28),
                cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def red_scale(red, film):
    rows, _ = red.framelets[0].shape
    return rows / film.framelet_shape_px(1.0)[0]
