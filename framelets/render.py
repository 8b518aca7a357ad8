"""Rendered Lunar Orbiter framelet scans of one photograph: its film, read out and re-recorded.

Given the photograph's scene as arrays (a :class:`~framelets.scene.Ground` and a function giving
the rays of film points — both from the geometry half, :mod:`pipeline.synthetic.scene`, through
:func:`pipeline.synthetic.render.render_site`, ``lunarshape render``): the scene on the spacecraft film
(the ground ray-cast, :func:`framelets.scene.cast`), the sawteeth and the edge data of the film
format (``film.py``), then the readout into framelets and the 35 mm re-recording with the
degradations of a real scan: per-framelet magnification within ±0.5 %, small rotation, skew and
shift; gray-level non-linearity, banding along the sweep, the kinescope's scan-line structure, a
brightness ramp at the framelet's edges, blur, noise, dust and scratches; 8-bit PNG, one file per
framelet. ``scan_truth.json`` beside them holds the true pixel → photo transform of every framelet
and the true position of every sawtooth, gray-scale reference point and feature.

Marks are drawn with analytic anti-aliasing: the coverage of a pixel by a half-plane is a ramp of
the signed distance over the pixel's projected width (symmetric, so edges stay unbiased), and a
convex polygon's coverage is the least of its edges'.
"""
from dataclasses import dataclass, asdict, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from pipeline.io.progress import bar as progress_bar

from pipeline.io.files import atomic_write, write_json
from pipeline.io.progress import quiet
from framelets.edges import remap_points
from framelets.scene import cast

BACKGROUND = 0.03        # transmittance outside the format and the edge-data marks


@dataclass
class Degradation:
    """What the readout and the 35 mm re-recording do to a framelet (defaults: a typical scan)."""

    magnification_range: float = 0.005    # relative, uniform ±
    rotation_range_rad: float = 0.020     # uniform ±: real film lies 14–17 mrad askew to the scan lines (FINDINGS §1)
    skew_sigma: float = 3.0e-4
    shift_sigma_mm: float = 0.010         # registration error at spacecraft scale
    gamma_sigma: float = 0.05             # gray-level non-linearity: I^γ, γ ~ N(1, σ)
    banding: float = 0.03                 # slow gain variation along the sweep
    scanline: float = 0.04                # kinescope line structure, modulation depth
    scanline_period_px: float = 4.0
    edge_ramp: float = 0.10               # brightness loss at the framelet's long edges
    edge_ramp_mm: float = 0.15
    # Gaussian σ (px at 25 µm) along the sweep (columns: across the film) and along the scan line
    # (rows: along it): the real scan is soft across the film, sharp along it — edge rise 10–90 %
    # 14.4 µm against 7 µm at spacecraft scale on lo.crp.jpg (FINDINGS §1)
    blur_px: float = 1.6
    blur_along_px: float = 0.8
    noise: float = 0.010                  # additive Gaussian, fraction of full scale
    dash_level: float = 0.18              # the readout's dashed lines: +46…+49 DN (FINDINGS §4c)
    dust: int = 12                        # dark specks per framelet
    scratches: int = 2                    # thin bright lines along the sweep

    @classmethod
    def heavy(cls):
        """The documented worse setting for robustness tests: 5× noise, 3× banding, more dust."""
        return cls(noise=0.05, banding=0.09, scanline=0.08, blur_px=2.4, blur_along_px=1.2, dust=60, scratches=8,
                   gamma_sigma=0.12)


def halfplane_coverage(u, v, p0, p1):
    """Coverage of pixels (centres u, v) by the half-plane left of the directed line p0 → p1."""
    du, dv = p1[0] - p0[0], p1[1] - p0[1]
    L = np.hypot(du, dv)
    d = ((u - p0[0]) * dv - (v - p0[1]) * du) / L * -1.0      # > 0 on the left of p0 → p1
    w = (abs(du) + abs(dv)) / L
    return np.clip(0.5 + d / w, 0.0, 1.0)


