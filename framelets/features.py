"""Feature selection on framelet scans: point-like, sharp, well-textured, spread as Jones spread them.

Jones (1969, "Feature selection and size") picked on each photograph features small enough to be
points (≤ 25 m on the Moon) and sharp enough to be pointed quickly, about 15 new ones per
photograph, more of them near the line down the framelet of the 44th sawtooth (b ≈ 0, where the
optical distortion is least). Here:

* **where** (:func:`framelet_region`, :func:`selection_mask`): inside the format less a margin
  (never on the sawteeth or the edge data), the whole matching window inside the framelet's own
  scan line (never across a seam into the overlap or the dark margin; a framelet that is not
  usable is never offered), no shadow (dark pixels) and no saturated pixel in the window;
* **what** (:func:`candidates`): blobs — extrema of a difference of Gaussians at the scale of
  the smallest ground detail the photographs share (small craters), each scored by the
  smaller eigenvalue of the gradient structure tensor over the whole matching window
  (``cv2.cornerMinEigenVal``) — the precision a least-squares match will have in its weakest
  direction (Förstner's interest operator) — and by the window's local contrast (σ of its gray
  levels);
* **how many and where on the photograph** (:func:`choose`): the best-scored candidates taken
  greedily with a minimum separation from each other and from the features already carried onto
  the photograph, weighted by a Gaussian in b about the principal line.

Everything works on pixel arrays and photo-mm arrays; nothing here knows the geometry of the
orbit or the attitude.

References
----------
Jones 1969, "Feature selection and size"; Lowe 2004 (difference-of-Gaussians blobs);
Shi & Tomasi 1994, "Good features to track" (the smaller eigenvalue); Förstner & Gülch 1987, "A fast operator for detection and precise location of distinct points".
"""
import cv2
import numpy as np

#: a window with more than this fraction of dark pixels is in a shadow
MAX_DARK_FRACTION = 0.02


