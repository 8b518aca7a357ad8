"""Marks of one framelet scan: direction, gray scales (reference points, numbers, tone), sawteeth.

Works on the *canonical* image — columns running toward +a (a framelet swept toward −a is flipped
first) — and returns pixel positions in the file's own columns. Every geometric constant comes
from :class:`framelets.film.FilmFormat` (the camera file).

References
----------
Jones 1969, "Film reading procedures": the gray-scale reference point (there the upper-left corner
of a gray scale; here, on the real film's wedge, the outer corner of its brightest step's end),
gray-scale separation → magnification, the numbers carry readings from framelet to framelet; the
sawteeth, calibrated relative to the principal point (as the USGS measured them: two corners on the
frame edge).
"""
import itertools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError
from framelets.edges import fit_edge, sample


@dataclass
class GrayScale:
    number: int            # −1 when not read
    number_ok: bool
    reference_px: np.ndarray   # (u, v) canonical pixels
    step_levels: np.ndarray    # scan levels of the wedge's steps (0..1), darkest first
    background: float
    note: str = ""
    tentative: tuple = ()      # readings with one or two unclear digits, used only if the sequence confirms one
    cut_off: bool = False      # its numerals are not (wholly) on this framelet


@dataclass
class Tooth:
    number: int
    corners_px: np.ndarray     # (2, 2): corners "a" and "b" on the frame edge, canonical (u, v); NaN if not found
    rms_px: float


@dataclass
class FrameletMarks:
    path: str
    index: int
    direction: int
    shape: tuple
    gray_scales: list = field(default_factory=list)
    teeth: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    format_edges: tuple = ()
    strips: dict = field(default_factory=dict)   # "low"/"high": (first row, 8-bit rows, row means) of the canonical image
    tone: object = None                          # framelets.tone.Tone from the gray scales, or None

    def to_file_px(self, p):
        """Canonical pixel → the file's own pixel (undo the flip of a −a sweep)."""
        p = np.asarray(p, float).copy()
        if self.direction < 0:
            p[..., 0] = self.shape[1] - 1 - p[..., 0]
        return p


def load_scan(path, film, scale):
    """Read an 8-bit framelet scan and check it: decodable, the expected size, not blank."""
    try:
        data = np.fromfile(str(path), np.uint8) if path.exists() else None
    except OSError as e:          # a directory, no permission, an I/O error: named, never a bare exception
        raise InputError(path, f"cannot read the file ({e.strerror or e})") from e
    if data is None:
        raise InputError(path, "framelet file not found")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(path, "cannot decode the image (truncated or corrupt PNG/TIFF)")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise InputError(path, f"{img.dtype} image: expected an 8-bit scan")
    want = film.framelet_shape_px(scale)
    if img.shape != want:
        raise InputError(path, f"{img.shape[1]} × {img.shape[0]} pixels: expected {want[1]} × {want[0]} "
                         f"for a framelet at scale {scale:g} (25 µm per pixel at 35 mm scale ÷ scale)")
    spread = float(img[::4, ::4].std())
    if spread < 2.0:
        raise InputError(path, f"blank framelet (gray-level standard deviation {spread:.2f})")
    erase_readout_dashes(img, film, scale)
    return np.multiply(img, np.float32(1.0 / 255.0), dtype=np.float32)     # one pass, no temporary


