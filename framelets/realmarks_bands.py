"""Bands of marks parallel to the format edge: the gray wedge (with the white block) and the row of
white rectangles.

Both are looked for at every distance from the format edge, in the edge-aligned frame
(:class:`~framelets.realmarks_base.EdgeFrame`), on the mean profile along the film of a band of
rows. The wedge (FINDINGS §2) is a run of plateaus one step (0.2046 mm) long whose levels change
monotonically: a chain of significant level changes, all of one sign, one step apart. The
rectangles (FINDINGS §4a) are bright runs 0.239 mm long at a 0.2825 mm pitch.
"""
from dataclasses import dataclass, field

import cv2
import numpy as np

from framelets.realmarks_base import (
    EDGE_DATA_MM, RECT_HEIGHT_MM, RECT_LENGTH_MM, RECT_PITCH_MM, RECT_PITCH_TOL, WEDGE_HEIGHT_MM, WEDGE_STEP_MM,
    WEDGE_STEP_TOL, crossings, fit_line)

#: a level change counts when it is this many standard errors of the window means beside it; a chain
#: of ≥ 3 such changes of one sign one step apart does not arise from noise (steps 1→2 of lo.crp.jpg
#: differ by 2.1 DN, about 6 standard errors, FINDINGS §2)
MIN_T = 5.0
#: fewest level changes in one chain: four steps
MIN_CHAIN = 3


def _band_profiles(img, valid, height_px):
    """Mean over ``height_px`` rows centred on every row, per column (NaN where < half valid)."""
    f = np.where(valid, img, 0.0).astype(np.float64)
    n = int(max(round(height_px), 1))
    k = np.ones((n, 1), np.float64)
    s = cv2.filter2D(f, -1, k, borderType=cv2.BORDER_CONSTANT)
    c = cv2.filter2D(valid.astype(np.float64), -1, k, borderType=cv2.BORDER_CONSTANT)
    return np.where(c >= 0.5 * n, s / np.maximum(c, 1), np.nan), c


def _window_stats(P, w, g):
    """Means and variances of ``w`` samples left (ending ``g`` before) and right (starting ``g`` after)."""
    ok = np.isfinite(P)
    f = np.where(ok, P, 0.0)
    cs = np.concatenate([np.zeros((P.shape[0], 1)), np.cumsum(f, 1)], 1)
    cs2 = np.concatenate([np.zeros((P.shape[0], 1)), np.cumsum(f * f, 1)], 1)
    cn = np.concatenate([np.zeros((P.shape[0], 1)), np.cumsum(ok, 1)], 1)
    W = P.shape[1]
    x = np.arange(W)

    def win(a, b):
        a = np.clip(a, 0, W)
        b = np.clip(b, 0, W)
        n = cn[:, b] - cn[:, a]
        s = cs[:, b] - cs[:, a]
        s2 = cs2[:, b] - cs2[:, a]
        m = s / np.maximum(n, 1)
        v = np.maximum(s2 / np.maximum(n, 1) - m * m, 0)
        full = n >= w
        return np.where(full, m, np.nan), np.where(full, v, np.nan)
    mL, vL = win(x - g - w + 1, x - g + 1)
    mR, vR = win(x + g, x + g + w)
    return mL, vL, mR, vR


def _chains(xs, sign, t, L, tol):
    """Longest chain of same-signed level changes one step ``L`` (± ``tol``) apart."""
    best = []
    for sg in (1, -1):
        sel = np.flatnonzero(sign == sg)
        if sel.size == 0:
            continue
        x = xs[sel]
        length = np.ones(sel.size, int)
        prev = -np.ones(sel.size, int)
        for i in range(sel.size):
            for j in range(i):
                if abs(x[i] - x[j] - L) <= tol * L and length[j] + 1 > length[i]:
                    length[i], prev[i] = length[j] + 1, j
        i = int(np.argmax(length))
        chain = []
        while i >= 0:
            chain.append(sel[i])
            i = prev[i]
        chain = chain[::-1]
        if len(chain) > len(best) or len(chain) == len(best) and t[chain].sum() > t[best].sum():
            best = chain
    return best


@dataclass
class WedgeStep:
    """One step of the gray wedge (frame pixels along the film; levels in DN)."""

    number: int
    x0_px: float
    x1_px: float
    level_dn: float
    std_dn: float
    noise_dn: float


