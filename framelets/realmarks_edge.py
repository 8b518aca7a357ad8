"""The format edge of real film, the film's orientation, and the dashed framelet-edge lines.

The format edge is the one long straight step from the dark edge-data strip to the scene. It is
looked for in each of the four quarter turns of the image (edge data above, below, left or right):
a Hough-like sum of the vertical gradient over sheared rows gives candidates, and each is fitted by
the 50 % crossing of every column between the dark level just outside and the scene level just
inside (FINDINGS §1), with 3σ clipping. The turn whose edge is supported by most columns is the
canonical orientation (edge data above). The dashed framelet-edge lines (FINDINGS §4c) are thin
bright lines across the edge, dashed at 0.122 mm; two of them 2.54 mm apart give the pixel size.
"""
from dataclasses import dataclass

import cv2
import numpy as np

from framelets.realmarks_base import (
    DASH_MAX_TILT_RAD, DASH_PERIOD_MM, DASH_SPACING_MM, DASH_WIDTH_MM, EDGE_DARK_WINDOW_MM, EDGE_RISE_MM,
    EDGE_SCENE_WINDOW_MM, NOMINAL_PIXEL_UM, Noise, crossings, fit_line, nodata_mask)

#: how far the scene is looked at inside the format to tell it from a mark's band (mm): the bands of
#: the edge data are ≤ 0.205 mm high (FINDINGS §2, §4a), the format is tens of mm
SCENE_DEPTH_MM = 0.35
#: tilts searched (rad): the film is turned 16.8 mrad on lo.crp.jpg (FINDINGS §1); ±50 mrad is 3×
MAX_TILT_RAD = 0.05
#: the edge's scatter about its line: 0.56 px measured, the binned residuals wander ±0.6 px with the
#: scene (FINDINGS §1); accepted up to 1.5 px (or 10 µm on finer scans)
MAX_EDGE_RMS_PX = 1.5
#: share of the scan's columns that must carry the edge (283 of 290 on lo.crp.jpg, FINDINGS §1;
#: the sawtooth, the dashes and dark scene take some)
MIN_EDGE_SHARE = 0.6


@dataclass
class FormatEdge:
    """The fitted format edge, in canonical pixels and in the input image's.

    Attributes
    ----------
    a_px, b : float
        ``y = a_px + b x`` in the canonical image (edge data above).
    tilt_mrad : float
        Angle of the edge to the canonical rows (mrad).
    rms_px : float
        Scatter of the column crossings about the line (px).
    n_columns : int
        Columns fitted.
    rise_px : float
        10–90 % width of the mean profile across the edge (px).
    dark_dn, scene_dn : float
        Median levels just outside and just inside the format (DN).
    p0_px, p1_px : tuple
        The fitted stretch's ends in the input image (x, y).
    """

    a_px: float
    b: float
    tilt_mrad: float
    rms_px: float
    n_columns: int
    rise_px: float
    dark_dn: float
    scene_dn: float
    p0_px: tuple = ()
    p1_px: tuple = ()


def canonical_transform(shape, k, flip):
    """The canonical view ``np.rot90(img, k)`` (mirrored along the columns if ``flip``) and its map.

    Returns
    -------
    view : callable
        ``img → canonical image``.
    to_input : callable
        ``(x, y) canonical → (x, y) input`` pixels (an exact affine map).
    """
    def view(a):
        c = np.rot90(a, k)
        return c[:, ::-1] if flip else c
    yy, xx = np.indices(shape)
    X, Y = view(xx), view(yy)
    t = np.array([X[0, 0], Y[0, 0]], float)
    ax = np.array([X[0, 1] - X[0, 0], Y[0, 1] - Y[0, 0]], float)
    ay = np.array([X[1, 0] - X[0, 0], Y[1, 0] - Y[0, 0]], float)

    def to_input(x, y):
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        return t[0] + ax[0] * x + ay[0] * y, t[1] + ax[1] * x + ay[1] * y
    return view, to_input


def _gather(img, rows, cols):
    """``img[rows, cols]`` with NaN outside the image (integer index arrays of one shape)."""
    h, w = img.shape
    ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    out = np.full(rows.shape, np.nan)
    out[ok] = img[rows[ok], cols[ok]]
    return out