def erase_readout_dashes(img, film, scale, blur_px=0.8):
    """The readout's two dashed lines (``FilmFormat.dash_rows_px``) erased from an 8-bit framelet
    scan, in place: their rows, widened by the scan's blur along the scan line (``blur_px`` σ at 25
    µm), are interpolated linearly between the clean rows either side.

    They stand in the raster, not on the film, 0.058 mm inside the scan line's ends — in the
    overlap with the neighbouring framelet, whose own lines lie elsewhere on the film — so a tie or
    a matching window across them would register the readout, not the ground (FINDINGS §4c).
    Returns the rows erased.
    """
    if not getattr(film, "dashes", None):
        return []
    px = film.scan_pixel_mm / film.magnification / scale
    f = scale if scale < 1 else 1.0
    reach = 0.5 * film.dashes["width_mm"] / px + 2.0 * blur_px * f + 0.5
    rows = img.shape[0]
    done = []
    for v in film.dash_rows_px(scale):
        r0, r1 = int(np.floor(v - reach)), int(np.ceil(v + reach))
        lo, hi = r0 - 1, r1 + 1
        if lo < 0 or hi >= rows:
            continue
        t = (np.arange(r0, r1 + 1) - lo) / (hi - lo)
        a, b = img[lo].astype(np.float32), img[hi].astype(np.float32)
        img[r0:r1 + 1] = np.round(a[None, :] * (1 - t[:, None]) + b[None, :] * t[:, None]).astype(img.dtype)
        done += list(range(r0, r1 + 1))
    return done


