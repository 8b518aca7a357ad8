"""Shared pieces of the real-film mark detectors (:mod:`framelets.realmarks`).

The film's dimensions as measured on a real Lunar Orbiter framelet (``lo.crp.jpg``, USGS ISIS3
``isis/src/base/apps/trim/assets/image/lo.crp.jpg`` at commit 7ca57fa9; the measurements are in
``bench/real_film/FINDINGS.md``, cited by section), the :class:`Mark` record, and the numerical helpers
every detector uses: sub-pixel crossings, robust line fits, the image's own noise as a function of
level, and the edge-aligned view of the canonical image (:class:`EdgeFrame`).

All lengths are at spacecraft-film scale (the USGS products' pixel divided by 7.2).
"""
from dataclasses import dataclass

import cv2
import numpy as np

# ------------------------------------------------------------------------------- the film's dimensions
#: the USGS ground-record pixel and the spacecraft-film pixel: 50 µm / 7.2 (FINDINGS §8, ALE
#: ``lunarOrbiterAddendum002.ti`` lines 2–4 and 24, PIXEL_PITCH .006944)
GROUND_TO_FILM = 7.2
NOMINAL_PIXEL_UM = 50.0 / GROUND_TO_FILM
#: the scan products USGS made (25 and 50 µm on the ground record; FINDINGS §1, readme_lo_strips.txt)
USGS_SCAN_UM = (50.0, 25.0)

#: format edge: 10–90 % rise 2.08 px = 14.4 µm (measured on lo.crp.jpg, FINDINGS §1)
EDGE_RISE_MM = 0.0144
#: dark strip just outside the format edge, rows 216–236 of lo.crp.jpg, i.e. ≥ 0.03–0.17 mm from the
#: edge (FINDINGS §6); the windows used for the dark and the scene level beside the edge (FINDINGS §1
#: used rows 226–236 and 247–257: 0.02–0.09 mm either side)
EDGE_DARK_WINDOW_MM = (0.02, 0.09)
EDGE_SCENE_WINDOW_MM = (0.035, 0.10)
#: the edge-data strip extends ≥ 1.69 mm outward from the format edge (FINDINGS §4b, "Real vs ours")
EDGE_DATA_MM = 1.75

#: gray wedge: steps along the film, pitch 29.46 px = 0.2046 mm; band 0.205 mm high (measured on
#: lo.crp.jpg, FINDINGS §2; its sides, 0.54 and 0.745 mm from the edge, are measured, not assumed)
WEDGE_STEP_MM = 0.2046
WEDGE_HEIGHT_MM = 0.205
#: step-length tolerance: the boundaries scatter < 0.8 px about the pitch, the two darkest by ~2 px
#: (FINDINGS §2); 12 % of 29.5 px is 3.5 px
WEDGE_STEP_TOL = 0.12

#: printed number: typeset digits 0.151–0.153 mm tall (along the film) × 0.114–0.127 mm wide (across),
#: stroke 19–26 µm, stacked across the film 0.25–0.28 mm centre to centre (measured on lo.crp.jpg,
#: FINDINGS §3; it lies 0.22–0.87 mm from the edge there, but is looked for over all the edge data)
GLYPH_HEIGHT_MM = 0.152
GLYPH_WIDTH_MM = 0.12
GLYPH_STROKE_MM = 0.0225
DIGIT_PITCH_MM = (0.25, 0.28)

#: sawtooth notch: height 0.124–0.131 mm, base 0.155 (half light) – 0.232 mm (outer light), one side
#: square to the edge (measured on lo.crp.jpg, FINDINGS §5)
TOOTH_HEIGHT_MM = 0.128
TOOTH_BASE_MM = (0.155, 0.232)

#: row of white rectangles: 0.239 mm long, 0.115 mm high, pitch 0.2825 mm (±4 %; measured on
#: lo.crp.jpg, FINDINGS §4a; its sides, 1.058 and 1.173 mm from the edge, are measured, not assumed)
RECT_LENGTH_MM = 0.239
RECT_HEIGHT_MM = 0.115
RECT_PITCH_MM = 0.2825
#: the pitch window of the search: ±15 %, four times the pitch's ±4 % (FINDINGS §4a: 39.2 → 42.1 px
#: along the crop)
RECT_PITCH_TOL = 0.15

#: dashed framelet-edge lines: 2.54 mm apart (the film advance), ~14 µm wide, dash period 0.122 mm with
#: duty ~0.49, within ~14 mrad of the format edge's normal (FINDINGS §4c, §1)
DASH_SPACING_MM = 2.54
DASH_WIDTH_MM = 0.014
DASH_PERIOD_MM = 0.122
DASH_MAX_TILT_RAD = 0.05


