"""Image matching on framelet scans: normalised cross-correlation, then least-squares matching.

A feature is a small window of a *reference* scan centred on its pixel. To find it on another scan
near a predicted pixel: (1) resample the window into the other scan's pixel geometry (the predicted
local affine, e.g. the two framelets' re-recording transforms and a reversed sweep), (2) search a
square around the prediction by normalised cross-correlation (``cv2.matchTemplate``), peak refined
to sub-pixel by a parabola, with the second-best peak kept for ambiguity, and (3) refine by
least-squares matching (Gruen 1985): the reference window ``g1(p1 + x)`` is modelled as
``r0 + r1 · g2(t + A x)`` — six affine parameters (``t``, ``A``) and two radiometric ones (offset
``r0``, gain ``r1``) — solved by Gauss–Newton on the search scan's bicubic interpolating spline
(``scipy.interpolate.RectBivariateSpline``, whose derivatives are analytic). The matched point is
``t``; its covariance is ``σ0² N⁻¹`` restricted to ``t``, with ``σ0²`` the residual variance.
Optionally the window's pixels are weighted by a Gaussian about its centre (``weight_sigma_px``;
the covariance is then the sandwich ``N⁻¹ JᵀW²J N⁻¹ σ0²``), which holds the match nearer to the
centre where the relief in the window is not a plane.

Nothing here knows the geometry: positions come in and go out as pixel arrays.

References
----------
Gruen, A. W. 1985, "Adaptive least squares correlation: a powerful image matching technique",
South African Journal of Photogrammetry, Remote Sensing and Cartography 14(3), 175–187.
"""
import dataclasses
import functools
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline


@dataclass
class Match:
    """Result of matching one window.

    ``ok`` False carries ``reason``; ``uv_px`` is the matched point on the search scan (its own
    pixels: column u, row v), ``cov_px`` its 2×2 covariance (px²) from the matching.
    """

    ok: bool
    reason: str = ""
    uv_px: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    cov_px: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    ncc: float = float("nan")           # correlation of the search stage
    ncc_second: float = float("nan")    # best correlation away from the peak (ambiguity)
    ncc_final: float = float("nan")     # correlation of the window with the fitted model
    affine: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    gain: float = float("nan")
    offset: float = float("nan")
    sigma0: float = float("nan")        # residual σ (gray levels of the reference window)
    iterations: int = 0
    shift_px: float = float("nan")      # |LSM − NCC| position change
    relief_px: float = float("nan")     # the relief bump's move q at the centre (search px), when modelled
    relief_var_px2: float = 0.0         # its variance (0 when q was given)
    relief_cov_tq_px2: np.ndarray = field(default_factory=lambda: np.zeros(2))   # cov(t, q)
    cov_t_px2: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))  # cov(t, t)

    def with_relief(self, q_px, e):
        """The match had the bump's move been ``q_px`` (unit parallax direction ``e``): the
        linearised least-squares solution with q held, t + cov(t, q)/var(q)·(q − q̂), its point
        t + q e and covariance cov(t) − cov(t, q) cov(q, t)/var(q). Equal to matching again with
        q given, to the linearisation (tested)."""
        if not self.relief_var_px2 > 0:
            return self
        e = np.asarray(e, float) / np.linalg.norm(e)
        g = self.relief_cov_tq_px2 / self.relief_var_px2
        t = self.uv_px - self.relief_px * e + g * (q_px - self.relief_px)
        cov = self.cov_t_px2 - np.outer(self.relief_cov_tq_px2, g)
        return dataclasses.replace(self, uv_px=t + q_px * e, cov_px=cov, relief_px=float(q_px), relief_var_px2=0.0,
                                   relief_cov_tq_px2=np.zeros(2))

    @property
    def sigma_px(self):
        """Root-mean of the two standard deviations of the position (px)."""
        return float(np.sqrt(np.trace(self.cov_px) / 2))


@functools.lru_cache(maxsize=16)
def window_offsets(half_px):
    """Integer offsets (n, 2) as (du, dv) of a square window of side 2·half + 1, row-major
    (one read-only array per size: every match of a site uses the same)."""
    r = np.arange(-half_px, half_px + 1, dtype=float)
    dv, du = np.meshgrid(r, r, indexing="ij")
    out = np.stack([du.ravel(), dv.ravel()], 1)
    out.flags.writeable = False
    return out