def image_size(path):
    """(rows, cols) of a scan from its header (PNG: the IHDR chunk, no decoding), else by decoding."""
    with open(path, "rb") as fh:
        head = fh.read(32)
    if not head:
        raise InputError(path, "empty file (0 bytes): expected a framelet scan (PNG or TIFF)")
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")
    try:
        img = cv2.imdecode(np.fromfile(str(path), np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    if img is None:
        raise InputError(path, "cannot decode the image (truncated or corrupt PNG/TIFF)")
    return img.shape[:2]


#: scan resolutions of the products (relative to 25 µm per pixel): the USGS 25 and 50 µm scans,
#: and the renderer's usual ones
PRODUCT_SCALES = (1.0, 0.5, 0.25, 2.0, 0.125)


def scan_scale(paths, film, stated=None):
    """The scan resolution (relative to 25 µm per pixel) read from the framelets' image size.

    The size of a framelet scan follows from the film format (scan length, sweep, margins,
    magnification) and the resolution, so the resolution is read, not typed: the most common size
    among ``paths`` gives it (a wrongly sized file among them is reported by :func:`load_scan`).
    A ``stated`` scale that contradicts it is an :class:`InputError` naming both.
    """
    from collections import Counter
    sizes = Counter()
    for p in paths:
        try:
            sizes[tuple(image_size(p))] += 1
        except (OSError, InputError):
            continue                       # unreadable files are reported when they are loaded
    if not sizes:
        return stated if stated is not None else 1.0
    (rows, cols), _ = sizes.most_common(1)[0]
    rows1, cols1 = film.framelet_shape_px(1.0)
    # the size is rounded to whole pixels from each of rows and columns: a product's scale (0.5:
    # 486 rows, 486/973 = 0.4995) is found from either, or from the products' usual scales
    candidates = [stated] if stated is not None else []
    for n, n1 in ((rows, rows1), (cols, cols1)):
        candidates += [round(n / n1, 4), round(n / n1, 3), round(n / n1, 2), n / n1]
    candidates += list(PRODUCT_SCALES)
    found = next((float(s) for s in candidates if s > 0 and film.framelet_shape_px(s) == (rows, cols)), None)
    if found is None:
        raise InputError(Path(paths[0]).parent, f"framelet scans of {cols} × {rows} pixels fit no resolution of "
                         f"this film format (at 25 µm per pixel a framelet is {film.framelet_shape_px(1.0)[1]} × "
                         f"{rows1}); wrong camera, or not framelet scans?")
    if stated is not None and film.framelet_shape_px(stated) != (rows, cols):
        raise InputError(Path(paths[0]).parent, f"--scale {stated:g} contradicts the scans: {cols} × {rows} pixels "
                         f"are scale {found:g} ({25 / found:g} µm per pixel); omit --scale to read it from the scans")
    return found


def _px_per_mm(film, scale):
    return film.magnification * scale / film.scan_pixel_mm


def _runs(mask):
    d = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _along(approx, a, b_lo, b_hi, step_px, k):
    """Points (N, 2) of the canonical image along the line of film a = ``a``, b from b_lo to b_hi, and their b."""
    b = np.arange(b_lo, b_hi, step_px / k)
    p0, p1 = approx(a, 0.0), approx(a, 1.0)
    return p0[None, :] + b[:, None] * (p1 - p0)[None, :], b


def find_gray_scales(img, film, scale, approx, blur_px=(0.5, 0.5), valid=None):
    """The gray wedges of a canonical framelet: reference points to sub-pixel, numbers, step levels.

    ``approx(a, b)`` is the first map of film mm to canonical pixels (format edges and the
    framelet's place); ``blur_px`` the Gaussian σ (rows, columns) the digit templates are blurred
    with (default 0.5 px: the ¼-scale renders'; a full-resolution scan is softer across the film).
    A wedge is found by its end — its brightest steps against the dark that follows, the strongest
    edge of the edge data — on the band's profile along b (a bright run of the steps above half the
    brightest, three on real film: steps 6–8); the end and the wedge's outer side are then fitted,
    their course fixed by the first map (the band is 15 px high at ¼ scale: its offset is well
    determined, its angle not), and their intersection is the reference point (:meth:`framelets.film.FilmFormat.reference_point`).
    Its number is read from the unit's typeset digits (:func:`read_number`).

    ``valid`` (bool, the image's shape) marks the scanned pixels of a piece of film whose scan ends
    inside the image (ISIS3's crops: flat 255 beside it); a bright run cut there keeps its end when
    two of its bright steps are scanned, its side fitted on them only. A framelet is scanned whole
    (None): a run reaching the image's end is cut off and left.
    """
    k = _px_per_mm(film, scale)
    e, s = film.ed, film.edge_side
    rows, cols = img.shape
    a_out = lambda o: s * float(film.out_abs_a(o))      # film a of a distance out of the frame edge
    o_lo, o_hi = e["wedge_out_mm"]
    hgt = o_hi - o_lo
    L, n = e["step_length_mm"], len(e["gray_steps"])
    # b over the framelet's rows, from the first map
    vb = lambda b: approx(a_out(o_lo), b)[1]
    b0 = -(vb(0.0)) / (vb(1.0) - vb(0.0))
    b_lo, b_hi = sorted((b0, b0 + (rows - 1) / (vb(1.0) - vb(0.0))))
    prof = None
    for f in np.linspace(0.25, 0.75, 5):                 # the inner half of the band, across it
        pts, bs = _along(approx, a_out(o_lo + f * hgt), b_lo, b_hi, 0.5, k)
        q = sample(img, pts[:, 0], pts[:, 1])
        prof = q if prof is None else prof + q
    prof /= 5
    inside = (pts[:, 1] >= 1) & (pts[:, 1] <= rows - 2)
    scanned = lambda q: np.ones(len(q), bool) if valid is None else valid[
        np.clip(np.round(q[:, 1]).astype(int), 0, rows - 1), np.clip(np.round(q[:, 0]).astype(int), 0, cols - 1)]
    inside &= scanned(pts)
    if inside.sum() < 10:
        return []
    noise = strip_noise(img, film, approx, b_lo, b_hi, scanned)
    dark = float(np.percentile(prof[inside], 5))
    bright = float(np.percentile(prof[inside], 98))
    if bright - dark < 0.1:
        return []
    on = (prof > dark + 0.5 * (bright - dark)) & inside
    T = np.asarray(e["gray_steps"])
    n_bright = int(np.sum(T > 0.5 * T.max()))             # the steps above half the brightest
    out = []
    for r0, r1 in _runs(on):
        run_mm = (bs[r1 - 1] - bs[r0])
        if r1 >= len(bs) or not inside[r1]:
            continue                       # its end off the scan
        # cut at its start by the end of the scanned area (not by the image's: see ``valid``)
        cut = valid is not None and r0 > 0 and not inside[r0 - 1] and 0 <= pts[r0 - 1, 1] <= rows - 1
        if cut:
            if not (n_bright - 1) * L <= run_mm < (n_bright + 0.7) * L:
                continue
        elif not ((n_bright - 0.7) * L < run_mm < (n_bright + 0.7) * L) or r0 == 0:
            continue                       # not the bright steps whole (a bar, a glyph, a scratch, cut off)
        b_end = 0.5 * (bs[r1 - 1] + bs[r1])
        ref = _wedge_corner(img, film, k, approx, b_end, b_from=bs[r0] if cut else None)
        if ref is None:
            continue
        # the steps' levels at their centres (b from the first map, relative to the end found)
        d_b = np.linalg.solve(np.stack([approx(1, 0) - approx(0, 0), approx(0, 1) - approx(0, 0)], 1),
                              ref - approx(a_out(o_hi), b_end))[1]
        b_end += d_b
        levels = []
        for i in range(n):
            bc = b_end - (n - i - 0.5) * L
            pts, _ = _along(approx, a_out(o_lo + 0.5 * hgt), bc - 0.3 * L, bc + 0.3 * L, 1.0, k)
            acc = []
            for f in (0.25, 0.5, 0.75):
                q = pts + (approx(a_out(o_lo + f * hgt), 0) - approx(a_out(o_lo + 0.5 * hgt), 0))
                ok = (q[:, 0] >= 0) & (q[:, 0] <= cols - 1) & (q[:, 1] >= 0) & (q[:, 1] <= rows - 1)
                if ok.all() and scanned(q).all():
                    acc.append(sample(img, q[:, 0], q[:, 1]))
            # across the band the mean, along it the median: a scratch runs along the sweep, across
            # the band, and lifts one or two of the step's positions along b (a step beyond the
            # scan's edge, the wedge cut off, has no level: NaN, not a warning)
            levels.append(float(np.median(np.mean(acc, axis=0))) if len(acc) == 3 else float("nan"))
        gs = GrayScale(-1, False, ref, np.array(levels), dark)
        read_number(img, film, scale, gs, approx, b_end, blur_px, noise)
        out.append(gs)
    carry_cut_off(out, film, scale)
    return out


def _wedge_corner(img, film, k, approx, b_end, b_from=None):
    """Reference point of the wedge ending near ``b_end``: its end ∩ its outer side, or None (the
    side fitted from ``b_from`` on when the wedge's scan starts there)."""
    e, s = film.ed, film.edge_side
    o_lo, o_hi = e["wedge_out_mm"]
    hgt, L = o_hi - o_lo, e["step_length_mm"]
    A = lambda o, b: approx(s * float(film.out_abs_a(o)), b)
    # the end: across the band's inner part (the next number's glyphs stand 0.065 mm beyond it,
    # beside the band's inner edge: profiles of ±0.045 mm, on the band's outer 70 %)
    hw_end = float(np.clip(0.045 * k, 2.5, 12.0))
    d_a = A(o_hi, b_end) - A(o_lo, b_end)
    end = fit_edge(img, A(o_lo + 0.3 * hgt, b_end), A(o_hi - 0.1 * hgt, b_end), half_width_px=hw_end,
                   end_margin=0.0, n_profiles=max(8, int(0.6 * hgt * k)), direction=d_a / np.linalg.norm(d_a),
                   refine_half_width_px=hw_end)
    if end is None or end.rms_px > 0.6:
        return None
    # the outer side, along the bright steps 6–8 (the dark beyond it reaches to the rectangles, 0.3 mm)
    d_b = A(o_hi, b_end + 1.0) - A(o_hi, b_end)
    hw_side = float(np.clip(0.06 * k, 2.5, 16.0))
    start = b_end - 2.8 * L if b_from is None else max(b_end - 2.8 * L, b_from + 0.1 * L)
    side = fit_edge(img, A(o_hi, start), A(o_hi, b_end - 0.15 * L), half_width_px=hw_side, end_margin=0.0,
                    n_profiles=max(8, int((b_end - 0.15 * L - start) * k)), direction=d_b / np.linalg.norm(d_b),
                    refine_half_width_px=hw_side)
    if side is None or side.rms_px > 0.6:
        return None
    return end.intersect(side)


def carry_cut_off(gray_scales, film, scale):
    """Gray scales of one framelet are consecutive units: a number whose numerals are off the
    framelet follows from a neighbour that was read (again once a tentative reading is confirmed)."""
    step = film.ed["unit_pitch_mm"] * _px_per_mm(film, scale)
    for gs in gray_scales:
        if gs.cut_off and not gs.number_ok:
            for other in gray_scales:
                if other.number_ok and not other.cut_off:
                    gs.number = (other.number + int(round((gs.reference_px[1] - other.reference_px[1]) / step))) % 1000
                    gs.number_ok = True
                    gs.note = f"numerals off the framelet: number carried from {other.number:03d} beside it"
                    break


def strip_noise(img, film, approx, b_lo, b_hi, scanned):
    """The scan's noise in the dark strip between the frame edge and the edge data (0.15–0.21 mm
    out: beyond the notches, before the bars and glyphs; 4–6 DN on lo.crp.jpg, FINDINGS §6), as
    the median absolute deviation — a scratch across it is no noise. ``scanned(points)`` masks
    points off the scan."""
    k = np.linalg.norm(approx(0.0, 1.0) - approx(0.0, 0.0))       # px per mm along b
    rows, cols = img.shape
    vals = []
    for out in (0.15, 0.18, 0.21):
        pts, _ = _along(approx, film.edge_side * float(film.out_abs_a(out)), b_lo, b_hi, 1.0, k)
        ok = (pts[:, 0] >= 0) & (pts[:, 0] <= cols - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= rows - 1)
        ok[ok] &= scanned(pts[ok])
        vals.append(sample(img, pts[ok, 0], pts[ok, 1]))
    v = np.concatenate(vals)
    if v.size < 20:
        return 0.004
    return max(1.4826 * float(np.median(np.abs(v - np.median(v)))), 0.004)


def read_number(img, film, scale, gs, approx, b_end, blur_px=(0.5, 0.5), noise=0.004):
    """Read the typeset number of a wedge's unit, digit by digit, against font-rendered templates.

    The unit's own number stands 1.995 mm before its wedge's end; when it is off the framelet the
    next unit's, 0.065 mm after it, less one. Each glyph's window (its box from the first map, the
    reference point fixing b) is turned to reading orientation — top toward +b, right side outward:
    the scan shows it mirror-imaged — and scored against templates of every digit
    (:func:`framelets.realmarks_digits.read_glyph`, fonts other than the one it is printed in). A
    digit below the score or margin leaves the number unread (−1), flagged, with its two best
    readings kept as tentative; never guessed.
    """
    from framelets.realmarks_digits import read_glyph
    k = _px_per_mm(film, scale)
    e, s = film.ed, film.edge_side
    rows, cols = img.shape
    h, w = e["digit_size_mm"]
    unit_b = b_end - (e["wedge_b_mm"] + len(e["gray_steps"]) * e["step_length_mm"])
    found = []                                           # (shift, reads) of each number on the framelet
    for start, shift in ((unit_b, 0), (unit_b + e["unit_pitch_mm"], 1)):
        foot = start + e["number_b_mm"][0]
        boxes = []
        for o in e["digit_out_mm"]:
            c = approx(s * float(film.out_abs_a(o)), foot + h / 2)
            hh, ww = 0.8 * h * k, 0.8 * w * k
            boxes.append((int(np.floor(c[1] - hh)), int(np.ceil(c[1] + hh)) + 1,
                          int(np.floor(c[0] - ww)), int(np.ceil(c[0] + ww)) + 1))
        if min(b[0] for b in boxes) < 0 or max(b[1] for b in boxes) > rows or min(b[2] for b in boxes) < 0 \
                or max(b[3] for b in boxes) > cols:
            continue                       # this number is (partly) off the framelet
        reads = []
        for r0, r1, c0, c1 in boxes:
            view = img[r0:r1, c0:c1][::-1, ::s] * 255.0   # top toward +b (rows run toward +b), right outward
            r, _ = read_glyph(np.ascontiguousarray(view, dtype=np.float32), h * k, w * k, e["digit_stroke_mm"] * k,
                              (blur_px[0], blur_px[1]), noise * 255.0)
            reads.append(r)
        found.append((shift, reads))
    if not found:
        gs.cut_off = True
        gs.note = "numerals cut off by the framelet's edge"
        return
    value = lambda digits, shift: (digits[0] * 100 + digits[1] * 10 + digits[2] - shift) % 1000
    whole = {value([r.digit for r in reads], shift) for shift, reads in found if all(r.ok for r in reads)}
    if len(whole) == 1:
        gs.number, gs.number_ok = whole.pop(), True
        if not any(sh == 0 and all(r.ok for r in rr) for sh, rr in found):
            gs.note = "number read from the next unit's, less one"
        return
    if len(whole) > 1:
        gs.note = f"the unit's number and the next one's disagree ({', '.join(f'{n:03d}' for n in sorted(whole))})"
        return
    # no number read whole: each unclear digit's two best readings, for the sequence to confirm one
    # — one or two unclear digits at most: with all three, the "reading" would be the position's
    shift, reads = found[0]
    bad = [i for i, r in enumerate(reads) if not r.ok]
    gs.note = (f"number unreadable (digit {bad[0] + 1}: best {reads[bad[0]].digit} score "
               f"{reads[bad[0]].score:.2f}, margin {reads[bad[0]].margin:.2f})")
    if len(bad) <= 2:
        options = [(r.digit,) if r.ok else (r.digit, r.second_digit) for r in reads]
        gs.tentative = tuple(sorted({value(d, shift) for d in itertools.product(*options)}))


def find_teeth(img, film, scale, approx_px_of_ab, format_edges, edge_width_px=0.0, valid=None):
    """Sub-pixel frame-edge corners of the sawteeth inside a canonical framelet, as the USGS measured them.

    ``approx_px_of_ab(a, b)`` gives approximate canonical pixels (the first map: format edges and the
    framelet's place); ``format_edges`` are the two long format edges fitted (left at −a, right at
    +a), ``edge_width_px`` the width of their ramp. A notch is lit scene reaching ``tooth_height_mm``
    out of the frame edge, one side square to it (``square_corner``), the other slanted back to the
    other corner (``bench/real_film/FINDINGS.md`` §5). It is first found along the edge — the lit
    run on a line half its height outside the edge, within ±0.25 mm of where the first map puts it —
    then each side's offset is fitted with its course fixed at the notch's known shape turned with
    the framelet (a side of 0.13–0.25 mm fixes its offset to hundredths of a pixel but its angle
    only to degrees), and the corners are where the sides meet the fitted format edge.

    Returns a list of :class:`Tooth`, one per notch whose square side is found: its corners "a" and
    "b" (canonical pixels; the slanted side's NaN when that side is not a clean edge) and the sides'
    scatter.
    """
    k = _px_per_mm(film, scale)
    out = []
    rows, cols = img.shape
    h = film.tooth_height_mm
    for i in range(len(film.sawteeth)):
        n, a_edge, b_a, b_b = film.sawteeth[i]
        poly = film.tooth_polygon(i)
        P = np.array([approx_px_of_ab(*p) for p in poly])
        if P[:, 1].min() < 0.3 * k + 4 or P[:, 1].max() > rows - 5 - 0.3 * k or P[:, 0].min() < 4 \
                or P[:, 0].max() > cols - 5:
            continue
        if valid is not None:              # the notch and its search along the edge wholly scanned
            v0, v1 = int(P[:, 1].min() - 0.3 * k), int(np.ceil(P[:, 1].max() + 0.3 * k))
            u0, u1 = int(P[:, 0].min()) - 2, int(np.ceil(P[:, 0].max())) + 2
            if not valid[max(v0, 0):v1 + 1, max(u0, 0):u1 + 1].all():
                continue
        side = int(np.sign(a_edge))
        edge = format_edges[0 if side < 0 else 1]
        shift = _notch_shift(img, film, k, approx_px_of_ab, a_edge, b_a, b_b)
        if shift is None:
            continue
        P = P + shift
        sq = 0 if film.square_corner == 2 else 2          # which vertex of the polygon is the square corner
        sl = 2 - sq
        lines = []
        for corner, lo, hi in ((sq, 0.15, 0.65), (sl, 0.15, 0.7)):
            course = P[1] - P[corner]
            L = np.linalg.norm(course)
            course = course / L
            # profiles reach into the notch no further than it is wide halfway up the side
            d1, d2 = P[1] - P[corner], P[sq] - P[corner]
            inner = np.linalg.norm(P[2] - P[0]) if corner == sq else abs(d1[0] * d2[1] - d1[1] * d2[0]) / L
            hw = float(np.clip(0.45 * inner, 2.0, 0.05 * k))
            line = fit_edge(img, P[corner] + lo * L * course, P[corner] + hi * L * course, half_width_px=hw,
                            end_margin=0.0, n_profiles=max(12, int(L)), direction=course,
                            refine_half_width_px=hw)
            if line is None or line.rms_px > 0.6:
                break
            lines.append(line)
        # the square side is the notch's sharp one; the slanted side of real film is soft (its light
        # falls off, FINDINGS §5: rms 1.0 px about a line on lo.crp.jpg), and without it the
        # notch still gives its square corner
        corners = {"a": np.full(2, np.nan), "b": np.full(2, np.nan)}
        for line, corner in zip(lines, (sq, sl)):
            c = edge.intersect(line)
            if np.linalg.norm(c - P[corner]) > max(2.0, 0.03 * k):     # not the notch the table says
                break
            corners["a" if corner == 0 else "b"] = c
        if not np.isfinite(corners["a" if sq == 0 else "b"]).all():
            continue
        out.append(Tooth(int(n), np.array([corners["a"], corners["b"]]), max(l.rms_px for l in lines)))
    return out


def _notch_shift(img, film, k, approx, a_edge, b_a, b_b, search_mm=0.25):
    """Pixel shift of a notch from where the first map puts it, along the frame edge, or None.

    The lit run on a line ``tooth_height_mm``/2 outside the edge, over ±``search_mm`` of its place:
    its square end (sharp, FINDINGS §5) against the predicted one. None when no single run of about
    the notch's width is there (the notch is dark: a shadow inside the format behind it).
    """
    out = np.sign(a_edge) * 0.5 * film.tooth_height_mm
    b = np.arange(b_a - search_mm, b_b + search_mm, 0.25 / k)
    pts = np.array([approx(a_edge + out, bb) for bb in b])
    prof = sample(img, pts[:, 0], pts[:, 1])
    dark = np.percentile(prof, 10)
    lit = np.percentile(prof, 90)
    if lit - dark < 0.05:
        return None
    on = prof > dark + 0.5 * (lit - dark)
    runs = _runs(on)
    half_width = 0.5 * (b_b - b_a)                    # the run's length halfway up the notch
    runs = [(r0, r1) for r0, r1 in runs if 0.5 * half_width < (r1 - r0) * 0.25 / k < 1.6 * half_width]
    if len(runs) != 1:
        return None
    r0, r1 = runs[0]
    b_sq_seen = b[r1 - 1] + 0.125 / k if film.square_corner == 3 else b[r0] - 0.125 / k
    b_sq = b_b if film.square_corner == 3 else b_a
    return approx(a_edge, b_sq_seen) - approx(a_edge, b_sq)
