"""Sub-pixel straight edges in a scan.

An edge is located along many short profiles perpendicular to its expected course: on each, the
crossing of the level halfway between the two plateaus, interpolated linearly between samples.
For a step blurred by a symmetric spread function that crossing is the step itself; the points are
then fitted by a straight line, robustly (two passes, rejecting points beyond 3 robust σ).
Accuracy: a few hundredths of a pixel on rendered edges of 100+ pixels (tests).
"""
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Line:
    point: np.ndarray       # a point on the line (u, v) px
    direction: np.ndarray   # unit vector along it
    rms_px: float           # scatter of the edge points about it
    n: int                  # edge points used
    width_px: float = 1.0   # width of the edge's ramp (contrast / steepest slope)

    def u_at(self, v):
        """Column where the line crosses row ``v`` (for lines running down the image)."""
        return self.point[0] + (v - self.point[1]) * self.direction[0] / self.direction[1]

    def intersect(self, other):
        A = np.stack([self.direction, -other.direction], 1)
        t = np.linalg.solve(A, other.point - self.point)
        return self.point + t[0] * self.direction


def remap_points(field, col, row, interpolation=cv2.INTER_LINEAR):
    """Bilinear samples of a 2-D array at float (col, row) positions of any shape.

    cv2.remap takes maps under 32767 a side, so the points are laid out in rows of 4096.
    """
    shape = np.shape(col)
    c = np.ravel(col).astype(np.float32)
    r = np.ravel(row).astype(np.float32)
    n = c.size
    pad = (-n) % 4096
    c = np.r_[c, np.zeros(pad, np.float32)].reshape(-1, 4096)
    r = np.r_[r, np.zeros(pad, np.float32)].reshape(-1, 4096)
    out = cv2.remap(np.asarray(field, np.float32), c, r, interpolation, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n].reshape(shape)


def sample(img, u, v):
    """Bicubic samples of ``img`` at float pixel positions (any shape): on an edge a few tenths of a
    pixel wide bilinear interpolation locks a sub-pixel crossing toward the pixel grid (rotated
    edges' offsets then scatter with their phase: 0.13 against 0.08 px on ¼-scale wedges)."""
    return remap_points(img, u, v, cv2.INTER_CUBIC)


def fit_edge(img, p0, p1, half_width_px=6.0, step_px=0.25, n_profiles=None, end_margin=0.15,
             min_contrast=0.05, refine_half_width_px=None, positions=None, direction=None):
    """Fit the straight edge expected between points p0 and p1 (pixel coordinates).

    Profiles run along the normal (left of p0 → p1) over ±``half_width_px``; a second pass samples
    profiles centred on the first line (±``refine_half_width_px``, default half of the first), so the
    plateaus either side are balanced. ``positions`` (fractions 0..1 along p0 → p1) restricts the
    profiles to stretches where the edge is known to be clear. ``direction`` (a unit vector) fixes
    the line's course, known from elsewhere, so that only its offset is fitted: on a short edge
    beside texture the offset is far better determined than the angle. Returns a :class:`Line` or
    None when too few profiles show an edge.
    """
    first = _fit_edge_once(img, p0, p1, half_width_px, step_px, n_profiles, end_margin, min_contrast, positions,
                           direction=direction)
    if first is None:
        return None
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    # the same stretch of edge, projected onto the first line
    q0 = first.point + ((p0 - first.point) @ first.direction) * first.direction
    q1 = first.point + ((p1 - first.point) @ first.direction) * first.direction
    hw = refine_half_width_px or max(2.5, half_width_px / 2)
    # plateaus just beyond the ramp (its width from the first pass), not at the profile ends, so that
    # texture on either side moves the mid level little
    inner = max(1.2, 1.3 * first.width_px)
    second = _fit_edge_once(img, q0, q1, max(hw, inner + 2.0), step_px, n_profiles, end_margin,
                            min_contrast, positions, plateau=(inner, inner + 1.5), direction=direction)
    return second or first