@dataclass
class Wedge:
    """The gray wedge found in the edge-aligned frame.

    Attributes
    ----------
    direction : int
        +1 when the levels rise toward larger columns, −1 otherwise.
    row_px : float
        The band's middle row (frame).
    steps : list of WedgeStep
    edges_px : list of tuple
        ``(x, sigma, level before, level after)`` of each boundary between steps, including the
        start of the first step when it is marked.
    pitch_mm : float
        Least-squares step pitch over the boundaries.
    near_mm, far_mm : float
        The band's sides from the format edge (NaN when its edges cannot be fitted).
    white_block : dict or None
        ``x0_px, x1_px, levels_dn, cut`` of a white block in the band beside the steps.
    """

    direction: int
    row_px: float
    steps: list = field(default_factory=list)
    edges_px: list = field(default_factory=list)
    pitch_mm: float = np.nan
    near_mm: float = np.nan
    far_mm: float = np.nan
    white_block: dict = None


def find_wedge(frame, noise, skip_cols):
    """The gray wedge of an edge-aligned frame, or None.

    Every row of the edge data (0.1–1.75 mm from the edge) is the middle of a candidate band 0.75
    of the wedge band high; on its profile along the film a level change is the difference of the
    means of two windows (0.4 step long, 1 px either side of the position) over its standard error
    (the larger of the windows' own scatter and the image's noise), and a local maximum above 5.
    The wedge is the band with the longest chain (≥ 3) of same-signed changes one step apart
    (± 12 %); of the rows with the longest chain, the middle one. It is extended by the step
    before the chain when a change of either sign marks its start one step earlier, and by the
    step after the chain's last change. Its boundaries are then refined to the 50 % crossings
    between the plateaus either side, its sides fitted on its bright steps, and each step's level,
    scatter and noise (3 × 3 high-pass) taken on the scan's own pixels of the inner 60 % of the band.

    Parameters
    ----------
    frame : EdgeFrame
    noise : Noise
    skip_cols : ndarray of bool
        Columns crossed by the dashed lines (left out of the profiles).

    Returns
    -------
    Wedge or None
    """
    img = frame.img.copy()
    valid = frame.valid & ~skip_cols[None, :]
    L = frame.px(WEDGE_STEP_MM)
    hb = 0.75 * frame.px(WEDGE_HEIGHT_MM)
    P, _ = _band_profiles(img, valid, hb)
    r0 = max(int(frame.row_at(EDGE_DATA_MM)), 0)
    r1 = int(frame.row_at(0.1))
    if r1 - r0 < 5:
        return None
    P = P[r0:r1]
    w = max(int(round(0.4 * L)), 3)
    g = 1
    mL, vL, mR, vR = _window_stats(P, w, g)
    fL = noise.at(np.nan_to_num(mL)) ** 2 / (hb * w)
    fR = noise.at(np.nan_to_num(mR)) ** 2 / (hb * w)
    se = np.sqrt(np.maximum(vL / w, fL) + np.maximum(vR / w, fR))
    t = (mR - mL) / se
    t = np.where(np.isfinite(t), t, 0.0)
    found = {}
    rad = max(int(L / 3), 2)
    for i in range(P.shape[0]):
        a = np.abs(t[i])
        pk = np.flatnonzero((a > MIN_T) & (a >= np.maximum.reduce([np.roll(a, s) for s in range(-rad, rad + 1)])))
        if pk.size < MIN_CHAIN:
            continue
        chain = _chains(pk.astype(float), np.sign(t[i, pk]), a[pk], L, WEDGE_STEP_TOL)
        if len(chain) >= MIN_CHAIN:
            found[i] = (len(chain), pk[chain], pk, int(np.sign(t[i, pk[chain[0]]])))
    if not found:
        return None
    i = _middle_row(found)
    n, xs, allpk, sgn = found[i]
    row = r0 + i
    return _measure_wedge(frame, noise, img, valid, P[i], t[i], xs.astype(float), allpk, sgn, row, L, hb)