def _candidates(img, valid, n=6):
    """(tilt, row at the centre column) of the strongest straight dark→bright steps."""
    h, w = img.shape
    s = cv2.GaussianBlur(np.where(valid, img, 0).astype(np.float32), (0, 0), 1.0)
    g = np.zeros_like(s)
    g[1:-1] = (s[2:] - s[:-2]) / 2
    ok = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    g[~ok] = 0
    nb = w // 4
    if nb < 4 or h < 16:
        return []
    gb = g[:, :nb * 4].reshape(h, nb, 4).mean(2)
    xb = np.arange(nb) * 4 + 1.5 - (w - 1) / 2
    tilts = np.arange(-MAX_TILT_RAD, MAX_TILT_RAD + 1e-9, 0.002)
    rows = np.arange(h)
    P = np.empty((tilts.size, h))
    cols = np.broadcast_to(np.arange(nb), (h, nb))
    for i, t in enumerate(tilts):
        off = np.round(t * xb).astype(int)
        P[i] = np.nan_to_num(_gather(gb, rows[:, None] + off[None, :], cols)).mean(1)
    out = []
    Pm = P.copy()
    for _ in range(n):
        i, j = np.unravel_index(np.argmax(Pm), Pm.shape)
        if Pm[i, j] <= 0:
            break
        out.append((float(tilts[i]), float(j)))
        Pm[:, max(j - 6, 0):j + 7] = -np.inf
    return out


def _fit(img, valid, noise, tilt, y_c, px_mm, skip=None):
    """Fit one candidate: per-column 50 % crossings, robust line, support and sharpness.

    ``skip`` (bool per column) leaves out columns known to carry other marks (sawtooth, dashes).
    """
    h, w = img.shape
    x = np.arange(w)
    xc = (w - 1) / 2
    f = np.where(valid, img, np.nan)
    st = np.stack([np.roll(f, 1, 1), f, np.roll(f, -1, 1)])
    cnt = np.isfinite(st).sum(0)
    c3 = np.where(cnt > 0, np.nansum(st, 0) / np.maximum(cnt, 1), np.nan)
    c3[:, 0] = c3[:, -1] = np.nan
    d0, d1 = [max(int(round(v / px_mm)), 1) for v in EDGE_DARK_WINDOW_MM]
    s0, s1 = [max(int(round(v / px_mm)), 2) for v in EDGE_SCENE_WINDOW_MM]
    deep = max(int(round(SCENE_DEPTH_MM / px_mm)), s1 + 2)
    res = None
    y_pred = y_c + tilt * (x - xc)
    def window(a, rows):
        """``a`` at rows ``yi + rows`` of every column: (w, len(rows))."""
        return _gather(a, yi[:, None] + rows[None, :], np.broadcast_to(x[:, None], (w, rows.size)))
    for _ in range(2):                                   # the second pass centred on the first line
        yi = np.round(y_pred).astype(int)
        dark_w = window(f, -np.arange(d0, d1 + 1))
        scene_w = window(f, np.arange(s0, s1 + 1))
        deep_w = window(f, np.arange(s0, deep + 1))
        have = np.isfinite(dark_w).all(1) & np.isfinite(scene_w).all(1)
        if have.sum() < 8:
            return None
        dark = np.where(have, np.nanmedian(np.where(have[:, None], dark_w, 0), 1), np.nan)
        scene = np.where(have, np.nanmedian(np.where(have[:, None], scene_w, 0), 1), np.nan)
        deep_m = np.nanmedian(np.where(np.isfinite(deep_w), deep_w, np.nan), 1)
        contrast = scene - dark
        mid = dark + 0.5 * contrast
        # a column carries the edge: a step well above the noise of the scene level (3-column means),
        # and the scene stays bright beyond the bands of the edge data
        good = have & (contrast > 5 * noise.at(np.nan_to_num(scene)) / np.sqrt(3)) & (deep_m > mid)
        if skip is not None:
            good &= ~skip
        half = d1 + 2
        seg = window(c3, np.arange(-half, half + 1))
        dd = seg - mid[:, None]
        up = (dd[:, :-1] < 0) & (dd[:, 1:] >= 0)
        dist = np.abs(np.arange(2 * half) + 0.5 - half)
        score = np.where(up, dist[None, :], np.inf)
        j = np.argmin(score, 1)
        found = np.isfinite(score[np.arange(w), j]) & good
        jj = np.clip(j, 0, 2 * half - 1)
        t = dd[np.arange(w), jj] / (dd[np.arange(w), jj] - dd[np.arange(w), jj + 1])
        y_cross = yi - half + jj + t
        if found.sum() < 8:
            return None
        a, b, rms, keep = fit_line(x[found], y_cross[found])
        if not np.isfinite(a):
            return None
        y_pred = a + b * x
        cols = x[found][keep]
        res = dict(a=a, b=b, rms=rms, cols=cols, n_cols=int(have.sum()), dark=float(np.median(dark[cols])),
                   scene=float(np.median(scene[cols])))
    # 10–90 % rise of the mean normalised profile across the fitted line
    dy = np.arange(-8, 8.01, 0.25) * max(1.0, NOMINAL_PIXEL_UM / 1000 / px_mm)      # ±0.056 mm
    cols = res["cols"]
    yy = res["a"] + res["b"] * cols[:, None] + dy[None, :]
    prof = cv2.remap(np.nan_to_num(f).astype(np.float32), np.broadcast_to(cols[:, None], yy.shape).astype(np.float32),
                     yy.astype(np.float32), cv2.INTER_LINEAR)
    lo = np.median(prof[:, :8], 1)
    hi = np.median(prof[:, -8:], 1)
    ok = hi - lo > 0
    mp = np.mean((prof[ok] - lo[ok, None]) / (hi[ok] - lo[ok])[:, None], 0) if ok.any() else np.zeros_like(dy)
    p10, _ = crossings(mp, 0.1)
    p90, _ = crossings(mp, 0.9)
    rise = (p90[-1] - p10[0]) * (dy[1] - dy[0]) if p10.size and p90.size and p90[-1] > p10[0] else np.inf
    res["rise_px"] = float(rise)
    return res


