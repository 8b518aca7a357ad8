"""Marks of one framelet scan: direction, gray scales (reference points, numbers, tone), sawteeth.

Works on the *canonical* image — columns running toward +a (a framelet swept toward −a is flipped
first) — and returns pixel positions in the file's own columns. Every geometric constant comes
from :class:`framelets.film.FilmFormat` (the camera file).

References
----------
Jones 1969, "Film reading procedures": the gray-scale reference point (upper-left corner of a gray
scale), gray-scale separation → magnification, the numbers carry readings from framelet to
framelet; the sawteeth, calibrated relative to the principal point.
"""
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError
from framelets.edges import fit_edge, sample
from framelets.film import DIGIT_SEGMENTS, _SEG

SEGMENT_DIGITS = {frozenset(v): k for k, v in DIGIT_SEGMENTS.items()}


@dataclass
class GrayScale:
    number: int            # −1 when not read
    number_ok: bool
    reference_px: np.ndarray   # (u, v) canonical pixels
    step_levels: np.ndarray    # scan levels of the six steps (0..1)
    background: float
    note: str = ""
    tentative: tuple = ()      # readings with one unclear segment, used only if the sequence confirms one
    cut_off: bool = False      # its numerals are not (wholly) on this framelet


@dataclass
class Tooth:
    number: int
    apex_px: np.ndarray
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
    return np.multiply(img, np.float32(1.0 / 255.0), dtype=np.float32)     # one pass, no temporary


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


def find_gray_scales(img, film, scale, u_of_a):
    """Locate the gray scales of a canonical framelet and their reference points to sub-pixel.

    ``u_of_a(a)`` is the first map of film a to canonical columns (from the format edges).
    """
    k = _px_per_mm(film, scale)
    e = film.ed
    s = film.edge_side
    a0, a1 = e["gray_a_mm"], e["gray_a_mm"] + e["step_size_mm"][0]
    u0, u1 = sorted((u_of_a(s * a0), u_of_a(s * a1)))
    band = img[:, int(u0 + 0.25 * (u1 - u0)):int(u1 - 0.25 * (u1 - u0))]
    prof = band.mean(1)
    bg = float(np.percentile(img[:, int(u_of_a(s * (film.format_edge_a_mm + 0.3)))], 20))
    img = _repair_scratches(img, film, u_of_a, bg)
    thr = bg + 0.5 * (np.percentile(prof, 95) - bg) * 0.25
    out = []
    block_px = len(e["gray_steps"]) * e["step_size_mm"][1] * k
    for r0, r1 in _runs(prof > thr):
        if not (0.6 * block_px < r1 - r0 < 1.3 * block_px):
            continue                       # a line pattern, or a block cut by the framelet edge
        if r0 < 3 or r1 > img.shape[0] - 3:
            continue
        hw = max(4.0, 0.03 * k)
        lead = fit_edge(img, (u0 + 0.15 * (u1 - u0), r0), (u1 - 0.15 * (u1 - u0), r0), half_width_px=hw)
        side = fit_edge(img, (u0, r0 + 0.1 * block_px), (u0, r1 - 0.1 * block_px), half_width_px=hw)
        if lead is None or side is None:
            continue
        ref = lead.intersect(side)
        steps = []
        for i in range(len(e["gray_steps"])):
            vv = ref[1] + (i + 0.5) * e["step_size_mm"][1] * k
            patch = img[max(int(vv) - 1, 0):int(vv) + 2, int(u0 + 0.3 * (u1 - u0)):int(u1 - 0.3 * (u1 - u0))]
            # a step beyond the scan's edge (the gray scale cut off) has no level: NaN, not a warning
            steps.append(float(patch.mean()) if patch.size else float("nan"))
        gs = GrayScale(-1, False, ref, np.array(steps), bg)
        read_number(img, film, scale, gs)
        out.append(gs)
    carry_cut_off(out, film, scale)
    return out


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