def _middle_row(found):
    """The middle row of the contiguous run of rows whose count (first item) is the largest."""
    top = max(v[0] for v in found.values())
    rows = sorted(i for i, v in found.items() if v[0] == top)
    runs, cur = [], [rows[0]]
    for r in rows[1:]:
        if r == cur[-1] + 1:
            cur.append(r)
        else:
            runs.append(cur)
            cur = [r]
    runs.append(cur)
    run = max(runs, key=len)
    return run[len(run) // 2]


def _measure_wedge(frame, noise, img, valid, prof, t, xs, allpk, sgn, row, L, hb):
    """Steps, boundaries, pitch, band sides and white block of the wedge whose chain is ``xs``."""
    W = prof.size
    tol = WEDGE_STEP_TOL * L
    # the start of the first step, marked by a change of either sign one step before the chain
    before = allpk[np.abs(xs[0] - allpk - L) <= tol]
    starts = list(xs)
    first_marked = before.size > 0
    if first_marked:
        starts.insert(0, float(before[np.argmax(np.abs(t[before]))]))
    ends = starts[1:] + [min(starts[-1] + L, float(W - 1))]
    inset = max(3, int(round(0.15 * L)))
    steps, edges = [], []
    r_a, r_b = int(round(row - hb / 2)), int(round(row + hb / 2)) + 1
    for k, (x0, x1) in enumerate(zip(starts, ends)):
        a, b = int(np.ceil(x0 + inset)), int(np.floor(x1 - inset)) + 1
        if b - a < 2:
            continue
        reg, hpr = frame.canon_region(a, b, r_a, r_b)          # the scan's own pixels, for level and noise
        if np.isfinite(reg).sum() < 10:
            continue
        steps.append(WedgeStep(number=len(steps) + 1, x0_px=x0, x1_px=x1, level_dn=float(np.nanmean(reg)),
                               std_dn=float(np.nanstd(reg)), noise_dn=float(np.nanstd(hpr) / np.sqrt(8 / 9))))
    if len(steps) < MIN_CHAIN + 1:
        return None
    # each boundary refined: the 50 % crossing between the plateaus just either side of it (medians
    # of a quarter step, 3 px clear of it: a step's level may ramp along it, FINDINGS §2)
    q, gap = max(int(round(0.25 * L)), 3), 3
    for k in range(len(steps)):
        xb = steps[k].x0_px
        i0 = int(round(xb))
        lo_lev = float(np.nanmedian(prof[max(i0 - gap - q, 0):max(i0 - gap, 1)]))
        hi_lev = float(np.nanmedian(prof[i0 + gap + 1:i0 + gap + 1 + q]))
        mid = 0.5 * (lo_lev + hi_lev)
        seg0 = max(int(xb - L / 4), 0)
        seg = prof[seg0:int(xb + L / 4) + 1]
        pos, sg = crossings(seg, mid)
        if pos.size:
            j = int(np.argmin(np.abs(pos + seg0 - xb)))
            xr = float(pos[j] + seg0)
            i1 = int(np.floor(xr))
            slope = abs(prof[min(i1 + 1, W - 1)] - prof[i1]) if np.isfinite(prof[i1]) else np.nan
        else:
            xr, slope = xb, np.nan
        s_prof = noise.at(mid) / np.sqrt(hb)
        sig = float(np.clip(s_prof / slope, 0.05, L / 4)) if np.isfinite(slope) and slope > 0 else L / 4
        if k > 0:
            steps[k - 1].x1_px = xr
        steps[k].x0_px = xr
        if k > 0 or first_marked:
            edges.append((xr, sig, lo_lev, k))
    ex = np.array([e[0] for e in edges])
    pitch = np.polyfit(np.arange(ex.size), ex, 1)[0] if ex.size >= 2 else np.nan
    wedge = Wedge(direction=sgn, row_px=float(row), steps=steps, edges_px=edges, pitch_mm=frame.mm(abs(pitch)))
    _band_sides(frame, wedge, img, valid, noise)
    if np.isfinite(wedge.near_mm) and np.isfinite(wedge.far_mm):
        # levels within the refined bounds, on the inner 60 % of the band (its sides are soft, 2–3 px)
        mid, half = frame.row_at(0.5 * (wedge.near_mm + wedge.far_mm)), 0.3 * frame.px(wedge.far_mm - wedge.near_mm)
        r_a, r_b = int(round(mid - half)), int(round(mid + half)) + 1
        wedge.row_px = float(mid)
    for st in steps:
        a, b = int(np.ceil(st.x0_px + inset)), int(np.floor(st.x1_px - inset)) + 1
        reg, hpr = frame.canon_region(a, b, r_a, r_b)
        if np.isfinite(reg).sum() >= 10:
            st.level_dn, st.std_dn = float(np.nanmean(reg)), float(np.nanstd(reg))
            st.noise_dn = float(np.nanstd(hpr) / np.sqrt(8 / 9))
    wedge.edges_px = [(x, s_, lo if k == 0 else steps[k - 1].level_dn, steps[k].level_dn) for x, s_, lo, k in edges]
    wedge.white_block = _white_block(frame, wedge, prof, t, L, valid, row, hb)
    return wedge


def _band_sides(frame, wedge, img, valid, noise):
    """Near and far sides of the wedge band from the format edge, fitted on its bright steps."""
    lv = np.array([s.level_dn for s in wedge.steps])
    H = frame.px(WEDGE_HEIGHT_MM)
    r = wedge.row_px
    tops, bots = [], []
    for s in wedge.steps:
        if s.level_dn < lv.min() + 0.5 * (lv.max() - lv.min()):
            continue
        for x in range(int(np.ceil(s.x0_px + 3)), int(s.x1_px - 2)):
            col = img[:, x]
            if not valid[int(r - H), x] or not valid[int(min(r + H, img.shape[0] - 1)), x]:
                continue
            inside = np.nanmedian(col[int(r - H / 4):int(r + H / 4) + 1])
            above = np.nanmedian(col[int(r - 1.1 * H):int(r - 0.7 * H)])
            below = np.nanmedian(col[int(r + 0.7 * H):int(r + 1.1 * H)])
            if not inside - max(above, below) > 10 * noise.at(inside):
                continue
            pa, _ = crossings(col[int(r - H):int(r) + 1], 0.5 * (inside + above))
            pb, _ = crossings(col[int(r):int(r + H) + 1], 0.5 * (inside + below))
            if pa.size and pb.size:
                tops.append((x, int(r - H) + pa[-1]))
                bots.append((x, int(r) + pb[0]))
    if len(tops) >= 5:
        tops, bots = np.array(tops), np.array(bots)
        at, bt, _, _ = fit_line(tops[:, 0], tops[:, 1])
        ab, bb, _, _ = fit_line(bots[:, 0], bots[:, 1])
        xm = np.mean(tops[:, 0])
        wedge.far_mm = float(frame.dist_mm(at + bt * xm))
        wedge.near_mm = float(frame.dist_mm(ab + bb * xm))


def _white_block(frame, wedge, prof, t, L, valid, row, hb):
    """A bright run in the wedge's band beside its steps, at least one step long."""
    lv = np.array([s.level_dn for s in wedge.steps])
    dark = np.nanmedian(prof[np.isfinite(prof)][prof[np.isfinite(prof)] < np.nanpercentile(prof, 25)])
    mid = 0.5 * (dark + lv.max())
    W = prof.size
    x_lo = min(s.x0_px for s in wedge.steps) - 1
    x_hi = max(s.x1_px for s in wedge.steps) + 1
    bright = np.isfinite(prof) & (prof > mid)
    # a dashed line's columns (left out of the profile) inside a bright run belong to it
    gap = ~np.isfinite(prof)
    for a, b in _true_runs(gap):
        if a > 0 and b < W - 1 and bright[a - 1] and bright[b + 1] and b - a < L / 2:
            bright[a:b + 1] = True
    bright[int(max(x_lo, 0)):int(min(x_hi, W - 1)) + 1] = False
    runs = [(a, b) for a, b in _true_runs(bright) if b - a + 1 >= L]
    if not runs:
        return None
    i, j = max(runs, key=lambda q: q[1] - q[0])
    # its ends: 50 % crossings between the dark beside it and its own level, where it has an end
    lev_in = np.nanmedian(prof[i:j + 1])
    x0, x1 = float(i) - 0.5, float(j) + 0.5
    cut0 = i == 0 or not np.isfinite(prof[i - 1])
    cut1 = j == W - 1 or not np.isfinite(prof[j + 1])
    h = 0.5 * (dark + lev_in)
    if not cut0:
        p, _ = crossings(prof[max(i - 4, 0):i + 4], h)
        x0 = float(max(i - 4, 0) + p[0]) if p.size else x0
    if not cut1:
        p, _ = crossings(prof[j - 3:j + 5], h)
        x1 = float(j - 3 + p[-1]) if p.size else x1
    inner = [k for k in range(i + 3, j - 2) if abs(t[k]) > MIN_T and abs(t[k]) >= np.abs(t[max(k - 3, 0):k + 4]).max()
             and np.isfinite(prof[k - 2:k + 3]).all()]
    cuts = [i] + inner + [j + 1]
    levels = [float(np.nanmean(prof[a + 2:b - 2])) for a, b in zip(cuts[:-1], cuts[1:]) if b - a > 5]
    return dict(x0_px=x0, x1_px=x1, levels_dn=levels, cut=bool(cut0 or cut1), boundaries_px=[float(c) for c in inner])


def _true_runs(mask):
    """(first, last) index of every run of True."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


@dataclass
class Rectangles:
    """The row of white rectangles in the edge-aligned frame.

    Attributes
    ----------
    centres_px : ndarray
        (n, 2) frame (column, row) of every complete rectangle.
    sigmas_px : ndarray
        Uncertainty of each centre along the film.
    index : ndarray
        Position index along the row (a missing rectangle leaves a gap in it).
    pitch_mm, length_mm, gap_mm : float
        Mean pitch (least squares over the index), mean length and gap.
    near_mm, far_mm : float
        The row's sides from the format edge.
    plateau_dn, gap_dn : float
        Levels of the rectangles and of the gaps.
    """

    centres_px: np.ndarray
    sigmas_px: np.ndarray
    index: np.ndarray
    pitch_mm: float
    length_mm: float
    gap_mm: float
    near_mm: float
    far_mm: float
    plateau_dn: float
    gap_dn: float


def _runs(prof, h):
    """Bright runs of a profile above ``h``: (start, end) sub-pixel 50 % crossings, complete ones only."""
    pos, sg = crossings(np.nan_to_num(prof, nan=-1e9), h)
    out = []
    for k in range(len(pos) - 1):
        if sg[k] == 1 and sg[k + 1] == -1:
            out.append((pos[k], pos[k + 1]))
    return out


def find_rectangles(frame, noise, skip_cols, exclude_rows=()):
    """The row of white rectangles of an edge-aligned frame, or None.

    Every row of the edge data is the middle of a candidate band half a rectangle high; on its
    profile, the runs above the level halfway between its 10th and 90th percentiles that are
    0.7–1.3 rectangle lengths long are counted when the next is one pitch (± 15 %) on. The row is
    the band with most; it must hold ≥ 3 such runs with a contrast of ≥ 10 σ of the noise.

    Parameters
    ----------
    frame : EdgeFrame
    noise : Noise
    skip_cols : ndarray of bool
        Columns crossed by the dashed lines (not used for the rows' sides).
    exclude_rows : tuple
        ``(r0, r1)`` frame rows not to search (the wedge's band).

    Returns
    -------
    Rectangles or None
    """
    img = frame.img
    valid = frame.valid            # a dash (≤ +50 DN) neither splits a bright run nor makes one
    hb = 0.5 * frame.px(RECT_HEIGHT_MM)
    P, _ = _band_profiles(img, valid, hb)
    r0 = max(int(frame.row_at(EDGE_DATA_MM)), 0)
    r1 = int(frame.row_at(0.1))
    Lr, p0 = frame.px(RECT_LENGTH_MM), frame.px(RECT_PITCH_MM)
    found = {}
    for r in range(r0, r1):
        if exclude_rows and exclude_rows[0] <= r <= exclude_rows[1]:
            continue
        prof = P[r]
        if np.isfinite(prof).sum() < 3 * p0:
            continue
        lo, hi = np.nanpercentile(prof, [10, 90])
        if not hi - lo > 10 * noise.at(hi) / np.sqrt(hb):
            continue
        runs = [q for q in _runs(prof, 0.5 * (lo + hi)) if 0.7 * Lr <= q[1] - q[0] <= 1.3 * Lr]
        c = np.array([(a + b) / 2 for a, b in runs])
        n = int(np.sum(np.abs(np.diff(c) - p0) <= RECT_PITCH_TOL * p0)) if c.size > 1 else 0
        if n >= 2:
            found[r] = (n,)
    if not found:
        return None
    r = _middle_row(found)
    return _measure_rects(frame, noise, img, valid, skip_cols, r, hb, Lr, p0)


def _measure_rects(frame, noise, img, valid, skip_cols, r, hb, Lr, p0):
    """Ends, centres, pitch and sides of the rectangles in the band around frame row ``r``."""
    H = frame.px(RECT_HEIGHT_MM)
    rows = slice(int(round(r - hb / 2)), int(round(r + hb / 2)) + 1)
    f = np.where(valid[rows], img[rows], np.nan)
    prof = np.nanmean(f, 0)
    lo_all, hi_all = np.nanpercentile(prof, [10, 90])
    plateau = float(np.nanmedian(prof[prof > 0.5 * (lo_all + hi_all)]))
    gapv = float(np.nanmedian(prof[prof < 0.5 * (lo_all + hi_all)]))
    h = 0.5 * (plateau + gapv)
    runs = [q for q in _runs(prof, h) if 0.7 * Lr <= q[1] - q[0] <= 1.3 * Lr]
    if len(runs) < 3:
        return None
    runs = np.array(runs)
    cen = runs.mean(1)
    idx = np.round((cen - cen[0]) / p0).astype(int)
    if np.unique(idx).size != idx.size:
        return None
    pitch = np.polyfit(idx, cen, 1)[0]
    if abs(pitch / p0 - 1) > RECT_PITCH_TOL:
        return None
    # the ends' uncertainty: the profile's noise over its slope at the crossing
    s_prof = noise.at(h) / np.sqrt(hb)
    sl = []
    for a, b in runs:
        ia, ib = int(np.floor(a)), int(np.floor(b))
        sa = abs(prof[ia + 1] - prof[ia]) if ia + 1 < prof.size else np.nan
        sb = abs(prof[ib + 1] - prof[ib]) if ib + 1 < prof.size else np.nan
        sl.append(0.5 * np.hypot(s_prof / sa, s_prof / sb))
    L = runs[:, 1] - runs[:, 0]
    gaps = runs[1:, 0] - runs[:-1, 1]
    consecutive = np.diff(idx) == 1
    # the row's sides from the format edge, on the rectangles' interiors
    tops, bots = [], []
    for a, b in runs:
        for x in range(int(np.ceil(a + 3)), int(b - 2)):
            col = img[:, x]
            if skip_cols[x]:
                continue
            inside = np.nanmedian(col[int(r - H / 4):int(r + H / 4) + 1])
            above = np.nanmedian(col[int(r - 1.2 * H):int(r - 0.8 * H)])
            below = np.nanmedian(col[int(r + 0.8 * H):int(r + 1.2 * H)])
            pa, _ = crossings(col[int(r - H):int(r) + 1], 0.5 * (inside + above))
            pb, _ = crossings(col[int(r):int(r + H) + 1], 0.5 * (inside + below))
            if pa.size and pb.size:
                tops.append((x, int(r - H) + pa[-1]))
                bots.append((x, int(r) + pb[0]))
    near = far = np.nan
    if len(tops) >= 5:
        tops, bots = np.array(tops), np.array(bots)
        at, bt, _, _ = fit_line(tops[:, 0], tops[:, 1])
        ab, bb, _, _ = fit_line(bots[:, 0], bots[:, 1])
        xm = float(np.mean(tops[:, 0]))
        far, near = float(frame.dist_mm(at + bt * xm)), float(frame.dist_mm(ab + bb * xm))
        rc = 0.5 * ((at + bt * cen) + (ab + bb * cen))
    else:
        rc = np.full(cen.size, float(r))
    return Rectangles(centres_px=np.c_[cen, rc], sigmas_px=np.array(sl), index=idx,
                      pitch_mm=frame.mm(float(pitch)), length_mm=frame.mm(float(L.mean())),
                      gap_mm=frame.mm(float(gaps[consecutive].mean())) if consecutive.any() else np.nan,
                      near_mm=near, far_mm=far, plateau_dn=plateau, gap_dn=gapv)