# ------------------------------------------------------------------------------------------ records
@dataclass
class Mark:
    """One mark found on the film.

    Attributes
    ----------
    kind : str
        ``format-edge``, ``wedge-step``, ``wedge-step-edge``, ``white-block``, ``digit``, ``number``,
        ``tooth-apex``, ``tooth-corner-square``, ``tooth-corner-slant``, ``rectangle``,
        ``dashed-line`` or ``diagonal-line``.
    number : int
        Its index along the film (1, 2, …), the digit or the number read (−1: not accepted).
    x_px, y_px : float
        Position in the input image's pixels (column, row; pixel centres at integers).
    sigma_px : float
        Its standard uncertainty (px), from the image's noise or the fit's scatter.
    detail : str
        ``key=value`` pairs separated by ``;`` (levels in DN, lengths in mm, angles in mrad).
    """

    kind: str
    number: int
    x_px: float
    y_px: float
    sigma_px: float
    detail: str = ""


def detail(**kw):
    """``key=value;…`` with floats to 4 significant digits (the :attr:`Mark.detail` text)."""
    def fmt(v):
        if isinstance(v, (float, np.floating)):
            return f"{float(v):.4g}"
        if isinstance(v, (list, tuple, np.ndarray)):
            return ",".join(fmt(x) for x in v)
        return str(v)
    return ";".join(f"{k}={fmt(v)}" for k, v in kw.items())


# ------------------------------------------------------------------------------------------ helpers
def crossings(profile, level):
    """Sub-pixel positions where ``profile`` crosses ``level``, each with its sign.

    Parameters
    ----------
    profile : array_like
        1-D samples at integer positions.
    level : float or array_like
        The level (scalar or one per sample).

    Returns
    -------
    pos_px : ndarray
        Positions (linear interpolation between samples).
    sign : ndarray
        +1 where the profile rises through the level, −1 where it falls.
    """
    d = np.asarray(profile, float) - level
    i = np.flatnonzero((d[:-1] < 0) & (d[1:] >= 0) | (d[:-1] >= 0) & (d[1:] < 0))
    t = d[i] / (d[i] - d[i + 1])
    return i + t, np.where(d[i + 1] > d[i], 1, -1)