def _repair_scratches(img, film, u_of_a, bg):
    """Rows crossed by a scratch, repaired over the gray scales.

    Scratches run along the sweep — parallel to the gray scales' leading edges, which a bright line
    beside them would move by tenths of a pixel. A scratch shows as a bright row in the dark gap
    between the notches' apexes and the strip; such rows take the mean of their nearest clean
    neighbours, over the gray scales' columns only — in place: nothing else is read there.
    """
    s = film.edge_side
    apex_a = np.abs(film.sawteeth[:, 1]).max()
    g0, g1 = sorted((u_of_a(s * (apex_a + 0.05)), u_of_a(s * (film.ed["band_a_mm"][0] - 0.05))))
    if g1 - g0 < 2:
        return img
    gap = np.median(img[:, int(np.ceil(g0)):int(g1)], axis=1)
    bad = gap > bg + 0.15
    if not bad.any() or bad.mean() > 0.2:
        return img
    # over the gray scales' columns only: a row repaired through the numerals could erase a thin
    # stroke along it (their reading copes with scratches by itself)
    ga = film.ed["gray_a_mm"]
    c0, c1 = sorted((int(u_of_a(s * (ga - 0.05))), int(u_of_a(s * (ga + film.ed["step_size_mm"][0] + 0.05)))))
    c0, c1 = max(c0, 0), min(c1 + 1, img.shape[1])
    good = np.flatnonzero(~bad)
    for r in np.flatnonzero(bad):
        k = np.searchsorted(good, r)
        nb = [good[i] for i in (k - 1, k) if 0 <= i < good.size]
        img[r, c0:c1] = np.mean([img[q, c0:c1] for q in nb], axis=0)
    return img


def read_number(img, film, scale, gs):
    """Read the three-digit number before a gray scale from its seven segments.

    Each segment's mean level is compared with the halfway level between the strip's background and
    the gray scale's brightest step; a pattern that is no numeral leaves the number unread (−1),
    flagged, never guessed.
    """
    k = _px_per_mm(film, scale)
    e = film.ed
    s = film.edge_side
    h, w = e["digit_size_mm"]
    t = e["digit_stroke_mm"]
    thr = gs.background + 0.5 * (gs.step_levels[0] - gs.background)
    # the numerals' positions relative to the reference point (film mm), mapped with the local scale
    ref_a, ref_b = e["gray_a_mm"], e["gray_offset_b_mm"]
    v_first = gs.reference_px[1] - ref_b * k
    v_last = v_first + (3 * w + 2 * e["digit_gap_mm"]) * k
    if v_first < 2 or v_last > img.shape[0] - 3:
        gs.cut_off = True
        gs.note = "numerals cut off by the framelet's edge"
        return
    digits = []
    for i in range(3):
        b_left = -ref_b + i * (w + e["digit_gap_mm"])
        on = set()
        for seg, (sa0, sb0, sa1, sb1) in _SEG.items():
            ca = e["number_a_mm"] + (sa0 + sa1) / 2 * (h - t) + t / 2 - ref_a
            cb = b_left + (sb0 + sb1) / 2 * (w - t) + t / 2
            u = gs.reference_px[0] + s * ca * k
            v = gs.reference_px[1] + cb * k
            # five samples along the segment's length, on its centre line
            la = (sa1 - sa0) * (h - t) * k * 0.3
            lb = (sb1 - sb0) * (w - t) * k * 0.3
            f = np.linspace(-1, 1, 5)
            # three lines across the stroke (±30 % of its width), five samples along each: the median
            # along a line ignores a speck, the least of the lines ignores a scratch thinner than the stroke
            across = 0.3 * t * k
            horiz = abs(sa1 - sa0) < 1e-9           # segment runs along b: "across" is along a
            levels = []
            for o in (-across, 0.0, across):
                du, dv = (s * o, 0.0) if horiz else (0.0, o)
                levels.append(np.median(sample(img, u + s * f * la + du, v + f * lb + dv)))
            if min(levels) > thr:
                on.add(seg)
        digits.append(SEGMENT_DIGITS.get(frozenset(on)))
        if digits[-1] is None:
            # one segment unclear (a speck of dust, noise): the numerals one segment away
            near = [d for d, segs in DIGIT_SEGMENTS.items() if len(set(segs) ^ on) == 1]
            digits[-1] = ("?", near)
    if any(isinstance(d, tuple) for d in digits):
        k = [i for i, d in enumerate(digits) if isinstance(d, tuple)]
        gs.note = f"number unreadable (segments of digit {k[0] + 1} form no numeral)"
        if len(k) == 1:
            cands = []
            for c in digits[k[0]][1]:
                dd = [d if not isinstance(d, tuple) else c for d in digits]
                cands.append(dd[0] * 100 + dd[1] * 10 + dd[2])
            gs.tentative = tuple(cands)
        return
    gs.number = digits[0] * 100 + digits[1] * 10 + digits[2]
    gs.number_ok = True


