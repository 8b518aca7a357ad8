"""The printed number of real film, read by typeset digit templates.

The edge data carry a number in typeset digits 0.15 mm tall, stacked across the film with the most
significant digit nearest the format, printed mirror-imaged: in the canonical orientation (edge data
above, film along the columns) a glyph reads correctly as ``crop[::-1, ::-1].T`` (FINDINGS §3).

The glyphs are found as bright compact components of the glyph's size (0.75–1.35 × 0.152 mm along
the film), at least two stacked across the film one digit pitch apart. Each is matched by
normalised correlation against templates of all ten digits rendered from fonts — never from the
film itself: Pillow's bundled FreeType font (Aileron Regular, ``ImageFont.load_default(size=…)``)
and OpenCV's Hershey simplex and duplex — at the glyph's measured height and stroke width and the
scan's blur. A digit is accepted when its best template beats every other digit's by the margin.
"""
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from framelets.realmarks_base import DIGIT_PITCH_MM, EDGE_DATA_MM, GLYPH_HEIGHT_MM, GLYPH_STROKE_MM, GLYPH_WIDTH_MM

#: the lowest acceptable correlation of the best template: a glyph of another font still correlates
#: ≥ 0.7 with the right digit at 0.15 mm (measured: 0.80–0.88 on lo.crp.jpg); noise and dust do not
MIN_SCORE = 0.6
#: the least margin of the best digit over the next: the rendering fonts' own differences move a
#: glyph's scores by a few hundredths (Aileron against Hershey on the same glyph of lo.crp.jpg: up to
#: 0.04), so a margin below 0.05 is not evidence; 5 σ of the margin from the image's noise is
#: required too
MIN_MARGIN = 0.05
#: Gaussian σ (px) applied to both glyph and templates before correlating: it makes the correlation
#: tolerant of the sub-stroke differences between the film's typeface and the rendering fonts (on
#: lo.crp.jpg it raises the right digits' scores from 0.80–0.93 to 0.86–0.97)
TOLERANCE_PX = 1.0
#: oversampling of the rendered templates before they are reduced to the glyph's pixels
_OVER = 8


@dataclass
class DigitRead:
    """One glyph read.

    Attributes
    ----------
    digit : int
        The best digit.
    score, second_score : float
        Normalised correlation of the best digit and of the best other digit.
    second_digit : int
    margin : float
        ``score − second_score``.
    needed_margin : float
        The margin required: the larger of ``MIN_MARGIN`` and 5 σ of the margin from the image's
        noise (:func:`_margin_sigma`).
    ok : bool
    centre_px : tuple
        Frame (column, row) of the glyph's centre.
    height_px, width_px : float
        Extent along the film (glyph height) and across it.
    font : str
        The font whose template scored best.
    """

    digit: int
    score: float
    second_digit: int
    second_score: float
    margin: float
    needed_margin: float
    ok: bool
    centre_px: tuple
    height_px: float
    width_px: float
    font: str


@dataclass
class NumberRead:
    """The printed number: its digits from the format outward, the value and whether it is accepted.

    Attributes
    ----------
    digits : list of DigitRead
    value : int
        The number as read (−1 when not accepted).
    text : str
        The digits as read, ``?`` for one not accepted.
    ok : bool
    mirrored_score, unmirrored_score : float
        Mean best score of the glyphs read mirror-imaged (as the film prints them) and the other
        way (as they would read if the film's direction along the columns were reversed).
    missing : list of str
        ``near`` / ``far``: the ends of the stack beyond which a digit seems not found; ``inside``:
        two glyphs two pitches apart.
    reason : str
        Why the number is not accepted (empty when it is).
    """

    digits: list = field(default_factory=list)
    value: int = -1
    text: str = ""
    ok: bool = False
    mirrored_score: float = np.nan
    unmirrored_score: float = np.nan
    missing: list = field(default_factory=list)
    reason: str = ""