def fit_line(x, y, k=3.0, iters=4):
    """Robust least-squares line ``y = a + b x``, iterated with ``k``-σ clipping.

    Returns
    -------
    a, b : float
        Intercept and slope.
    rms : float
        Scatter of the kept points about the line (same unit as ``y``).
    keep : ndarray of bool
        The points kept.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    keep = np.isfinite(x) & np.isfinite(y)
    a = b = np.nan
    rms = np.inf
    for _ in range(iters):
        if keep.sum() < 3:
            return np.nan, np.nan, np.inf, keep
        b, a = np.polyfit(x[keep], y[keep], 1)
        r = y - (a + b * x)
        rms = float(np.sqrt(np.mean(r[keep] ** 2)))
        new = np.isfinite(r) & (np.abs(r) <= k * max(rms, 1e-3))
        if (new == keep).all():
            break
        keep = new
    return float(a), float(b), rms, keep


class Noise:
    """The image's own noise as a function of level (DN), from a 3 × 3 high-pass.

    The high-pass ``x − mean₃ₓ₃(x)`` of white noise has σ·√(8/9); its robust σ (1.4826 × MAD) is
    taken in bins of the local mean level, so that the film's signal-dependent noise (σ 2 → 11 DN
    from black to white on lo.crp.jpg, FINDINGS §6) is followed and the edges of marks do not count.

    Parameters
    ----------
    img : ndarray
        The image (float).
    valid : ndarray of bool
        Pixels holding scan data.
    """

    def __init__(self, img, valid):
        m = cv2.blur(img.astype(np.float32), (3, 3))
        hp = (img - m)[valid]
        lev = m[valid]
        self.floor_dn = 0.3                  # 8-bit quantisation alone: 1/√12
        if hp.size < 50:
            self.levels = np.array([0.0, 255.0])
            self.sigmas = np.array([self.floor_dn, self.floor_dn])
            return
        edges = np.unique(np.percentile(lev, np.linspace(0, 100, 13)))
        idx = np.clip(np.searchsorted(edges, lev, side="right") - 1, 0, max(len(edges) - 2, 0))
        levels, sigmas = [], []
        for j in range(max(len(edges) - 1, 1)):
            h = hp[idx == j]
            if h.size < 30:
                continue
            levels.append(float(np.median(lev[idx == j])))
            sigmas.append(1.4826 * float(np.median(np.abs(h - np.median(h)))) / np.sqrt(8 / 9))
        self.levels = np.array(levels) if levels else np.array([0.0, 255.0])
        self.sigmas = np.maximum(np.array(sigmas) if sigmas else np.zeros(2), self.floor_dn)

    def at(self, level_dn):
        """σ (DN) of one pixel at ``level_dn``."""
        return np.interp(level_dn, self.levels, self.sigmas)


def nodata_mask(img):
    """Pixels that hold no scan: 5 × 5 neighbourhoods of one constant value (ISIS NULL/padding).

    Real film has grain noise everywhere (σ ≥ 2 DN even in black, FINDINGS §6); a trimmed or padded
    area (``lo.trm.jpg``'s 0, ``lo.crp.jpg``'s 255 beside the scan, FINDINGS §1) is exactly flat.
    """
    k = np.ones((5, 5), np.uint8)
    g = img.astype(np.float32)
    flat = (cv2.dilate(g, k) == cv2.erode(g, k)).astype(np.uint8)     # centres of constant windows
    return cv2.dilate(flat, k) > 0                                      # every pixel of such a window


class EdgeFrame:
    """The canonical image sheared so that the format edge is the row ``e0_px``.

    The canonical orientation has the edge data above the format (small rows) and the film running
    along the columns. The shear keeps every column (the sharp, video direction of the scan,
    FINDINGS §1) and moves it vertically by the edge's course, so that distances from the edge are
    ``e0_px − row`` (times cos tilt, which differs from 1 by < 1e-3 for the ≤ 50 mrad accepted).

    Parameters
    ----------
    canon : ndarray
        Canonical image (float).
    valid : ndarray of bool
        Its pixels holding scan data.
    a_px, b : float
        The format edge ``y = a_px + b x`` in canonical pixels.
    to_input : callable
        ``(x, y) → (x_in, y_in)``: canonical → input pixels.
    pixel_mm : float
        Pixel size at film scale (mm).
    """

    def __init__(self, canon, valid, a_px, b, to_input, pixel_mm):
        self.canon = canon
        self.a_px, self.b = a_px, b
        self.to_canon_input = to_input
        self.pixel_mm = pixel_mm
        h, w = canon.shape
        self.width = w
        xc = (w - 1) / 2
        self.e0_px = a_px + b * xc
        shift = (a_px + b * np.arange(w)) - self.e0_px
        mx = np.broadcast_to(np.arange(w, dtype=np.float32), (h, w))
        my = (np.arange(h, dtype=np.float32)[:, None] + shift[None, :]).astype(np.float32)
        self.img = cv2.remap(canon.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=np.nan)
        v = cv2.remap(valid.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=0)
        self.valid = (v > 0) & np.isfinite(self.img)
        self.img = np.where(self.valid, self.img, np.nan)
        self.shift = shift
        self.flipped = False
        self.canon_valid = valid
        self.canon_hp = canon - cv2.blur(canon.astype(np.float32), (3, 3))

    def canon_region(self, xa, xb, ra, rb):
        """The canonical image's own pixels (not interpolated) under frame columns xa..xb−1, rows ra..rb−1.

        Returns
        -------
        values, high_pass : ndarray
            The pixels and their 3 × 3 high-pass, NaN where there is no scan.
        """
        cols = np.arange(max(int(xa), 0), min(int(xb), self.width))
        xc = (self.width - 1) - cols if self.flipped else cols
        rows = np.round(np.arange(int(ra), int(rb))[:, None] + self.shift[xc][None, :]).astype(int)
        h = self.canon.shape[0]
        ok = (rows >= 0) & (rows < h)
        rr = np.clip(rows, 0, h - 1)
        cc = np.broadcast_to(xc[None, :], rr.shape)
        good = ok & self.canon_valid[rr, cc]
        return (np.where(good, self.canon[rr, cc], np.nan), np.where(good, self.canon_hp[rr, cc], np.nan))

    def flip(self):
        """Mirror the film direction (columns), when the film runs the other way."""
        self.img = self.img[:, ::-1].copy()
        self.valid = self.valid[:, ::-1].copy()
        self.flipped = not self.flipped

    def px(self, mm):
        """Millimetres → pixels."""
        return mm / self.pixel_mm

    def mm(self, px):
        """Pixels → millimetres."""
        return px * self.pixel_mm

    def row_at(self, dist_mm):
        """Row of this frame at ``dist_mm`` from the format edge (toward the edge data)."""
        return self.e0_px - dist_mm / self.pixel_mm

    def dist_mm(self, row):
        """Distance from the format edge (mm, positive toward the edge data) of a row."""
        return (self.e0_px - np.asarray(row, float)) * self.pixel_mm

    def to_input(self, x, r):
        """This frame's (column, row) → the input image's (x, y) pixels."""
        x = np.asarray(x, float)
        r = np.asarray(r, float)
        xc = (self.width - 1) - x if self.flipped else x
        yc = r + (self.a_px + self.b * xc) - self.e0_px
        return self.to_canon_input(xc, yc)

    def columns_valid(self, r0, r1):
        """Fraction of valid pixels in rows r0..r1 of each column."""
        r0, r1 = max(int(r0), 0), min(int(r1), self.img.shape[0])
        if r1 <= r0:
            return np.zeros(self.img.shape[1])
        return self.valid[r0:r1].mean(0)