def find_format_edge(img, pixel_mm):
    """The format edge in whichever quarter turn of ``img`` shows it.

    Parameters
    ----------
    img : ndarray
        The input image (2-D, any numeric type).
    pixel_mm : float
        Pixel size at film scale (mm), for the windows beside the edge.

    Returns
    -------
    (k, FormatEdge, canon, valid, noise) or None
        The quarter turn ``k`` (``np.rot90(img, k)`` has the edge data above), the edge, the
        canonical image (float), its valid pixels and its :class:`~framelets.realmarks_base.Noise`;
        None when no turn shows an edge that is straight (rms ≤ 1.5 px), sharp (10–90 % rise ≤ 3 ×
        the film's 14.4 µm), across ≥ 60 % of the scan's columns, with scene beyond it.
    """
    img = np.asarray(img, float)
    nod = nodata_mask(img)
    best = None
    for k in range(4):
        view, _ = canonical_transform(img.shape, k, False)
        c = np.ascontiguousarray(view(img))
        v = ~np.ascontiguousarray(view(nod))
        if v.sum() < 1000:
            continue
        noise = Noise(c, v)
        for tilt, y_c in _candidates(c, v):
            r = _fit(c, v, noise, tilt, y_c, pixel_mm)
            if r is None:
                continue
            n = len(r["cols"])
            if (n >= MIN_EDGE_SHARE * r["n_cols"] and r["rms"] <= max(MAX_EDGE_RMS_PX, 0.010 / pixel_mm)
                    and abs(np.arctan(r["b"])) <= MAX_TILT_RAD and r["rise_px"] * pixel_mm <= 3 * EDGE_RISE_MM):
                if best is None or n > best[0]:
                    best = (n, k, r, c, v, noise)
    if best is None:
        return None
    n, k, r, c, v, noise = best
    return k, _edge_record(img.shape, k, r), c, v, noise


def refit_format_edge(canon, valid, noise, edge, pixel_mm, skip, shape, k):
    """The format edge fitted again without the columns ``skip`` (bool per canonical column).

    Returns
    -------
    FormatEdge
        The refitted edge, or ``edge`` itself when too few columns remain.
    """
    w = canon.shape[1]
    xc = (w - 1) / 2
    r = _fit(canon, valid, noise, float(np.arctan(edge.b)), edge.a_px + edge.b * xc, pixel_mm, skip=skip)
    if r is None or len(r["cols"]) < 0.5 * edge.n_columns:
        return edge
    return _edge_record(shape, k, r)


def _edge_record(shape, k, r):
    """A :class:`FormatEdge` from a fit of :func:`_fit` in the ``k``-turned view of an image of ``shape``."""
    n = len(r["cols"])
    _, to_input = canonical_transform(shape, k, False)
    x0, x1 = float(r["cols"].min()), float(r["cols"].max())
    p0 = tuple(float(q) for q in to_input(x0, r["a"] + r["b"] * x0))
    p1 = tuple(float(q) for q in to_input(x1, r["a"] + r["b"] * x1))
    return FormatEdge(a_px=r["a"], b=r["b"], tilt_mrad=float(np.arctan(r["b"]) * 1e3), rms_px=r["rms"], n_columns=n,
                      rise_px=r["rise_px"], dark_dn=r["dark"], scene_dn=r["scene"], p0_px=p0, p1_px=p1)


# -------------------------------------------------------------------------------- dashed lines
@dataclass
class DashedLine:
    """A dashed framelet-edge line, ``x = a_px + b y`` in canonical pixels (unflipped).

    Attributes
    ----------
    a_px, b : float
        The line in canonical pixels.
    rms_px : float
        Scatter of the dash centroids about it.
    n_rows : int
        Rows fitted.
    period_px : float
        Dash period along the line (autocorrelation).
    """

    a_px: float
    b: float
    rms_px: float
    n_rows: int
    period_px: float