def _fit_edge_once(img, p0, p1, half_width_px, step_px, n_profiles, end_margin, min_contrast, positions=None,
                   plateau=None, direction=None):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    L = np.linalg.norm(d)
    d /= L
    nrm = np.array([-d[1], d[0]])
    n_profiles = n_profiles or max(8, int(L * (1 - 2 * end_margin)))
    s = (np.linspace(end_margin * L, (1 - end_margin) * L, n_profiles) if positions is None
         else np.asarray(positions, float) * L)
    t = np.arange(-half_width_px, half_width_px + 1e-9, step_px)
    P = p0 + s[:, None, None] * d + t[None, :, None] * nrm          # (profiles, samples, 2)
    prof = sample(img, P[..., 0], P[..., 1])
    if plateau is None:
        k = max(2, t.size // 5)
        lo, hi = prof[:, :k].mean(1), prof[:, -k:].mean(1)
    else:
        near = (np.abs(t) >= plateau[0]) & (np.abs(t) <= plateau[1])
        lo = prof[:, near & (t < 0)].mean(1)
        hi = prof[:, near & (t > 0)].mean(1)
    contrast = hi - lo
    mid = (lo + hi) / 2
    above = (prof - mid[:, None]) * np.sign(contrast)[:, None] > 0
    # first crossing from the low side to the high side nearest the centre
    cross = np.diff(above.astype(int), axis=1) != 0
    centre = t.size // 2
    idx = np.full(len(s), -1)
    for off in range(0, centre):
        for j in (centre - off - 1, centre + off):
            if 0 <= j < t.size - 1:
                hit = cross[:, j] & (idx < 0)
                idx[hit] = j
    # profiles where the edge is weak (a shadow inside a notch) locate it poorly: keep the clear ones
    ac = np.abs(contrast)
    good = (idx >= 0) & (ac >= min_contrast * max(ac.max(), 1e-9)) & (ac >= 0.35 * np.median(ac[idx >= 0])
                                                                     if np.any(idx >= 0) else True)
    if good.sum() < 5:
        return None
    j = idx[good]
    r = np.arange(len(s))[good]
    y0, y1 = prof[r, j] - mid[good], prof[r, j + 1] - mid[good]
    frac = y0 / (y0 - y1)
    off = t[j] + frac * step_px
    pts = p0 + s[good, None] * d + off[:, None] * nrm
    # weight: the contrast, less where either plateau is textured (its scatter biases the mid level)
    if plateau is None:
        k = max(2, t.size // 5)
        tex = np.maximum(prof[:, :k].std(1), prof[:, -k:].std(1))
    else:
        tex = np.maximum(prof[:, near & (t < 0)].std(1), prof[:, near & (t > 0)].std(1))
    w = np.abs(contrast[good]) / (1.0 + (tex[good] / np.maximum(np.abs(contrast[good]), 1e-6) / 0.05) ** 2)
    keep = _robust_start(s[good], off, direction is not None and abs(np.asarray(direction) @ nrm) < 1e-9)
    for _ in range(2):
        c = np.average(pts[keep], axis=0, weights=w[keep])
        if direction is None:
            X = (pts[keep] - c) * np.sqrt(w[keep])[:, None]
            _, _, Vt = np.linalg.svd(X, full_matrices=False)
            dirn = Vt[0]
        else:
            dirn = np.asarray(direction, float)
        res = (pts - c) @ np.array([-dirn[1], dirn[0]])
        scale = 1.4826 * np.median(np.abs(res[keep])) + 1e-6
        keep = np.abs(res) < 3 * scale + 0.05
        if keep.sum() < 5:
            return None
    rms = float(np.sqrt(np.mean(res[keep] ** 2)))
    if dirn @ d < 0:
        dirn = -dirn
    slope = np.abs(np.diff(prof[good], axis=1)).max(1) / step_px
    width = float(np.median(np.abs(contrast[good]) / np.maximum(slope, 1e-9)))
    return Line(c, dirn, rms, int(keep.sum()), width)


def _robust_start(s, off, parallel_fixed=False):
    """Inliers for the first line fit: Theil–Sen on the crossings' offsets from the expected line.

    A least-squares start would be tilted by a cluster of wrong crossings (the rim of a shadow
    beside a format edge) and the rejection that follows might then keep the wrong ones; the median
    of pairwise slopes tolerates up to ~29 % of them. ``parallel_fixed``: the course is fixed along
    the expected line, so only the offset's median is needed.
    """
    if parallel_fixed or len(s) < 5:
        slope = 0.0
    else:
        sub = np.linspace(0, len(s) - 1, min(len(s), 200)).astype(int)
        i, j = np.triu_indices(sub.size, 1)
        ds = s[sub][j] - s[sub][i]
        ok = np.abs(ds) > 0.1 * (s.max() - s.min() + 1e-9)
        slope = float(np.median((off[sub][j] - off[sub][i])[ok] / ds[ok])) if ok.any() else 0.0
    r = off - slope * s
    r = r - np.median(r)
    scale = 1.4826 * np.median(np.abs(r)) + 1e-6
    keep = np.abs(r) < 3 * scale + 0.05
    return keep if keep.sum() >= 5 else np.ones(len(s), bool)