def ncc_search(template, image, centre_px, radius_px, lobe_px=None):
    """Best position of ``template`` in ``image`` within ``radius_px`` of ``centre_px`` by NCC.

    ``template`` is (2h+1)² in the search image's pixel geometry, its centre the point sought;
    ``radius_px`` a number or (radius along u, radius along v). Returns (uv_px (2,), peak, second) with sub-pixel refinement by a parabola through the peak and
    its neighbours; ``second`` is the best correlation outside the peak's lobe (``lobe_px``,
    default max(3, h/2) px from the peak: a smooth texture has a broad peak). Returns None when
    the search window leaves the image.
    """
    h = template.shape[0] // 2
    cu, cv = int(round(centre_px[0])), int(round(centre_px[1]))
    ru, rv = (int(np.ceil(x)) for x in np.broadcast_to(np.asarray(radius_px, float), 2))
    u0, u1, v0, v1 = cu - ru - h, cu + ru + h + 1, cv - rv - h, cv + rv + h + 1
    if u0 < 0 or v0 < 0 or u1 > image.shape[1] or v1 > image.shape[0]:
        return None
    res = cv2.matchTemplate(np.ascontiguousarray(image[v0:v1, u0:u1], np.float32),
                            np.ascontiguousarray(template, np.float32), cv2.TM_CCOEFF_NORMED)
    res = np.nan_to_num(res, nan=-1.0)
    iv, iu = np.unravel_index(int(np.argmax(res)), res.shape)
    peak = float(res[iv, iu])
    du = dv = 0.0
    if 0 < iu < res.shape[1] - 1:
        l, c, rr = res[iv, iu - 1], res[iv, iu], res[iv, iu + 1]
        den = l - 2 * c + rr
        du = 0.5 * (l - rr) / den if den < 0 else 0.0
    if 0 < iv < res.shape[0] - 1:
        l, c, rr = res[iv - 1, iu], res[iv, iu], res[iv + 1, iu]
        den = l - 2 * c + rr
        dv = 0.5 * (l - rr) / den if den < 0 else 0.0
    lobe = int(np.ceil(lobe_px if lobe_px is not None else max(3, h / 2)))
    away = res.copy()
    away[max(0, iv - lobe):iv + lobe + 1, max(0, iu - lobe):iu + lobe + 1] = -1.0
    second = float(away.max()) if away.size else -1.0
    return np.array([u0 + h + iu + du, v0 + h + iv + dv]), peak, second