def find_dashed_lines(canon, valid, pixel_mm):
    """The dashed framelet-edge lines of the canonical image.

    A line is a column band whose ridge response (the smaller of the pixel's excesses over its two
    neighbours ±(width + 1) px along the row) is high on about half of the rows (the dash duty is
    ~0.49, FINDINGS §4c) — the 75th percentile of the response down the column stands out from
    every other column's by 8 robust σ — and is periodic at the dash period (0.122 mm ± 25 %), its
    autocorrelation peaking there above 6/√rows (white noise gives 1/√rows). The dash centroids of
    the "on" rows (≥ a quarter of the rows) are fitted by a line, within 50 mrad of the columns.

    Returns
    -------
    list of DashedLine
        Sorted along the film.
    """
    h, w = canon.shape
    d = max(int(np.ceil(DASH_WIDTH_MM / pixel_mm)) + 1, 2)
    f = np.where(valid, canon, np.nan)
    rr = np.minimum(f - np.roll(f, d, 1), f - np.roll(f, -d, 1))       # brighter than both sides: a ridge, not a step
    rr[:, :d] = rr[:, -d:] = np.nan
    rows_ok = np.isfinite(rr)
    share = rows_ok.mean(0)
    q75 = np.full(w, np.nan)
    colsel = share > 0.5
    if colsel.sum() < 10:
        return []
    q75[colsel] = np.nanpercentile(rr[:, colsel], 75, axis=0)
    med = np.nanmedian(q75)
    mad = 1.4826 * np.nanmedian(np.abs(q75 - med))
    if not np.isfinite(mad) or mad <= 0:
        return []
    z = (q75 - med) / mad
    period0 = DASH_PERIOD_MM / pixel_mm
    lines = []
    taken = np.zeros(w, bool)
    for x in np.argsort(-np.nan_to_num(z, nan=-np.inf)):
        if not z[x] > 8:
            break
        if taken[max(x - 3 * d, 0):x + 3 * d + 1].any():
            continue
        taken[x] = True
        lo, hi = max(x - d, 0), min(x + d + 1, w)
        band = np.nan_to_num(rr[:, lo:hi], nan=0.0)
        prof = band.max(1)
        ok = rows_ok[:, x]
        p = prof[ok] - prof[ok].mean()
        n = p.size
        if n < 4 * period0:
            continue
        ac = np.correlate(p, p, "full")[n - 1:] / max(float(p @ p), 1e-9)
        l0, l1 = int(np.floor(0.75 * period0)), int(np.ceil(1.25 * period0))
        if l1 + 1 >= n:
            continue
        lag = l0 + int(np.argmax(ac[l0:l1 + 1]))
        if ac[lag] < 6 / np.sqrt(n) or not ac[lag - 1] < ac[lag] > ac[lag + 1]:     # a true peak in the range
            continue
        y0, y1, y2 = ac[lag - 1], ac[lag], ac[lag + 1]
        den = y0 - 2 * y1 + y2
        period = lag + (0.5 * (y0 - y2) / den if den < 0 else 0.0)
        # centroids of the "on" rows
        on = ok & (prof > 0.4 * np.percentile(prof[ok], 90))
        wts = np.clip(band[on], 0, None)
        cx = lo + (wts * np.arange(hi - lo)).sum(1) / np.maximum(wts.sum(1), 1e-9)
        ys = np.flatnonzero(on)
        a, b, rms, keep = fit_line(ys, cx)
        if not np.isfinite(a) or abs(np.arctan(b)) > DASH_MAX_TILT_RAD or keep.sum() < 0.25 * n:
            continue
        lines.append(DashedLine(a_px=a, b=b, rms_px=rms, n_rows=int(keep.sum()), period_px=float(period)))
    return sorted(lines, key=lambda L: L.a_px + L.b * h / 2)


def dash_spacing_px(lines, y_px):
    """Spacing of consecutive dashed lines along the row ``y_px`` (px); empty for < 2 lines."""
    xs = np.array([L.a_px + L.b * y_px for L in lines])
    return np.diff(xs)


def infer_pixel_mm(lines, y_px, trial_mm):
    """Pixel size (mm) from two dashed lines 2.54 mm apart, if it agrees with ``trial_mm`` to 3 %.

    The USGS products' pixels are within 0.1 % of 50 µm / 7.2 (affines 6.945–6.950 µm, dashes
    6.935 µm, FINDINGS §7, §4c); 3 % admits other scanners and refuses a wrong pair of lines.
    Of several pairs the one nearest ``trial_mm`` is taken.

    Returns
    -------
    float or None
    """
    xs = np.array([L.a_px + L.b * y_px for L in lines])
    best = None
    for i in range(xs.size):
        for j in range(i + 1, xs.size):
            p = DASH_SPACING_MM / abs(xs[j] - xs[i])
            if abs(p / trial_mm - 1) < 0.03 and (best is None or abs(p / trial_mm - 1) < abs(best / trial_mm - 1)):
                best = float(p)
    return best