def polygon_coverage(poly_px, shape, window_pad=2):
    """Coverage of a convex polygon (vertices in pixel coords, counter-clockwise in (u, v)) on its
    bounding window; returns (row slice, col slice, coverage) or None when off the image."""
    u0 = max(int(np.floor(poly_px[:, 0].min())) - window_pad, 0)
    u1 = min(int(np.ceil(poly_px[:, 0].max())) + window_pad, shape[1])
    v0 = max(int(np.floor(poly_px[:, 1].min())) - window_pad, 0)
    v1 = min(int(np.ceil(poly_px[:, 1].max())) + window_pad, shape[0])
    if u1 <= u0 or v1 <= v0:
        return None
    U, V = np.meshgrid(np.arange(u0, u1, dtype=float), np.arange(v0, v1, dtype=float))
    cov = np.ones(U.shape)
    n = len(poly_px)
    for i in range(n):
        cov = np.minimum(cov, halfplane_coverage(U, V, poly_px[i], poly_px[(i + 1) % n]))
    return slice(v0, v1), slice(u0, u1), cov


def _ccw(poly):
    a = np.asarray(poly, float)
    area = np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1])
    return a if area > 0 else a[::-1]


def _affine_inv(T):
    A, t = T[:, :2], T[:, 2]
    Ai = np.linalg.inv(A)
    return np.hstack([Ai, (-Ai @ t)[:, None]])


def _apply(T, pts):
    pts = np.asarray(pts, float)
    return pts @ T[:, :2].T + T[:, 2]


def true_transform(film, fr, rng, deg, scale):
    """The framelet's true pixel → photo affine: the nominal one perturbed about its centre."""
    T0 = film.framelet_transform(fr, scale)
    rows, cols = film.framelet_shape_px(scale)
    c = _apply(T0, [(cols - 1) / 2, (rows - 1) / 2])
    m = 1.0 + rng.uniform(-deg.magnification_range, deg.magnification_range)
    rot = rng.uniform(-deg.rotation_range_rad, deg.rotation_range_rad)
    skew = rng.normal(0, deg.skew_sigma)
    R = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    S = np.array([[1.0, skew], [0.0, 1.0]])
    P = R @ S / m                      # a larger magnification → fewer film mm per pixel
    shift = rng.normal(0, deg.shift_sigma_mm, 2)
    A = P @ T0[:, :2]
    t = P @ (T0[:, 2] - c) + c + shift
    return np.hstack([A, t[:, None]]), {"magnification": film.magnification * m, "rotation_rad": rot,
                                        "skew": skew, "shift_mm": shift.tolist()}


def _film_image(film, rays, ground, T, shape, units, b_range):
    """Transmittance of the spacecraft film over a framelet's pixels (before the readout).

    ``rays(a_mm, b_mm, r0_km)`` gives the rays' geometry at film points
    (:func:`pipeline.synthetic.scene.ray_geometry` of the photograph's camera, station and attitude)."""
    rows, cols = shape
    Ti = _affine_inv(T)
    # aperture: the format rectangle (clipped to what the framelet sees) and the notches
    # across the film the aperture ends at the frame edges the notches' corners lie on
    w, h = 2 * film.format_edge_a_mm, film.format_mm[1]
    cov = np.zeros(shape)
    rect = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    pieces = [rect]
    for i in range(len(film.sawteeth)):
        tri = film.tooth_polygon(i)
        if tri[0, 1] > b_range[1] + 1 or tri[2, 1] < b_range[0] - 1:
            continue
        tri = tri.copy()
        # overlap into the format so the union has no seam: extend the sides beyond the frame edge
        # along their own direction, so the visible sides keep their course (square and slanted)
        for i_ in (0, 2):
            leg = tri[i_] - tri[1]
            tri[i_] = tri[1] + leg * (1 + 0.05 / np.linalg.norm(leg))
        pieces.append(tri)
    # the rectangle is large: its coverage from its four half-planes over the whole framelet
    U, V = np.meshgrid(np.arange(cols, dtype=float), np.arange(rows, dtype=float))
    rp = _apply(Ti, rect)
    rp = _ccw(rp)
    cov = np.ones(shape)
    for i in range(4):
        cov = np.minimum(cov, halfplane_coverage(U, V, rp[i], rp[(i + 1) % 4]))
    del U, V
    for tri in pieces[1:]:
        r = polygon_coverage(_ccw(_apply(Ti, tri)), shape)
        if r is not None:
            rs, cs, c = r
            cov[rs, cs] = np.maximum(cov[rs, cs], c)
    # the scene where light passed the aperture: the rays' geometry on a coarse grid of pixels
    # (it is smooth), interpolated; the height iteration per pixel
    img = np.full(shape, BACKGROUND, np.float32)
    lit = cov > 0
    step = 8
    uc = np.arange(0, cols + step, step, dtype=float)
    vc = np.arange(0, rows + step, step, dtype=float)
    UC, VC = np.meshgrid(uc, vc)
    abc = _apply(T, np.stack([UC.ravel(), VC.ravel()], 1)).reshape(UC.shape + (2,))
    r0 = ground.median_radius_km
    gc = rays(abc[..., 0], abc[..., 1], r0)
    vv, uu = np.nonzero(lit)
    mu, mv = (uu / step).astype(np.float32), (vv / step).astype(np.float32)
    g = {}
    for key, arr in gc.items():
        ref = float(arr.mean())      # interpolate deviations, so float32 keeps millimetres
        g[key] = ref + remap_points(arr - ref, mu, mv).astype(np.float64)
    bright = cast(ground, g, r0)
    img[lit] = (BACKGROUND + (bright - BACKGROUND) * cov[lit]).astype(np.float32)
    # edge data: the wedges (their dark steps darker than the strip: drawn over it), then the bright
    # marks — bars, rectangles, 45° lines, the typeset numbers
    def put(poly_ab, level, replace=False):
        r = polygon_coverage(_ccw(_apply(Ti, poly_ab)), shape)
        if r is not None:
            rs, cs, c = r
            if replace:
                img[rs, cs] = (img[rs, cs] * (1 - c) + level * c).astype(np.float32)
            else:
                img[rs, cs] = np.maximum(img[rs, cs], BACKGROUND + (level - BACKGROUND) * c).astype(np.float32)

    def box(rect):
        a0, b0, a1, b1 = film.signed(rect)
        return [(a0, b0), (a1, b0), (a1, b1), (a0, b1)]

    for num, ub in units:
        for rect, t in film.wedge_steps(ub):
            put(box(rect), t, replace=True)
    marks = [m for _, ub in units for m in film.bars(ub)] + film.rectangles_in(b_range[0] - 0.3, b_range[1] + 0.3)
    for rect, t in marks:
        put(box(rect), t)
    for poly, t in film.diagonals_in(b_range[0] - 0.3, b_range[1] + 0.3):
        put(np.stack([film.edge_side * poly[:, 0], poly[:, 1]], 1), t)
    for num, ub in units:
        for digit, abs_a, (b0, b1) in film.glyph_boxes(num, ub):
            _draw_glyph(img, T, Ti, film, digit, abs_a, b0, b1)
    return img