# ------------------------------------------------------------------------------------------ templates
def _render_pillow(d, size):
    """Digit ``d`` in Pillow's bundled FreeType font (Aileron Regular) at ``size`` px."""
    from PIL import Image, ImageDraw, ImageFont
    font = ImageFont.load_default(size=size)
    im = Image.new("L", (size * 2, size * 2), 0)
    ImageDraw.Draw(im).text((size // 2, size // 4), str(d), font=font, fill=255)
    return np.array(im)


def _render_hershey(d, size, face):
    """Digit ``d`` in an OpenCV Hershey font, about ``size`` px tall."""
    scale = size / 22.0
    th = max(int(round(size / 12)), 1)
    im = np.zeros((size * 2, size * 2), np.uint8)
    cv2.putText(im, str(d), (size // 2, int(size * 1.5)), face, scale, 255, th, cv2.LINE_AA)
    return im


_FONTS = ("aileron", "hershey-simplex", "hershey-duplex")


@lru_cache(maxsize=None)
def _master(font, d):
    """A digit rendered large, binarised and cropped to its ink, with its stroke width (px)."""
    size = 240
    if font == "aileron":
        im = _render_pillow(d, size)
    else:
        face = cv2.FONT_HERSHEY_SIMPLEX if font == "hershey-simplex" else cv2.FONT_HERSHEY_DUPLEX
        im = _render_hershey(d, size, face)
    m = (im > 127).astype(np.uint8)
    ys, xs = np.nonzero(m)
    m = m[ys.min():ys.max() + 1, xs.min():xs.max() + 1]
    return m, _stroke_px(m)


def _stroke_px(mask):
    """Stroke width of a binary glyph (px): twice the mean distance to the background on its medial
    axis, less the one pixel by which pixel-centre distances overstate it."""
    from skimage.morphology import skeletonize
    m = np.pad(mask.astype(np.uint8), 2)
    dt = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    sk = skeletonize(m > 0)
    return float(max(2 * dt[sk].mean() - 1, 1.0)) if sk.any() else float(m.sum() ** 0.5 / 4)


@lru_cache(maxsize=4096)
def _template(font, d, height_px, stroke_px, blur_rows_px, blur_cols_px, width_px=None):
    """The digit at ``height_px`` with stroke ``stroke_px``, blurred as the scan (reading orientation).

    ``width_px`` stretches it across to that width (None: the font's own proportions).
    """
    m, s0 = _master(font, d)
    f = (height_px * _OVER) / m.shape[0]            # master px → oversampled target px
    want = stroke_px * _OVER / f                     # the stroke the master needs, in master px
    r = int(round((want - s0) / 2))
    if r > 0:
        m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    elif r < 0:
        m = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (-2 * r + 1, -2 * r + 1)))
    h = max(int(round(height_px)), 4)
    w = max(int(round(m.shape[1] * h / m.shape[0] if width_px is None else width_px)), 2)
    t = cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    t = np.pad(t, 2)
    if blur_rows_px > 0 or blur_cols_px > 0:
        t = cv2.GaussianBlur(t, (0, 0), sigmaX=max(blur_cols_px, 1e-3), sigmaY=max(blur_rows_px, 1e-3))
    return t


# ------------------------------------------------------------------------------------------ glyphs
def find_glyphs(frame, noise, skip_cols):
    """Bright compact components of a digit's size in the edge data (frame pixels).

    Pixels above the level halfway between the dark background and the bright marks (the 25th and
    99th percentiles of the edge data; at least 8 σ of the noise above the background), after a
    3 × 3 median against dust, joined across 1-px gaps; a component is a glyph when
    it is 0.75–1.35 glyph heights along the film and 0.25–1.3 glyph widths across, and its strokes
    (at half way between its surround and its 95th percentile) fill 15–75 % of its box.

    Returns
    -------
    list of dict
        ``x0, x1, y0, y1`` (extent, frame px), ``mask`` and ``crop`` (the frame's pixels around it,
        3 px margin), ``bg`` and ``stroke`` levels.
    """
    img, valid = frame.img, frame.valid
    r0 = max(int(frame.row_at(EDGE_DATA_MM)), 0)
    r1 = int(frame.row_at(0.1))
    if r1 - r0 < 10:
        return []
    sub = np.where(valid[r0:r1], img[r0:r1], np.nan)
    sub[:, skip_cols] = np.nan
    bg, top = (float(v) for v in np.nanpercentile(sub, [25, 99]))   # dark background, bright marks
    sig = float(noise.at(bg))
    med = cv2.medianBlur(np.nan_to_num(sub, nan=bg).clip(0, 255).astype(np.uint8), 3).astype(float)
    binary = (med > max(bg + 0.5 * (top - bg), bg + 8 * sig)) & np.isfinite(sub)
    merged = cv2.dilate(binary.astype(np.uint8), np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(merged, connectivity=8)
    Hn = frame.px(GLYPH_HEIGHT_MM)
    Wn = frame.px(GLYPH_WIDTH_MM)
    out = []
    for i in range(1, n):
        x, y, w, h, _ = stats[i]
        if not (0.75 * Hn <= w - 2 <= 1.35 * Hn and 0.25 * Wn <= h - 2 <= 1.3 * Wn):
            continue
        m = 3
        ya, yb, xa, xb = max(y - m, 0), min(y + h + m, sub.shape[0]), max(x - m, 0), min(x + w + m, sub.shape[1])
        crop = sub[ya:yb, xa:xb]
        if not np.isfinite(crop).all():
            continue
        own = (lab[ya:yb, xa:xb] == i)
        local_bg = float(np.median(crop[~own])) if (~own).any() else bg
        stroke = float(np.percentile(crop[own & binary[ya:yb, xa:xb]], 95))
        thr = 0.5 * (local_bg + stroke)
        mk = (cv2.medianBlur(crop.clip(0, 255).astype(np.uint8), 3) > thr) & own
        if mk.sum() < 0.05 * w * h:
            continue
        ys, xs = np.nonzero(mk)
        fill = mk.sum() / ((np.ptp(xs) + 1) * (np.ptp(ys) + 1))
        if not 0.15 <= fill <= 0.75:                  # strokes, not a filled block or a line
            continue
        out.append(dict(x0=xa + xs.min() + 0.0, x1=xa + xs.max() + 1.0, y0=r0 + ya + ys.min() + 0.0,
                        y1=r0 + ya + ys.max() + 1.0, crop=crop, origin=(xa, r0 + ya), mask=mk, bg=local_bg,
                        stroke=stroke))
    return out


def stacks(glyphs, frame):
    """Glyphs stacked across the film: similar columns and heights, one digit pitch apart.

    Consecutive glyphs are 0.8 × 0.25 – 1.25 × 0.28 mm apart (the pitch of FINDINGS §3), or twice
    that with a digit missing between them (kept, and flagged by :func:`read_number`).

    Returns
    -------
    list of list of dict
        Each stack's glyphs, far side first, with ``gap_before`` set on a glyph after a missing one.
    """
    if not glyphs:
        return []
    Hn = frame.px(GLYPH_HEIGHT_MM)
    p_lo, p_hi = 0.8 * frame.px(DIGIT_PITCH_MM[0]), 1.25 * frame.px(DIGIT_PITCH_MM[1])
    cx = np.array([(g["x0"] + g["x1"]) / 2 for g in glyphs])
    cy = np.array([(g["y0"] + g["y1"]) / 2 for g in glyphs])
    hh = np.array([g["x1"] - g["x0"] for g in glyphs])
    order = np.argsort(cy)
    groups = []
    used = set()
    for i in order:
        if i in used:
            continue
        grp, gaps = [i], [False]
        for j in order:
            if j in used or j in grp or cy[j] <= cy[grp[-1]]:
                continue
            dy = cy[j] - cy[grp[-1]]
            if abs(cx[j] - cx[grp[-1]]) > 0.25 * Hn or abs(hh[j] / hh[grp[-1]] - 1) > 0.25:
                continue
            if p_lo <= dy <= p_hi or 2 * p_lo <= dy <= 2 * p_hi:
                grp.append(j)
                gaps.append(dy > p_hi)
        if len(grp) >= 2:
            used.update(grp)
            groups.append([dict(glyphs[k], gap_before=gp) for k, gp in zip(grp, gaps)])
    return groups


# ------------------------------------------------------------------------------------------ reading
def _ncc(view, t):
    """Best normalised correlation of template ``t`` anywhere over ``view`` (padded if smaller)."""
    if t.shape[0] > view.shape[0] or t.shape[1] > view.shape[1]:
        pad = ((0, max(t.shape[0] - view.shape[0], 0) + 2), (0, max(t.shape[1] - view.shape[1], 0) + 2))
        view = np.pad(view, pad, mode="edge")
    return float(cv2.matchTemplate(view, t, cv2.TM_CCOEFF_NORMED).max())


def _scores(view, height_px, width_px, stroke_px, blur):
    """Best correlation of each digit with one glyph view (reading orientation), over the fonts and
    the two proportions (the font's own, the glyph's), with the template that gave it.

    The tolerance blur falls with the square of the glyph's height below 22 px (:data:`TOLERANCE_PX`
    at 22 px, the 50 µm product's; a quarter of it at the ¼-scale renders' 11 px): on a coarser scan
    the same blur would erase the strokes that tell an 8 from a 0."""
    tol = TOLERANCE_PX * min(1.0, float(height_px) / 22.0) ** 2
    v = cv2.GaussianBlur(view.astype(np.float32), (0, 0), tol)
    b = (round(float(np.hypot(blur[0], tol)), 2), round(float(np.hypot(blur[1], tol)), 2))
    best = np.full(10, -1.0)
    which = [None] * 10
    for font in _FONTS:
        for wid in (None, round(float(width_px), 1)):
            for d in range(10):
                t = _template(font, d, round(float(height_px), 1), round(float(stroke_px), 1), b[0], b[1], wid)
                s = _ncc(v, t)
                if s > best[d]:
                    best[d], which[d] = s, (font, t)
    return best, which


def read_glyph(view, height_px, width_px, stroke_px, blur, noise):
    """One glyph in reading orientation, read against every digit's templates.

    Returns ``(DigitRead, best score)``: the best digit, accepted (``ok``) when its score is at
    least :data:`MIN_SCORE` and beats the next digit's by the larger of :data:`MIN_MARGIN` and 5 σ of
    the margin from the image's ``noise`` (in the view's units); its position fields left at 0.
    """
    sm, wm = _scores(view, height_px, width_px, stroke_px, blur)
    order = np.argsort(-sm)
    d1, d2 = int(order[0]), int(order[1])
    need = max(MIN_MARGIN, 5 * _margin_sigma(view, noise, wm[d1][1], wm[d2][1]))
    margin = float(sm[d1] - sm[d2])
    return DigitRead(digit=d1, score=float(sm[d1]), second_digit=d2, second_score=float(sm[d2]), margin=margin,
                     needed_margin=float(need), ok=bool(sm[d1] >= MIN_SCORE and margin >= need),
                     centre_px=(0.0, 0.0), height_px=float(height_px), width_px=float(width_px),
                     font=wm[d1][0]), float(sm[d1])


def _margin_sigma(view, noise_dn, t1, t2):
    """σ of the margin between two templates' scores from the image's white noise.

    With unit-normalised, mean-free templates u₁, u₂ and glyph v of N pixels, white noise of σ
    moves r₁ − r₂ by σ ‖u₁ − u₂‖ / ‖v − mean(v)‖ = σ √(2 (1 − ρ₁₂)) / (std(v) √N), ρ₁₂ being
    the templates' own correlation.
    """
    v = view.astype(np.float32)
    big, small = (t1, t2) if t1.size >= t2.size else (t2, t1)
    rho = _ncc(np.pad(big, 2), small)
    return float(noise_dn * np.sqrt(max(2 * (1 - rho), 0.0)) / (max(float(np.std(v)), 1e-6) * np.sqrt(v.size)))


def _view(crop, mirrored):
    """Reading orientation of a glyph crop in the canonical frame (mirrored: as the film prints)."""
    return np.ascontiguousarray(crop[::-1, ::-1].T if mirrored else crop[::-1, :].T)


def _ink_beyond(frame, grp, occupied):
    """Ends of the stack with ink one digit pitch further on, in free edge data: a digit not found.

    A slot that overlaps other marks (``occupied``: the format, the wedge, the rectangles) by more
    than 10 %, or lies outside the scan, bounds the number; a free one holds a digit when over 5 %
    of it is as bright as the glyphs' strokes (above the level halfway between its background and
    the glyphs' 95th percentile).
    """
    cy = np.array([(g["y0"] + g["y1"]) / 2 for g in grp])
    cx = float(np.mean([(g["x0"] + g["x1"]) / 2 for g in grp]))
    hh = float(np.median([g["x1"] - g["x0"] for g in grp]))
    ww = float(np.median([g["y1"] - g["y0"] for g in grp]))
    pitch = float(np.mean(np.diff(np.sort(cy))))
    level = float(np.median([0.5 * (g["bg"] + g["stroke"]) for g in grp]))
    img = frame.img
    out = []
    for side, y in (("far", cy.min() - pitch), ("near", cy.max() + pitch)):
        ya, yb = int(round(y - ww / 2)), int(round(y + ww / 2)) + 1
        xa, xb = int(round(cx - hh / 2)), int(round(cx + hh / 2)) + 1
        if ya < 0 or xa < 0 or yb > img.shape[0] or xb > img.shape[1]:
            continue
        box = img[ya:yb, xa:xb]
        if not np.isfinite(box).all() or occupied is not None and occupied[ya:yb, xa:xb].mean() > 0.1:
            continue
        med = cv2.medianBlur(box.clip(0, 255).astype(np.uint8), 3)
        if (med > level).mean() > 0.05:
            out.append(side)
    return out


_MISSING = {"near": "ink one pitch beyond the format-side digit", "far": "ink one pitch beyond the outer digit",
            "inside": "a digit missing between two glyphs"}


def read_number(frame, noise, skip_cols, blur_px=(0.5, 0.9), occupied=None):
    """Read the printed number of an edge-aligned frame.

    Parameters
    ----------
    frame : EdgeFrame
    noise : Noise
    skip_cols : ndarray of bool
        Columns of the dashed lines.
    blur_px : tuple
        Gaussian σ (px) of the scan along the film and across it (from the edges' rise).
    occupied : ndarray of bool, optional
        Frame pixels of other marks, which bound the number (see :func:`_ink_beyond`).

    Returns
    -------
    NumberRead or None
        None when no stack of ≥ 2 glyphs is found. The number is not accepted (``ok`` False,
        ``value`` −1) when a digit's score or margin is too low, or when ink one pitch beyond
        the stack says a digit was not found.
    """
    groups = stacks(find_glyphs(frame, noise, skip_cols), frame)
    if not groups:
        return None
    Hn = frame.px(GLYPH_HEIGHT_MM)
    grp = max(groups, key=lambda gg: (len(gg), -abs(np.median([g["x1"] - g["x0"] for g in gg]) / Hn - 1)))
    h_px = float(np.median([g["x1"] - g["x0"] for g in grp]))
    reads, mean_m, mean_u, holes = [], [], [], []
    for g in sorted(grp, key=lambda g: -(g["y0"] + g["y1"])):     # the format side first
        holes.append(bool(g.get("gap_before")))
        stroke = _stroke_px(g["mask"]) if g["mask"].any() else frame.px(GLYPH_STROKE_MM)
        nz = float(noise.at(0.5 * (g["bg"] + g["stroke"])))
        blur = (round(float(blur_px[0]), 2), round(float(blur_px[1]), 2))   # reading rows = film, cols = across
        wid = g["y1"] - g["y0"]
        r, best = read_glyph(_view(g["crop"], True), h_px, wid, stroke, blur, nz)
        su, _ = _scores(_view(g["crop"], False), h_px, wid, stroke, blur)
        mean_m.append(best)
        mean_u.append(su.max())
        r.centre_px = ((g["x0"] + g["x1"]) / 2 - 0.5, (g["y0"] + g["y1"]) / 2 - 0.5)
        r.height_px, r.width_px = g["x1"] - g["x0"], g["y1"] - g["y0"]
        reads.append(r)
    # a glyph after a missing one (far-side order) puts the hole on its far side in reading order
    text = ""
    for k, r in enumerate(reads):
        text += str(r.digit) if r.ok else "?"
        if k + 1 < len(reads) and holes[k]:
            text += "?"
    ok = all(r.ok for r in reads) and not any(holes)
    missing = _ink_beyond(frame, grp, occupied) + (["inside"] if any(holes) else [])
    if missing:                                        # the format side is read first
        text = ("?" if "near" in missing else "") + text + ("?" if "far" in missing else "")
        ok = False
    why = [f"digit {k + 1} score {r.score:.3f} < {MIN_SCORE}" if r.score < MIN_SCORE else
           f"digit {k + 1} margin {r.margin:.3f} < {r.needed_margin:.3f}" for k, r in enumerate(reads) if not r.ok]
    why += [_MISSING[m] for m in missing]
    return NumberRead(digits=reads, value=int(text) if ok else -1, text=text, ok=ok,
                      mirrored_score=float(np.mean(mean_m)), unmirrored_score=float(np.mean(mean_u)),
                      missing=missing, reason="; ".join(why))