def resample(image, points_uv):
    """Bilinear samples of ``image`` (any real dtype) at (n, 2) points (u, v) (cv2.remap; outside → NaN).

    Only the crop about the points is converted to float32 (a scan is many megapixels, a window a
    few hundred)."""
    p = np.asarray(points_uv, float)
    rows, cols = image.shape
    lo = np.clip(np.floor(np.nanmin(p, 0)).astype(int) - 1, 0, [cols, rows]) if p.size else np.zeros(2, int)
    hi = np.clip(np.ceil(np.nanmax(p, 0)).astype(int) + 2, 0, [cols, rows]) if p.size else np.zeros(2, int)
    if np.any(hi <= lo):
        return np.full(len(p), np.nan, np.float32)
    crop = np.ascontiguousarray(image[lo[1]:hi[1], lo[0]:hi[0]], np.float32)
    # a point beyond the image's last pixel but inside the crop's border stays outside: the
    # crop's edges are the image's wherever the crop was clipped
    q = (p - lo).astype(np.float32)
    out = cv2.remap(crop, q[:, 0].reshape(1, -1), q[:, 1].reshape(1, -1),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.ravel()


def predicted_template(ref_image, ref_px, affine, half_px):
    """The reference window resampled into the search scan's pixel geometry.

    ``affine`` (2×2) maps reference-pixel offsets to search-pixel offsets; the returned
    (2h+1)² window, on the search scan's integer offsets, is ``g1(p1 + A⁻¹ y)``.
    """
    y = window_offsets(half_px)
    x = y @ np.linalg.inv(affine).T
    n = 2 * half_px + 1
    return resample(ref_image, np.asarray(ref_px, float) + x).reshape(n, n)


class _Spline:
    """Bicubic interpolating spline of an image crop, evaluated with its gradients."""

    def __init__(self, image, u0, v0, u1, v1):
        crop = np.asarray(image[v0:v1, u0:u1], float)
        self.u0, self.v0, self.u1, self.v1 = u0, v0, u1 - 1, v1 - 1
        self.s = RectBivariateSpline(np.arange(v0, v1, dtype=float), np.arange(u0, u1, dtype=float), crop,
                                     kx=3, ky=3, s=0)
        tv, tu = self.s.get_knots()
        self._knots = (np.ascontiguousarray(tv), np.ascontiguousarray(tu), np.ascontiguousarray(self.s.get_coeffs()))

    def inside(self, uv, pad=1.0):
        return bool(np.all((uv[:, 0] >= self.u0 + pad) & (uv[:, 0] <= self.u1 - pad)
                           & (uv[:, 1] >= self.v0 + pad) & (uv[:, 1] <= self.v1 - pad)))

    def __call__(self, uv):
        """g, ∂g/∂u, ∂g/∂v at points (u, v): FITPACK's spline evaluated in one compiled pass
        (:func:`framelets.bicubic.bicubic_eval`, the same knots and coefficients as ``ev``)."""
        from framelets.bicubic import bicubic_eval
        g, gv, gu = bicubic_eval(*self._knots, np.ascontiguousarray(uv[:, 1], float), np.ascontiguousarray(uv[:, 0], float))
        return g, gu, gv


def lsm_model(params, offsets, spline, relief=None, phi=None):
    """Model window and Jacobian of least-squares matching (Gruen 1985, eq. 4–8).

    ``params`` = (t_u, t_v, a_uu, a_uv, a_vu, a_vv, r0, r1[, q]); the model at reference offsets x
    is r0 + r1·g2(t + A x [+ q φ(x) e]). With ``relief`` = (e (2,), s_px): a bump of relief at the
    window's centre, φ(x) = exp(−|x|²/2s²), that moves the search scan's pixels along the
    parallax direction e by q at the centre — the window's ground is a plane plus that bump.
    With ``relief`` = (e, s_px, q) the bump's move q is given (not a parameter). ``phi``: φ at
    ``offsets`` when already computed (it does not change between iterations).
    Returns (model (n,), J (n, 8 or 9), positions (n, 2)).
    """
    t = params[:2]
    A = params[2:6].reshape(2, 2)
    r0, r1 = params[6], params[7]
    y = t + offsets @ A.T
    fixed = relief is not None and len(relief) > 2 and relief[2] is not None
    if relief is not None:
        e = relief[0]
        if phi is None:
            phi = _bump(offsets, relief[1])
        y = y + (relief[2] if fixed else params[8]) * phi[:, None] * e
    g, gu, gv = spline(y)
    xu, xv = offsets[:, 0], offsets[:, 1]
    free_q = relief is not None and not fixed
    J = np.empty((len(g), 9 if free_q else 8))
    rgu, rgv = r1 * gu, r1 * gv
    J[:, 0], J[:, 1] = rgu, rgv
    np.multiply(rgu, xu, out=J[:, 2])
    np.multiply(rgu, xv, out=J[:, 3])
    np.multiply(rgv, xu, out=J[:, 4])
    np.multiply(rgv, xv, out=J[:, 5])
    J[:, 6] = 1.0
    J[:, 7] = g
    if free_q:
        J[:, 8] = (rgu * e[0] + rgv * e[1]) * phi
    return r0 + r1 * g, J, y


def _bump(offsets, s_px):
    return np.exp(-0.5 * (offsets ** 2).sum(1) / float(s_px) ** 2)


def lsm(ref_image, ref_px, image, start_px, affine, half_px, max_iter=25, tol_px=3e-3, max_move_px=3.0,
        weight_sigma_px=None, relief=None, tol_affine=3e-4):
    """Least-squares matching of the window of ``ref_image`` at integer pixel ``ref_px`` onto ``image``.

    Parameters
    ----------
    ref_image, image : 2-D arrays (gray levels, any scale)
    ref_px : (2,) int-valued pixel (u, v) of the feature on the reference scan
    start_px : (2,) start position on the search scan (the NCC peak)
    affine : (2, 2) start of A (reference offsets → search offsets)
    half_px : half side of the window
    max_move_px : how far the solution may move from the start before it is refused
    tol_px, tol_affine : converged once a step moves the point by less than ``tol_px`` and no
        affine element by ``tol_affine``. Against 1e-3 and 1e-4 (the 1,045 matches of IP-1 at ¼
        scale): 0.7 fewer iterations of 4.7 and the point within 0.006 px (99 % within 0.003
        px) of the stricter one's, a thirtieth of the matching's σ floor (0.2 px)
    weight_sigma_px : None for a uniform window, else the σ of Gaussian weights about its centre:
        relief inside the window that no plane (the affine model) follows moves the match of the
        centre along the parallax; weights that fall off from the centre hold the match nearer
        to the point itself. The covariance is then the sandwich N⁻¹ JᵀW²J N⁻¹ σ̂².
    relief : None, or (e, s_px[, q]): the parallax direction e (unit, search pixels: where a higher
        ground point moves on the search scan) and the size s of a bump of relief at the
        centre (:func:`lsm_model`). The matched point is then t + q e: the centre's own
        conjugate, where the plane alone gives that of the window's mean plane (a small crater
        is matched at its rim's height otherwise). q is estimated, or given as the third item
        (the bump's height common to a feature's photographs, each seeing it through its own
        parallax).

    Returns
    -------
    Match
        ``uv_px`` = t, ``cov_px`` = k σ0² (N⁻¹)[t, t] with k the residuals' correlation factor
        (:func:`correlation_factor`), ``sigma0`` = √(vᵀv / (n − 8)).

    References
    ----------
    Gruen 1985: the affine geometric and linear radiometric model, Gauss–Newton, precision from
    the inverse of the normal matrix scaled by the a-posteriori variance of unit weight.
    """
    ref_px = np.round(np.asarray(ref_px, float))
    x = window_offsets(half_px)
    rv, ru = int(ref_px[1]), int(ref_px[0])
    if rv - half_px < 0 or ru - half_px < 0 or rv + half_px >= ref_image.shape[0] or ru + half_px >= ref_image.shape[1]:
        return Match(False, "window leaves the reference scan")
    g1 = np.asarray(ref_image[rv - half_px:rv + half_px + 1, ru - half_px:ru + half_px + 1], float).ravel()
    A = np.asarray(affine, float)
    reach = int(np.ceil(np.abs(A).sum(1).max() * half_px + max_move_px + 4))
    su, sv = int(round(start_px[0])), int(round(start_px[1]))
    u0, v0 = max(0, su - reach), max(0, sv - reach)
    u1, v1 = min(image.shape[1], su + reach + 1), min(image.shape[0], sv + reach + 1)
    if u1 - u0 < 8 or v1 - v0 < 8:
        return Match(False, "window leaves the search scan")
    spline = _Spline(image, u0, v0, u1, v1)
    # start the radiometry from the windows' means and spreads
    w = (np.ones(len(x)) if weight_sigma_px is None
         else np.exp(-0.5 * (x ** 2).sum(1) / float(weight_sigma_px) ** 2))
    g2_0 = spline(np.asarray(start_px, float) + x @ A.T)[0]
    r1 = g1.std() / max(g2_0.std(), 1e-9)
    p = np.concatenate([np.asarray(start_px, float), A.ravel(), [g1.mean() - r1 * g2_0.mean(), r1]])
    q_fixed = relief[2] if relief is not None and len(relief) > 2 else None
    if relief is not None:
        relief = (np.asarray(relief[0], float) / np.linalg.norm(relief[0]), float(relief[1]), q_fixed)
        if q_fixed is None:
            p = np.append(p, 0.0)
    n_par = p.size
    q_of = (lambda p_: float(q_fixed)) if q_fixed is not None else (lambda p_: p_[8])
    phi = _bump(x, relief[1]) if relief is not None else None
    for it in range(1, max_iter + 1):
        m, J, y = lsm_model(p, x, spline, relief, phi)
        if not spline.inside(y):
            return Match(False, "window leaves the search scan", iterations=it)
        v = g1 - m
        JW = J * w[:, None]
        N = JW.T @ J
        try:
            dp = np.linalg.solve(N, JW.T @ v)
        except np.linalg.LinAlgError:
            return Match(False, "normal equations singular (no texture)", iterations=it)
        p = p + dp
        # the point: t, plus the relief bump's move at the centre
        pt = p[:2] + (q_of(p) * relief[0] if relief else 0.0)
        dpt = dp[:2] + (dp[8] * relief[0] if relief and q_fixed is None else 0.0)
        if np.linalg.norm(pt - start_px) > max_move_px:
            return Match(False, f"moved more than {max_move_px:g} px from the correlation peak", iterations=it)
        if np.hypot(*dpt) < tol_px and np.hypot(*dp[:2]) < tol_px and np.abs(dp[2:6]).max() < tol_affine:
            break
    else:
        return Match(False, f"did not converge in {max_iter} iterations", iterations=max_iter)
    m, J, y = lsm_model(p, x, spline, relief, phi)
    if not spline.inside(y):
        return Match(False, "window leaves the search scan", iterations=it)
    v = g1 - m
    n = len(v)
    # the residual variance with the weights' effective number of observations
    s0sq = float(w @ v ** 2) / w.sum() * n / (n - n_par)
    JW = J * w[:, None]
    N = JW.T @ J
    try:
        Q = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return Match(False, "normal equations singular (no texture)", iterations=it)
    if weight_sigma_px is not None:
        Q = Q @ (JW.T @ JW) @ Q
    ncc_final = _correlation(g1, m)
    k = correlation_factor(v.reshape(2 * half_px + 1, 2 * half_px + 1))
    # the point t (+ q e) and its covariance
    Jp = np.zeros((2, n_par))
    Jp[:, :2] = np.eye(2)
    free_q = relief is not None and q_fixed is None
    if free_q:
        Jp[:, 8] = relief[0]
    return Match(True, "", pt.copy(), k * s0sq * Jp @ Q @ Jp.T, affine=p[2:6].reshape(2, 2).copy(),
                 gain=float(p[7]), offset=float(p[6]), sigma0=float(np.sqrt(s0sq)), iterations=it,
                 ncc_final=ncc_final, shift_px=float(np.linalg.norm(pt - start_px)),
                 relief_px=q_of(p) if relief is not None else float("nan"),
                 relief_var_px2=float(k * s0sq * Q[8, 8]) if free_q else 0.0,
                 relief_cov_tq_px2=k * s0sq * Q[:2, 8].copy() if free_q else np.zeros(2),
                 cov_t_px2=k * s0sq * Q[:2, :2].copy())


def common_bump(q_px, var_px2, per_height_px):
    """The height of one relief bump seen by several matches, each through its own parallax.

    Match k estimates the bump's move q_k (px, variance σ²_k) along its parallax, which moves
    c_k px per unit of height: q_k = β c_k + ε_k. The least-squares β is
    Σ (c_k q_k / σ²_k) / Σ (c_k² / σ²_k), of variance 1 / Σ (c_k² / σ²_k). A match near the
    reference (small c_k) hardly sees the bump: given β, its point no longer carries the noise of
    its own q_k. Returns (β, its variance) in the unit of height of ``per_height_px``.
    """
    q, v, c = (np.asarray(x, float) for x in (q_px, var_px2, per_height_px))
    w = c * c / v
    return float(np.sum(c * q / v) / w.sum()), float(1.0 / w.sum())


def correlation_factor(resid, max_lag=3):
    """Variance inflation of a least-squares estimate for spatially correlated residuals.

    Gruen's σ0² N⁻¹ assumes independent pixels; residuals correlated over a few pixels (blur,
    texture the model does not carry) leave fewer independent observations. The factor is the
    sum of the residuals' normalised autocorrelation over lags ``|du|``, ``|dv|`` ≤ ``max_lag`` (the
    effective correlation area in pixels), at least 1: for white residuals it is ≈ 1. Each lag's
    autocorrelation is the mean product over the pixels both windows share; all lags at once
    from one FFT of the zero-padded window (equal to the sums over the overlaps, to rounding).
    """
    r = np.asarray(resid, float)
    r = r - r.mean()
    var = float((r * r).mean())
    if var <= 0:
        return 1.0
    nv, nu = r.shape
    L = int(max_lag)
    shape = (nv + L, nu + L)                # enough padding that lags up to L do not wrap
    F = np.fft.rfft2(r, shape)
    acf = np.fft.irfft2(F * np.conj(F), shape)
    lags = np.arange(-L, L + 1)
    S = acf[np.ix_(lags % shape[0], lags % shape[1])]
    counts = np.outer(nv - np.abs(lags), nu - np.abs(lags))
    return max(1.0, float(np.sum(S / counts)) / var)


def _correlation(a, b):
    """Pearson correlation of two equal-length vectors (NaN when either is constant)."""
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b) / den if den > 0 else float("nan")