#: the typeface the renderer prints the numbers in: OpenCV's Hershey complex (serifed), not one of
#: the fonts the number reader's templates are drawn from (framelets.realmarks_digits)
GLYPH_FONT = cv2.FONT_HERSHEY_COMPLEX
_GLYPH_OVER = 240                  # master glyphs rasterised this many px tall


@lru_cache(maxsize=None)
def _glyph_master(digit):
    """Digit ``digit`` rasterised ``_GLYPH_OVER`` px tall in :data:`GLYPH_FONT`, cropped to its ink (0..1)."""
    size = _GLYPH_OVER
    im = np.zeros((size * 2, size * 2), np.uint8)
    cv2.putText(im, str(digit), (size // 2, int(size * 1.5)), GLYPH_FONT, size / 22.0, 255,
                max(int(round(size * 0.14)), 1), cv2.LINE_AA)
    ys, xs = np.nonzero(im > 127)
    return im[ys.min():ys.max() + 1, xs.min():xs.max() + 1].astype(np.float32) / 255.0


def _draw_glyph(img, T, Ti, film, digit, abs_a, b0, b1):
    """Print one digit: its box ``digit_size_mm`` centred at |a| = ``abs_a`` over b₀…b₁, top toward +b,
    right side outward; the master glyph resampled through the framelet's transform (area-averaged)."""
    h, w = film.ed["digit_size_mm"]
    a_in, a_out = abs_a - w / 2, abs_a + w / 2
    corners = [(film.edge_side * a, b) for a in (a_in, a_out) for b in (b0, b1)]
    P = _apply(Ti, corners)
    rows, cols = img.shape
    u0, u1 = max(int(np.floor(P[:, 0].min())) - 1, 0), min(int(np.ceil(P[:, 0].max())) + 2, cols)
    v0, v1 = max(int(np.floor(P[:, 1].min())) - 1, 0), min(int(np.ceil(P[:, 1].max())) + 2, rows)
    if u1 <= u0 or v1 <= v0:
        return
    m = _glyph_master(digit)
    U, V = np.meshgrid(np.arange(u0, u1, dtype=float), np.arange(v0, v1, dtype=float))
    ab = _apply(T, np.stack([U.ravel(), V.ravel()], 1))
    out = (film.edge_side * ab[:, 0] - a_in) / w            # 0 at the glyph's left (inner) side
    up = (ab[:, 1] - b0) / (b1 - b0)                        # 0 at its foot
    px_mm = np.hypot(*T[:, 0])
    # the master, blurred to the pixel's footprint, sampled at the pixel centres
    sig = 0.5 * px_mm / h * m.shape[0]
    mb = cv2.GaussianBlur(m, (0, 0), sig) if sig > 0.5 else m
    c = remap_points(mb, out * (m.shape[1] - 1), (1 - up) * (m.shape[0] - 1))
    c = np.where((out >= 0) & (out <= 1) & (up >= 0) & (up <= 1), c, 0.0).reshape(U.shape)
    level = film.ed["mark_level"]
    img[v0:v1, u0:u1] = np.maximum(img[v0:v1, u0:u1], BACKGROUND + (level - BACKGROUND) * c).astype(np.float32)


def degrade(img, rng, deg, film, scale, info=None):
    """The readout and 35 mm re-recording: non-linearity, banding, scan lines, ramp, blur, noise, dust.

    ``info`` (a dict) receives the drawn ``gamma``, for the truth."""
    rows, cols = img.shape
    gamma = max(0.5, rng.normal(1.0, deg.gamma_sigma))
    if info is not None:
        info["gamma"] = float(gamma)
    out = np.clip(img, 0, 1) ** np.float32(gamma)
    band = 1 + deg.banding * cv2.resize(rng.normal(0, 1, (1, max(2, cols // 600))).astype(np.float32),
                                        (cols, 1), interpolation=cv2.INTER_CUBIC)
    lines = 1 - deg.scanline * 0.5 * (1 + np.cos(2 * np.pi * np.arange(cols) / (deg.scanline_period_px * scale)
                                                  + rng.uniform(0, 2 * np.pi)))
    px = film.scan_pixel_mm / film.magnification / scale
    v_mm = (np.arange(rows) - (rows - 1) / 2) * px
    half = film.scan_length_mm / 2
    ramp = 1 - deg.edge_ramp * np.clip((np.abs(v_mm) - (half - deg.edge_ramp_mm)) / deg.edge_ramp_mm, 0, 1)
    out = out * band * lines[None, :].astype(np.float32) * ramp[:, None].astype(np.float32)
    if deg.dash_level > 0 and film.dashes:
        out += deg.dash_level * readout_dashes(film, scale, rows, cols)
    if deg.blur_px > 0 or deg.blur_along_px > 0:
        f = scale if scale < 1 else 1.0
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=max(deg.blur_px * f, 1e-3), sigmaY=max(deg.blur_along_px * f, 1e-3))
    out = out + rng.normal(0, deg.noise, out.shape).astype(np.float32)
    for _ in range(deg.dust):
        c = (int(rng.uniform(0, cols)), int(rng.uniform(0, rows)))
        ax = (max(1, int(rng.uniform(2, 12) * scale)), max(1, int(rng.uniform(2, 8) * scale)))
        cv2.ellipse(out, c, ax, rng.uniform(0, 180), 0, 360, float(rng.uniform(0.0, 0.1)), -1)
    for _ in range(deg.scratches):
        v = int(rng.uniform(0, rows))
        cv2.line(out, (0, v), (cols - 1, v + int(rng.normal(0, 3))), float(rng.uniform(0.6, 0.9)), 1)
    return np.clip(np.round(out * 255), 0, 255).astype(np.uint8)


def readout_dashes(film, scale, rows, cols):
    """Coverage (rows, cols) of the readout's two dashed lines: rows ``dash_rows_px``, ``dash_width_mm``
    wide, dashes of ``dash_duty`` × ``dash_period_mm`` along the sweep (area-exact per pixel)."""
    d = film.dashes
    px = film.scan_pixel_mm / film.magnification / scale
    r = np.arange(rows, dtype=float)
    half = 0.5 * d["width_mm"] / px
    across = np.zeros(rows)
    for v in film.dash_rows_px(scale):
        across += np.clip(np.minimum(r + 0.5, v + half) - np.maximum(r - 0.5, v - half), 0.0, 1.0)
    # along the sweep: the fraction of each pixel [u, u+1) lit by dashes [kP, kP + duty·P)
    P, on = d["period_mm"] / px, d["duty"] * d["period_mm"] / px
    lit = lambda x: np.floor(x / P) * on + np.minimum(np.mod(x, P), on)       # lit length in [0, x)
    u = np.arange(cols + 1, dtype=float)
    along = np.diff(lit(u))
    return (across[:, None] * along[None, :]).astype(np.float32)


@dataclass
class RenderOptions:
    scale: float = 1.0           # 1: 25 µm per pixel at 35 mm scale; < 1 for small fixtures
    seed: int = 1
    degradation: Degradation = field(default_factory=Degradation)
    sun_elevation_deg: float = 18.0
    ground_step_m: float = 15.0
    progress: bool = True


def render_film(film, pid, camera_name, ground, rays, features, options, out_dir):
    """Render one photograph's framelets into ``out_dir`` (PNG per framelet, ``scan_truth.json``).

    Parameters
    ----------
    film : FilmFormat;  pid : photo id (seeds the film's random stream with ``options.seed``);
    camera_name : recorded in the truth;  ground : :class:`~framelets.scene.Ground`;
    rays : function (a_mm, b_mm, r0_km) → ray geometry (:func:`pipeline.synthetic.scene.ray_geometry`);
    features : (ids, a_mm, b_mm, on_format) — the true positions of the features on the film
    (distortion applied), for the truth;  options : RenderOptions;  out_dir : Path.
    """
    f_ids, fa, fb, ok = features
    rng = np.random.default_rng([options.seed, *pid.encode(), 7])   # distinct for every photo id
    # the ground's texture belongs to the site (its crater seed), not to the photograph; the draw
    # that once seeded it is kept so that the film's random stream (edge data, framelet
    # transforms, degradation) stays what it was
    rng.integers(2 ** 31)
    # where the photograph lies on the edge-data master
    first_number = int(rng.integers(0, 1000))
    offset = -float(rng.uniform(0, film.ed["unit_pitch_mm"])) + film.first_framelet_b_mm
    shape = film.framelet_shape_px(options.scale)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fr_truth = []
    for fr in progress_bar(film.framelets(), desc=f"render {pid}", unit="framelet", leave=False,
                   disable=not options.progress or quiet()):
        T, pert = true_transform(film, fr, rng, options.degradation, options.scale)
        b_range = (fr.b_start_mm - film.margin_mm, fr.b_start_mm + film.scan_length_mm + film.margin_mm)
        units = film.units_in(b_range[0] - film.ed["unit_pitch_mm"], b_range[1], offset, first_number)
        img = _film_image(film, rays, ground, T, shape, units, b_range)
        tone = {}
        scan = degrade(img, rng, options.degradation, film, options.scale, tone)
        ok_png, buf = cv2.imencode(".png", scan)
        name = f"framelet_{fr.index + 1:02d}.png"
        atomic_write(out_dir / name, buf.tobytes())
        Ti = _affine_inv(T)
        marks = {"sawteeth": [], "reference_points": [], "features": []}
        for n, corner, a, b in film.corner_table():
            u, vv = _apply(Ti, [a, b])
            if 0 <= u < shape[1] and 0 <= vv < shape[0]:
                marks["sawteeth"].append({"number": n, "corner": corner, "a_mm": a, "b_mm": b, "u_px": u, "v_px": vv})
        for num, ub in units:
            a, b = film.reference_point(ub)
            u, vv = _apply(Ti, [a, b])
            if 0 <= u < shape[1] and 0 <= vv < shape[0]:
                marks["reference_points"].append({"number": num, "a_mm": a, "b_mm": b, "u_px": u, "v_px": vv})
        for i in np.flatnonzero(ok):
            u, vv = _apply(Ti, [fa[i], fb[i]])
            if 0 <= u < shape[1] and 0 <= vv < shape[0]:
                marks["features"].append({"feature_id": f_ids[i], "a_mm": float(fa[i]), "b_mm": float(fb[i]),
                                          "u_px": float(u), "v_px": float(vv)})
        fr_truth.append({"file": name, "index": fr.index, "direction": fr.direction, "subframe": fr.subframe, **tone,
                         "pixel_to_photo": T.tolist(), **pert, **marks})
    doc = {"photo": pid, "camera": camera_name, "scale": options.scale, "shape_px": list(shape), "edge_data_first_number": first_number,
           "edge_data_offset_mm": offset, "degradation": asdict(options.degradation), "framelets": fr_truth}
    write_json(out_dir / "scan_truth.json", doc)
    return out_dir
