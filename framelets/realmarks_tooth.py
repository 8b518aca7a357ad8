"""The sawtooth notch of real film: lit scene reaching from the format edge into the dark strip.

On lo.crp.jpg (FINDINGS §5) one side of the notch is square to the frame edge and sharp, the other
slanted and soft, the light inside falling from ~105 DN beside the square side to the black. The
square side is fitted by the 50 % crossing of every row between the notch level beside it and the
dark beyond; the slanted side twice, at half of the row's light and at the outer limit of light
(background + 5 σ of a 3-pixel mean), as FINDINGS §5 measured it. Corners are where the sides meet
the format edge, the apex where the square side meets the half-light side. The USGS "a"/"b"
fiducials are the two frame-edge corners of a notch, 0.21–0.24 mm apart (FINDINGS §7): the square
corner and the outer-light corner.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from framelets.realmarks_base import TOOTH_BASE_MM, TOOTH_HEIGHT_MM, fit_line


@dataclass
class Tooth:
    """One notch, in the edge-aligned frame's pixels (column, row).

    Attributes
    ----------
    apex_px : tuple
        Where the square side meets the outer-light slanted side (the light's tip).
    square_corner_px, slant_corner_px, slant_half_corner_px : tuple
        Frame-edge corners: the square side's, the outer-light slanted side's, the half-light one's.
    height_mm, height_half_mm : float
        Apex to format edge; the same with the half-light side's apex.
    base_mm, base_half_mm : float
        Corner to corner along the edge (outer light; half light).
    square_side : int
        +1 when the square side is the one at larger column, −1 otherwise.
    square_angle_mrad, slant_angle_deg, slant_half_angle_deg : float
        The square side's angle to the edge's normal; the slanted side's to the edge (outer light,
        half light).
    sigma_px : float
        Uncertainty of the square corner along the edge.
    """

    apex_px: tuple
    square_corner_px: tuple
    slant_corner_px: tuple
    slant_half_corner_px: tuple
    height_mm: float
    height_half_mm: float
    base_mm: float
    base_half_mm: float
    square_side: int
    square_angle_mrad: float
    slant_angle_deg: float
    slant_half_angle_deg: float
    sigma_px: float


def find_teeth(frame, noise, skip_cols):
    """Notches on the format edge of an :class:`~framelets.realmarks_base.EdgeFrame`.

    Parameters
    ----------
    frame : EdgeFrame
        The edge-aligned image (format edge on row ``frame.e0_px``).
    noise : Noise
        The image's noise by level.
    skip_cols : ndarray of bool
        Columns of other marks crossing the dark strip (the dashed lines).

    The notch's light: the 3 × 3 mean of the dark strip (up to 1.6 tooth heights out; the bar groups
    begin 0.22 mm out, FINDINGS §4d) above its median by 5 σ/√3, σ the noise of a pixel there.

    Returns
    -------
    list of Tooth
        Notches whose lit area touches the edge, is 0.5–1.6 × the film's height (0.128 mm) high,
        whose base is 0.5–2 × the film's 0.155–0.232 mm, with one side within 15° of square and
        lit beside it to at least half the scene's level just inside the format (the notch is
        exposed with the scene: ~105 DN beside the square side over a 70–107 DN scene, FINDINGS §5).
    """
    img, valid = frame.img, frame.valid
    h, w = img.shape
    e0 = frame.e0_px
    H = frame.px(TOOTH_HEIGHT_MM)
    r_top = int(np.floor(e0 - 1.6 * H))        # the bar groups begin 0.22 mm out (FINDINGS §4d)
    r_bot = int(np.floor(e0 - max(2.0, frame.px(0.012))))          # clear of the edge's blur (2 px rise)
    if r_top < 0 or r_bot - r_top < 6:
        return []
    band = np.where(valid[r_top:r_bot + 1], img[r_top:r_bot + 1], np.nan)
    band[:, skip_cols] = np.nan
    bg = float(np.nanmedian(band))
    sig3 = float(noise.at(bg)) / np.sqrt(3)
    lev_any = bg + 5 * sig3
    sm = cv2.blur(np.nan_to_num(band, nan=bg).astype(np.float32), (3, 3))
    lit = (sm > lev_any) & np.isfinite(band)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(lit.astype(np.uint8), connectivity=8)
    out = []
    for i in range(1, n):
        x0, y0, bw, bh, area = stats[i]
        if y0 + bh < lit.shape[0] - 1:                # must reach the edge (the band's bottom rows)
            continue
        height = (e0 - (r_top + y0)) * frame.pixel_mm
        base = bw * frame.pixel_mm
        if not (0.5 * TOOTH_HEIGHT_MM <= height <= 1.6 * TOOTH_HEIGHT_MM
                and 0.5 * TOOTH_BASE_MM[0] <= base <= 2 * TOOTH_BASE_MM[1] and area >= 0.2 * bw * bh):
            continue
        t = _measure(img, lab == i, r_top, e0, bg, sig3, frame, noise)
        if t is not None:
            out.append(t)
    return sorted(out, key=lambda t: t.square_corner_px[0])


def _measure(img, comp, r_top, e0, bg, sig3, frame, noise):
    """Sides, corners and apex of one lit component ``comp`` (rows from ``r_top``), or None."""
    rows = np.flatnonzero(comp.any(1))
    xl = np.array([np.flatnonzero(comp[j]).min() for j in rows], float)
    xr = np.array([np.flatnonzero(comp[j]).max() for j in rows], float)
    R = rows + r_top
    if R.size < 5:
        return None
    _, sl, _, _ = fit_line(R, xl)
    _, sr, _, _ = fit_line(R, xr)
    side = 1 if abs(sr) < abs(sl) else -1            # the square side: the steeper one in the image
    if not abs(sr if side == 1 else sl) < np.tan(np.radians(15)):
        return None
    w = img.shape[1]
    # the square side: per row, the 50 % crossing between the notch beside it and the dark beyond
    q = max(2, int(round(frame.px(0.035))))
    pts, light = [], []
    for r, x_edge in zip(R, xr if side == 1 else xl):
        row = img[r]
        xi = int(round(x_edge))
        if side == 1:
            inside, beyond = row[max(xi - q, 0):xi], row[xi + 2:xi + 2 + q]
        else:
            inside, beyond = row[xi + 1:xi + 1 + q], row[max(xi - 1 - q, 0):max(xi - 1, 0)]
        if inside.size < 2 or beyond.size < 2 or xi < 4 or xi + 5 > w:
            continue
        hi, lo = np.nanmedian(inside), np.nanmedian(beyond)
        if not hi - lo > 5 * sig3:
            continue
        light.append(hi)
        d = row[xi - 4:xi + 5] - 0.5 * (hi + lo)
        k = (np.flatnonzero((d[:-1] >= 0) & (d[1:] < 0)) if side == 1
             else np.flatnonzero((d[:-1] < 0) & (d[1:] >= 0)))
        if k.size == 0:
            continue
        k = k[np.argmin(np.abs(k + 0.5 - 4))]
        pts.append((r, xi - 4 + k + d[k] / (d[k] - d[k + 1])))
    if len(pts) < 5:
        return None
    pts = np.array(pts)
    c_sq, s_sq, rms_sq, keep = fit_line(pts[:, 0], pts[:, 1])
    x_lo, x_hi = int(min(xl.min(), xr.min())), int(max(xl.max(), xr.max())) + 1
    below = img[int(np.ceil(e0 + frame.px(0.02))):int(np.ceil(e0 + frame.px(0.07))) + 1, x_lo:x_hi]
    scene = np.nanmedian(below) if np.isfinite(below).any() else np.nan
    if not np.median(light) - bg >= 0.5 * (scene - bg):
        return None
    # the slanted side at half light and at the outer limit of light
    reach = int(round(1.15 * frame.px(TOOTH_BASE_MM[1])))    # FINDINGS §5 took the row from x = 165, 38 px out
    sides = {}
    for name in ("half", "any"):
        p = []
        for r in R:
            row = cv2.blur(np.nan_to_num(img[r:r + 1], nan=bg).astype(np.float32), (3, 1))[0]
            xs = int(c_sq + s_sq * r)
            seg = row[max(xs - reach, 0):xs] if side == 1 else row[xs + 1:xs + 1 + reach]
            if seg.size < 4:
                continue
            raw = img[r, max(xs - reach, 0):xs] if side == 1 else img[r, xs + 1:xs + 1 + reach]
            lev = bg + 0.5 * (np.nanpercentile(raw, 90) - bg) if name == "half" else bg + 5 * sig3
            step = -side
            x = xs - 1 if side == 1 else xs + 2
            while 2 < x < w - 3 and not all(row[x + step * m] < lev for m in range(3)):
                x += step
            if not 2 < x < w - 3:
                continue
            nx = x - step                                 # the last lit sample toward the square side
            den = row[nx] - row[x]
            p.append((r, x + (lev - row[x]) / den * (nx - x) if den != 0 else float(x)))
        if len(p) < 4:
            return None
        p = np.array(p)
        c, s, _, _ = fit_line(p[:, 0], p[:, 1])
        sides[name] = (c, s)
    c_h, s_h = sides["half"]
    c_a, s_a = sides["any"]
    r_apex = (c_a - c_sq) / (s_sq - s_a) if s_sq != s_a else np.nan
    r_half = (c_h - c_sq) / (s_sq - s_h) if s_sq != s_h else np.nan
    x_apex = c_sq + s_sq * r_apex
    x_sq_e, x_h_e, x_a_e = c_sq + s_sq * e0, c_h + s_h * e0, c_a + s_a * e0
    height_px = e0 - r_apex
    if not (np.isfinite(height_px) and height_px > 0):
        return None
    sig = float(rms_sq / np.sqrt(keep.sum()))
    return Tooth(apex_px=(float(x_apex), float(r_apex)), square_corner_px=(float(x_sq_e), float(e0)),
                 slant_corner_px=(float(x_a_e), float(e0)), slant_half_corner_px=(float(x_h_e), float(e0)),
                 height_mm=float(height_px * frame.pixel_mm), height_half_mm=float((e0 - r_half) * frame.pixel_mm),
                 base_mm=float(abs(x_sq_e - x_a_e) * frame.pixel_mm),
                 base_half_mm=float(abs(x_sq_e - x_h_e) * frame.pixel_mm), square_side=side,
                 square_angle_mrad=float(np.arctan(s_sq) * 1e3),
                 slant_angle_deg=float(np.degrees(np.arctan2(height_px, abs(x_sq_e - x_a_e)))),
                 slant_half_angle_deg=float(np.degrees(np.arctan2(e0 - r_half, abs(x_sq_e - x_h_e)))), sigma_px=sig)