def match(ref_image, ref_px, image, predicted_px, affine, half_px, search_px, min_ncc=0.6,
          max_ambiguity=0.9, weight_sigma_px=None, relief=None):
    """Find a reference window on ``image`` near ``predicted_px``: NCC search, then LSM.

    Refused (``ok`` False, with ``reason``): the search leaves the scan, the correlation peak is
    below ``min_ncc``, a second peak reaches ``max_ambiguity`` of the first (a repeated pattern),
    or the least-squares matching fails (see :func:`lsm`). ``search_px`` is a radius or (u, v) radii.
    """
    return match_any(ref_image, ref_px, [(image, predicted_px, affine, search_px, relief)], half_px, min_ncc,
                     max_ambiguity, weight_sigma_px)[1]


def match_any(ref_image, ref_px, searches, half_px, min_ncc=0.6, max_ambiguity=0.9, weight_sigma_px=None):
    """:func:`match` over several search areas (e.g. two framelets either side of a seam, each
    clamped to where the window lies whole): the best correlation peak wins, the second peak is
    the best of all the others. ``searches``: (image, predicted_px, affine, search_px[, relief])
    tuples (``relief`` as in :func:`lsm`, in that area's pixels). Returns (index of the search
    area used or −1, Match)."""
    best, seconds = None, []
    for k, (image, predicted_px, affine, search_px, *_) in enumerate(searches):
        tpl = predicted_template(ref_image, ref_px, affine, half_px)
        if not np.all(np.isfinite(tpl)):
            return -1, Match(False, "window leaves the reference scan")
        found = ncc_search(tpl, image, predicted_px, search_px)
        if found is None:
            continue
        if best is None or found[1] > best[1][1]:
            if best is not None:
                seconds.append(best[1][1])
            best = (k, found)
        else:
            seconds.append(found[1])
        seconds.append(found[2])
    if best is None:
        return -1, Match(False, "search area leaves the scan")
    k, (uv, peak, _) = best
    image, _, affine, _, *rest = searches[k]
    second = max(seconds) if seconds else -1.0
    return k, _refine(ref_image, ref_px, image, uv, peak, second, affine, half_px, min_ncc, max_ambiguity,
                      weight_sigma_px, rest[0] if rest else None)


def _refine(ref_image, ref_px, image, uv, peak, second, affine, half_px, min_ncc, max_ambiguity, weight_sigma_px=None,
            relief=None):
    if peak < min_ncc:
        return Match(False, f"correlation {peak:.2f} below {min_ncc:g}", ncc=peak, ncc_second=second)
    if second > max_ambiguity * peak:
        return Match(False, f"ambiguous: a second correlation peak {second:.2f} against {peak:.2f}",
                     ncc=peak, ncc_second=second)
    m = lsm(ref_image, ref_px, image, uv, affine, half_px, weight_sigma_px=weight_sigma_px, relief=relief)
    m.ncc, m.ncc_second = peak, second
    return m