def find_teeth(img, film, scale, approx_px_of_ab, b_axis_px=(0.0, 1.0), edge_width_px=0.0):
    """Sub-pixel apexes of the sawteeth inside a canonical framelet.

    ``approx_px_of_ab(a, b)`` gives approximate canonical pixels (from the gray scales and format
    edges); ``b_axis_px`` is the direction of +b in the image, and ``edge_width_px`` the width of
    an edge's ramp, both from the long format edges. Each
    notch's legs are first fitted freely, to check they are notch legs (45° to the format edge,
    straight); then each leg's offset is fitted with its course fixed at the notch's known shape
    carried by the framelet's rotation (legs of 0.7 mm beside textured terrain fix their offset to a
    few hundredths of a pixel but their angle only to a few mrad, which would move the apex by
    0.2 px), and the apex is where they meet.
    """
    k = _px_per_mm(film, scale)
    out = []
    rows, cols = img.shape
    e_b = np.asarray(b_axis_px, float) / np.linalg.norm(b_axis_px)
    e_a = np.array([e_b[1], -e_b[0]])          # canonical columns run toward +a
    for i in range(len(film.sawteeth)):
        n = int(film.sawteeth[i, 0])
        tri = film.tooth_polygon(i)
        P = np.array([approx_px_of_ab(*p) for p in tri])
        if P[:, 1].min() < 4 or P[:, 1].max() > rows - 5 or P[:, 0].min() < 4 or P[:, 0].max() > cols - 5:
            continue
        # wide enough for the first map's error in v (a few pixels); the legs' other ends are
        # 20 % of their length away, so the profiles never reach the opposite leg
        hw = max(4.0, 0.07 * k)
        ends = ((P[0], P[1]), (P[1], P[2]))
        legs = [fit_edge(img, q0, q1, half_width_px=hw, end_margin=0.2) for q0, q1 in ends]
        if None in legs:
            continue
        # a leg that locked onto something else (a crater's edge inside the notch) is not at 45°
        # to the format edge (1° allowed: true legs come within a few mrad), or scatters: such a tooth is not used
        expect = []
        for j0, j1 in ((0, 1), (1, 2)):
            d_ab = tri[j1] - tri[j0]
            d = d_ab[0] * e_a + d_ab[1] * e_b
            expect.append(d / np.linalg.norm(d))
        if any(abs(l.direction[0] * e_[1] - l.direction[1] * e_[0]) > np.sin(np.radians(1.0))
               for l, e_ in zip(legs, expect)):
            continue
        # a leg over a shadow inside the notch follows the shadow's ragged edge: it scatters, and
        # its ramp is not the blur's (the format edges' width)
        if max(l.rms_px for l in legs) > 0.6 or min(l.width_px for l in legs) < 0.5 * edge_width_px:
            continue
        # the same stretch of leg, on the free line, with the known course
        fixed = [fit_edge(img, l.point + ((q0 - l.point) @ e_) * e_, l.point + ((q1 - l.point) @ e_) * e_,
                          half_width_px=4.0, end_margin=0.2, direction=e_)
                 for l, e_, (q0, q1) in zip(legs, expect, ends)]
        if None in fixed:
            continue
        apex = fixed[0].intersect(fixed[1])
        if np.linalg.norm(apex - P[1]) > 0.1 * k:
            continue
        out.append(Tooth(n, apex, max(fixed[0].rms_px, fixed[1].rms_px)))
    return out