def framelet_region(sol, film, shape, half_px, scale, format_margin_mm=1.0):
    """Pixels of a framelet file where a feature's window lies wholly on this framelet's own film.

    ``sol`` is the framelet's :class:`~framelets.photo.FrameletSolution`; the window of half side
    ``half_px`` (+1 px) must stay within the framelet's scan line (b from its start to start +
    scan length: not across a seam, not in the dark margin) and inside the format less
    ``format_margin_mm`` (no sawtooth, no edge data). Returns a bool mask of the file's shape.
    """
    rows, cols = shape
    P = sol.pixel_to_photo_affine()
    px_mm = film.scan_pixel_mm / film.magnification / scale
    d = (half_px + 1) * px_mm * 1.5          # the window's reach in b, with room for its rotation
    fr = film.framelets()[sol.index]
    w, h = film.format_mm
    a_lim = w / 2 - format_margin_mm - d
    b_lo = max(-h / 2 + format_margin_mm + d, fr.b_start_mm + d)
    b_hi = min(h / 2 - format_margin_mm - d, fr.b_start_mm + film.scan_length_mm - d)
    mask = np.zeros(shape, np.uint8)
    if b_hi > b_lo and a_lim > 0:
        # the allowed rectangle of (a, b) is a parallelogram of pixels (the transform is affine)
        corners = np.array([[-a_lim, b_lo], [a_lim, b_lo], [a_lim, b_hi], [-a_lim, b_hi]])
        uv = np.linalg.solve(P[:, :2], (corners - P[:, 2]).T).T
        cv2.fillConvexPoly(mask, np.round(uv * 16).astype(np.int32), 1, shift=4)
        # fillConvexPoly rounds at the border: keep only pixels whose centre is inside (those a
        # pixel or more within the raster's edge are; the edge band is tested)
        band = mask & ~cv2.erode(mask, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        nz = cv2.findNonZero(band)                  # the band's pixels (faster than np.nonzero on a scan)
        nz = np.zeros((0, 2), int) if nz is None else nz.reshape(-1, 2)      # (x, y) = (u, v)
        U, V = nz[:, 0], nz[:, 1]
        a = P[0, 0] * U + P[0, 1] * V + P[0, 2]
        b = P[1, 0] * U + P[1, 1] * V + P[1, 2]
        out = (np.abs(a) <= a_lim) & (b >= b_lo) & (b <= b_hi)
        mask[V[~out], U[~out]] = 0
    return mask.astype(bool)


def selection_mask(img, region, half_px, dark=0.12, bright=0.98):
    """``region`` less the windows that hold a shadow (dark pixels) or a saturated pixel.

    ``img`` is the scan as float in [0, 1]. A window is in shadow when more than
    :data:`MAX_DARK_FRACTION` of its pixels are below ``dark``; saturated when any pixel reaches
    ``bright``.
    """
    k = 2 * half_px + 1
    # dark pixels counted in integers (exact, and half the time of a float box filter)
    n_dark = cv2.boxFilter((img < dark).view(np.uint8), cv2.CV_32S, (k, k), normalize=False,
                           borderType=cv2.BORDER_REPLICATE)
    sat = cv2.dilate((img >= bright).view(np.uint8), np.ones((k, k), np.uint8)) > 0
    return region & (n_dark <= MAX_DARK_FRACTION * k * k) & ~sat


def local_maxima(img, size_px, threshold):
    """Pixels (v, u) (n, 2) that are the maximum of their ``size_px`` square neighbourhood (the
    border replicated) and above ``threshold``, strongest first (ties in row order) — as
    ``skimage.feature.peak_local_max(img, min_distance=1, footprint=ones, threshold_abs=…,
    exclude_border=False)`` gives them (tested), by a grey dilation (``cv2.dilate``): 5× faster
    on a framelet than scipy's maximum filter it uses. A constant image has none."""
    img = np.ascontiguousarray(img, np.float32)
    peak = img == cv2.dilate(img, np.ones((size_px, size_px), np.uint8), borderType=cv2.BORDER_REPLICATE)
    if peak.all():
        return np.zeros((0, 2), np.int64)
    vu = np.argwhere(peak & (img > threshold))
    return vu[np.argsort(-img[vu[:, 0], vu[:, 1]], kind="stable")]


def local_contrast_at(img, half_px, v, u):
    """σ of the gray levels over the (2h+1)² window about each of the pixels (v, u), the image's
    border replicated — at those pixels only, not filtered over the whole scan."""
    h = int(half_px)
    pad = np.pad(np.asarray(img, np.float64), h, mode="edge")
    o = np.arange(-h, h + 1)
    win = pad[(np.asarray(v)[:, None, None] + h + o[None, :, None]), (np.asarray(u)[:, None, None] + h + o[None, None, :])]
    m = win.mean(axis=(1, 2))
    return np.sqrt(np.maximum((win * win).mean(axis=(1, 2)) - m * m, 0.0))


def candidates(img, mask, half_px, max_n=400, min_distance_px=None, blob_px=4.0):
    """Point-like, sharp, well-textured candidates in the ``mask`` of a scan.

    Point-like: extrema of the difference of Gaussians at ``blob_px`` (σ) and 1.6 × that (blobs
    such as small fresh craters, bright or dark), found on the half-resolution scan
    (``cv2.pyrDown``) as local maxima over a neighbourhood of about the window's half side
    (:func:`local_maxima`); finer detail
    than the ground's own is not a feature. Returns (uv_px (n, 2) integer pixels, cornerness (n,),
    contrast (n,)): cornerness the smaller eigenvalue of the structure tensor summed over the
    matching window (``cv2.cornerMinEigenVal`` with the window as block, so it scales as the
    inverse variance of a match's weakest direction), contrast :func:`local_contrast_at`.
    """
    img = np.ascontiguousarray(img, np.float32)
    if min_distance_px is None:
        min_distance_px = 2 * half_px
    # at half resolution: the blobs are several pixels wide, and it is 4× less work
    small = cv2.pyrDown(img)
    m_small = cv2.resize(mask.astype(np.uint8), (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
    s = blob_px / 2
    g1 = cv2.GaussianBlur(small, (0, 0), s)
    dog = np.abs(g1 - cv2.GaussianBlur(small, (0, 0), 1.6 * s))
    # a blob's |DoG| has a weaker ring of the other sign about 2σ out: the neighbourhood of a
    # maximum reaches beyond it (and the minimum distance asked)
    k = max(int(min_distance_px // 2) | 1, 2 * int(np.ceil(2 * s)) + 1)
    if not m_small.any():
        return np.zeros((0, 2), int), np.zeros(0), np.zeros(0)
    # local maxima over a k × k neighbourhood that stand out of the texture: three times the
    # median response over the offered area
    floor = max(3.0 * float(np.median(dog[m_small])), 1e-12)
    # over the whole scan, then kept inside the mask: a slope at the mask's edge toward a blob
    # outside it is no maximum (no spacing pass: the greedy choice spaces the features itself)
    vu = local_maxima(dog, k, floor)
    vu = vu[m_small[vu[:, 0], vu[:, 1]]]
    if len(vu) == 0:
        return np.zeros((0, 2), int), np.zeros(0), np.zeros(0)
    vs, us = vu[:, 0], vu[:, 1]
    order = np.argsort(-dog[vs, us], kind="stable")[:max_n]
    uv = np.stack([us[order], vs[order]], 1) * 2
    uv = uv[mask[uv[:, 1], uv[:, 0]]]
    hb = half_px // 2 * 2 + 1
    vs2, us2 = uv[:, 1] // 2, uv[:, 0] // 2
    eig = min_eigenvalue_at(g1, hb, vs2, us2)
    con = local_contrast_at(small, half_px // 2, vs2, us2)
    return uv.astype(int), eig, con


def min_eigenvalue_at(img, block_px, v, u):
    """``cv2.cornerMinEigenVal(img, blockSize=block_px, ksize=3)`` at the pixels (v, u) only: on a
    crop about each that holds its Sobel and block neighbourhoods whole (the image's own border
    where the crop meets it), so equal to the whole image's value (tested) at a tenth of the
    pixels for the few dozen candidates of a framelet."""
    r = block_px // 2 + 2
    rows, cols = img.shape
    out = np.empty(len(v))
    for i, (vi, ui) in enumerate(zip(np.asarray(v, int), np.asarray(u, int))):
        v0, u0 = max(0, vi - r), max(0, ui - r)
        crop = np.ascontiguousarray(img[v0:min(rows, vi + r + 1), u0:min(cols, ui + r + 1)])
        out[i] = cv2.cornerMinEigenVal(crop, blockSize=block_px, ksize=3)[vi - v0, ui - u0]
    return out


def choose(ab_mm, score, n, sigma_b_mm, min_separation_mm, taken_ab_mm=None, min_score=0.0):
    """Pick ``n`` candidates spread as Jones spread his: denser near the principal line (b = 0).

    Greedy: candidates in decreasing order of score × exp(−b² / 2σ_b²) (the score normalised by
    its median), each taken when it is at least ``min_separation_mm`` from every one already taken
    and from ``taken_ab_mm`` (features carried onto this photograph; a non-finite position is on
    no film and occupies nothing), and its score reaches ``min_score``. Returns the indices taken.
    """
    ab = np.asarray(ab_mm, float).reshape(-1, 2)
    score = np.asarray(score, float)
    if len(ab) == 0 or n <= 0:
        return np.zeros(0, int)
    value = score / max(np.median(score), 1e-30) * np.exp(-0.5 * (ab[:, 1] / sigma_b_mm) ** 2)
    order = np.argsort(-value)
    taken = [] if taken_ab_mm is None else [np.asarray(taken_ab_mm, float).reshape(-1, 2)]
    occupied = np.vstack(taken) if taken else np.zeros((0, 2))
    occupied = occupied[np.all(np.isfinite(occupied), 1)]     # one NaN would make every distance NaN
    out = []
    for i in order:
        if score[i] < min_score:
            continue
        if len(occupied) and np.min(np.hypot(*(occupied - ab[i]).T)) < min_separation_mm:
            continue
        out.append(i)
        occupied = np.vstack([occupied, ab[i]])
        if len(out) == n:
            break
    return np.array(out, int)
