"""Reduce the framelet scans of one photograph to photographic coordinates.

For every framelet: read and check the file, recognise its sweep direction, find the format edges
(a first map of pixels to film), the gray scales (sub-pixel reference points, numbers, levels) and
the sawteeth (sub-pixel apexes). Then one least-squares adjustment over all marks of all framelets
solves each framelet's transform — magnification, rotation, skew and shift, the model of the
35 mm re-recording — together with where the photograph lies on the edge-data master (the b of the
gray scales, common to the photograph), with tie points between neighbours from their overlap;
each kind of observation (sawteeth, gray-scale references, format edges, ties) is weighted by its
own σ, estimated from its residuals (variance components), and the parameters' covariance is kept
(:meth:`PhotoReduction.film_factor`). Residuals of every mark are reported. Problems (a missing,
unreadable or blank framelet; an unread number; a framelet out of order) are reported and the rest
is processed.

Measured on a rendered 20-photograph site at 25 µm (bench/film_accuracy.py): sawtooth apexes
0.06 px RMS, gray-scale references 0.04 px, test-point photo coordinates 0.13 µm RMS,
magnification 3·10⁻⁶.

References
----------
Jones 1969, "Film reading procedures" and "Lunar Orbiter photographic data characteristics".
"""
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from pipeline.errors import InputError
from .detect import FrameletMarks, carry_cut_off, find_gray_scales, find_teeth, load_scan, _px_per_mm
from .edges import fit_edge
from .tone import fit_tone

log = logging.getLogger("lunarshape.framelets")
FRAMELET_NAME = re.compile(r"framelet_(\d+)\.(png|tif|tiff)$", re.I)


@dataclass
class FrameletSolution:
    index: int
    file: str
    direction: int
    shape: tuple
    params: np.ndarray            # x, y, skew, t_a, t_b
    centre_px: np.ndarray         # canonical pixel about which the map is written
    marks: FrameletMarks = None

    def matrix(self):
        x, y, sk, ta, tb = self.params
        return np.array([[x, sk * x - y], [y, sk * y + x]]), np.array([ta, tb])

    def canonical_to_photo(self, p):
        A, t = self.matrix()
        return (np.asarray(p, float) - self.centre_px) @ A.T + t

    def canonical(self, p):
        """The file's own pixels → canonical pixels (columns toward +a)."""
        p = np.asarray(p, float).copy()
        if self.direction < 0:
            p[..., 0] = self.shape[1] - 1 - p[..., 0]
        return p

    def file_to_photo(self, p):
        return self.canonical_to_photo(self.canonical(p))

    def pixel_to_photo_affine(self):
        """2×3 affine from the file's own pixel (u, v) to photo (a, b) mm."""
        A, t = self.matrix()
        F = np.eye(2)
        off = np.zeros(2)
        if self.direction < 0:
            F = np.diag([-1.0, 1.0])
            off = np.array([self.shape[1] - 1, 0.0])
        L = A @ F
        return np.hstack([L, (A @ (off - self.centre_px) + t)[:, None]])

    def magnification(self, film, scale):
        x, y = self.params[:2]
        return film.scan_pixel_mm / scale / np.hypot(x, y)

    def photo_jacobian(self, p):
        """∂(a, b)/∂(x, y, skew, t_a, t_b) of file pixels ``p`` (…, 2): shape (…, 2, 5)."""
        d = self.canonical(p) - self.centre_px
        shape = d.shape[:-1]
        d = d.reshape(-1, 2)
        _, _, Ja, Jb = affine_point(np.broadcast_to(self.params, (len(d), 5)), d)
        return np.stack([Ja, Jb], -2).reshape(shape + (2, 5))


def affine_point(P, d):
    """The re-recording's affine model of a framelet and its derivatives, vectorised.

    ``P`` (n, 5): (x, y, skew, t_a, t_b) per point; ``d`` (n, 2): canonical pixels about the
    framelet's centre. Returns a, b (n,) mm and ∂a/∂P, ∂b/∂P (n, 5):
    a = x·d₀ + (skew·x − y)·d₁ + t_a, b = y·d₀ + (skew·y + x)·d₁ + t_b (:meth:`FrameletSolution.matrix`).
    """
    x, y, sk, t_a, t_b = np.asarray(P, float).T
    pa = x * d[:, 0] + (sk * x - y) * d[:, 1] + t_a
    pb = y * d[:, 0] + (sk * y + x) * d[:, 1] + t_b
    one, zero = np.ones_like(x), np.zeros_like(x)
    Ja = np.stack([d[:, 0] + sk * d[:, 1], -d[:, 1], x * d[:, 1], one, zero], 1)
    Jb = np.stack([d[:, 1], d[:, 0] + sk * d[:, 1], y * d[:, 1], zero, one], 1)
    return pa, pb, Ja, Jb


@dataclass
class PhotoReduction:
    photo_dir: Path
    framelets: list               # FrameletSolution per framelet that was reduced
    problems: list = field(default_factory=list)     # dicts: file, problem
    marks: list = field(default_factory=list)        # dicts per mark with residuals
    edge_offset_mm: float = float("nan")
    rms_um: float = float("nan")
    n_ties: int = 0
    # covariance (mm², per parameter) of every framelet's (x, y, skew, t_a, t_b), framelet after
    # framelet in the order of ``framelets``, then the edge-data offset: from the adjustment
    covariance: np.ndarray = None
    sigma0: float = float("nan")      # unit-weight σ of the adjustment's normalised residuals
    sigma_um: dict = field(default_factory=dict)   # σ of each kind of observation, estimated

    def reading_covariance(self, framelet_index, u_px, v_px):
        """Covariance (mm²) of the photo coordinates of readings on one framelet, from the errors
        of its adjusted transform: shape (n, 2, 2) for n readings (u_px, v_px arrays).

        Readings on one framelet share these errors, and framelets of one photograph share them
        through the adjustment: :meth:`film_factor` gives the whole correlated part.
        """
        F, C = self.film_factor([(framelet_index, u_px, v_px)])
        J = F.reshape(-1, 2, F.shape[1])
        return np.einsum("nip,pq,njq->nij", J, C, J)

    def film_factor(self, readings):
        """The film reduction's share of the readings' covariance as a factor F C Fᵀ.

        ``readings``: (framelet index, u_px array, v_px array) groups; returns F of shape
        (2 · n readings, n parameters) — rows a, b per reading, in the order given — and C.
        """
        pos = {f.index: j for j, f in enumerate(self.framelets)}
        blocks = []
        n_par = self.covariance.shape[0]
        for fi, u, v in readings:
            j = pos[fi]
            Jr = self.framelets[j].photo_jacobian(np.stack([np.atleast_1d(u), np.atleast_1d(v)], -1))
            F = np.zeros((Jr.shape[0], 2, n_par))
            F[:, :, 5 * j:5 * j + 5] = Jr
            blocks.append(F.reshape(-1, n_par))
        return np.vstack(blocks) if blocks else np.zeros((0, n_par)), self.covariance

    def to_photo(self, framelet_index, u_px, v_px):
        """Photographic coordinates (mm) of a reading on a framelet (its file's own pixels)."""
        for f in self.framelets:
            if f.index == framelet_index:
                return f.file_to_photo(np.stack([np.asarray(u_px, float), np.asarray(v_px, float)], -1))
        raise KeyError(f"framelet {framelet_index + 1} was not reduced")


def _format_edges(img, film, scale):
    """Direction of the sweep and the two format edges (a = ∓27.5 mm) in the *file's* columns.

    Only rows between the notches are used: first the median over all rows places the edges
    roughly, then the rows where both sides are dark just outside the edges (no notch there) are
    kept. The format sits asymmetrically in the sweep (the edge data lies beyond one side), so the
    distances of its edges from the image's ends tell the direction.
    """
    k = _px_per_mm(film, scale)
    rows, cols = img.shape
    v = np.arange(2, rows - 3, 4, dtype=float)     # every 4th row is plenty for a first look
    sub = img[::8, ::8]                             # levels from a subsample (16 M pixels at full scale)
    lo_level, mid_level = np.percentile(sub, 2), np.median(sub)
    for _pass in range(2):
        found = _edges_from_rows(img, film, k, v)
        if found is None:
            return None
        uL, uR = found
        off = 0.25 * k       # just outside the format, inside the notches' reach
        outside = np.minimum(img[:, max(int(uL - off), 0)], img[:, min(int(uR + off), cols - 1)])
        inside = np.median(img[:, [min(int(uL + off), cols - 1), max(int(uR - off), 0)]], axis=1)
        mid = lo_level + 0.5 * (mid_level - lo_level)
        dark = (outside < mid) & (inside > mid)      # a notch-free row that is inside the format
        clear = np.convolve(dark.astype(float), np.ones(5) / 5, mode="same") > 0.99
        if clear.sum() < 5:
            return None
        v = np.flatnonzero(clear).astype(float)
    lo_gap, hi_gap = film.format_edge_a_mm + film.sweep_a_mm[0], film.sweep_a_mm[1] - film.format_edge_a_mm
    d_left, d_right = uL / k, (cols - uR) / k
    forward = abs(d_left - lo_gap) + abs(d_right - hi_gap) < abs(d_left - hi_gap) + abs(d_right - lo_gap)
    direction = 1 if forward else -1
    frac = v / (rows - 1)
    lines = []
    for u in (uL, uR):
        lines.append(fit_edge(img, (u, 0.0), (u, rows - 1.0), half_width_px=max(4.0, 0.1 * k),
                              positions=frac, end_margin=0.0))
    return direction, lines


def _refit_format_edges(img, film, scale, approx, lines, margin_mm=0.05):
    """The two long format edges fitted on the rows clear of their own side's notches.

    The first fit takes rows where both sides look dark just outside the format; near a notch's
    base its leg runs off at 45° within the profiles' reach and tilts the line by mrad. Here the
    notches' rows come from the tooth table through the first map (``approx``), widened by
    ``margin_mm`` for its error. A side with too few clear rows keeps its first fit.
    """
    k = _px_per_mm(film, scale)
    rows = img.shape[0]
    v = np.arange(2.0, rows - 2.0)
    d = film.tooth_depth_mm + margin_mm
    out = []
    for side, line in zip((-1.0, 1.0), lines):
        teeth = film.sawteeth[np.sign(film.sawteeth[:, 1]) == side]
        a_edge = side * film.format_edge_a_mm
        lo = np.array([approx(a_edge, b - d)[1] for b in teeth[:, 2]])
        hi = np.array([approx(a_edge, b + d)[1] for b in teeth[:, 2]])
        notch = ((v[:, None] >= lo[None, :]) & (v[:, None] <= hi[None, :])).any(1)
        if (~notch).sum() < max(20, 0.05 * k):
            out.append(line)
            continue
        def refit(start, hw_mm):
            return fit_edge(img, (start.u_at(0.0), 0.0), (start.u_at(rows - 1.0), rows - 1.0),
                            half_width_px=max(4.0, hw_mm * k), positions=v[~notch] / (rows - 1), end_margin=0.0)
        # profiles of ±0.1 mm about the first fit; and, for when that sits ~0.15 mm outside (notches
        # in most rows: the high-resolution format at coarse scans), ±0.2 mm first, then ±0.1 mm
        # about that: the wide search alone reaches into the scene. The straighter is kept; a close
        # fit as straight as a clean edge (≤ 0.3 px) needs no wide search.
        fits = [refit(line, 0.1)]
        wide = refit(line, 0.2) if fits[0] is None or fits[0].rms_px > 0.3 else None
        if wide is not None:
            fits.append(refit(wide, 0.1))
        fits = [f for f in fits if f is not None]
        out.append(min(fits, key=lambda f: f.rms_px) if fits else line)
    return tuple(out)


def _edges_from_rows(img, film, k, v):
    rows, cols = img.shape
    rows_used = np.round(v).astype(int)
    rows_used = rows_used[np.linspace(0, rows_used.size - 1, min(rows_used.size, 40)).astype(int)]
    prof = np.median(img[rows_used], axis=0)
    prof = np.convolve(prof, np.ones(3) / 3, mode="same")
    dark = np.percentile(prof, 3)
    bright = np.median(prof[cols // 4:3 * cols // 4])
    # the platen beyond the format is darker than any terrain the median over rows leaves: a low
    # threshold, so that a broad shadow inside the format is not taken for the gap
    is_dark = prof < dark + 0.2 * (bright - dark)
    run = int(0.5 * k)
    # from the centre outward, the first column that starts a dark run of 0.5 mm is past the edge
    dark_ahead = np.convolve(is_dark.astype(float), np.ones(run), mode="full")[run - 1:] >= 0.9 * run
    dark_behind = np.convolve(is_dark.astype(float), np.ones(run), mode="full")[:cols] >= 0.9 * run
    # candidates: bright → dark-run (right edge) and dark-run → bright (left edge); a long shadow in
    # the scene can mimic the dark gap, so take the pair 2 × 27.5 mm apart
    starts = np.flatnonzero(dark_ahead[1:] & ~is_dark[:-1]) + 1
    ends = np.flatnonzero(dark_behind[:-1] & ~is_dark[1:])
    if starts.size == 0 or ends.size == 0:
        return None
    sep = 2 * film.format_edge_a_mm * k
    cand = np.abs((starts[None, :] - 0.5) - (ends[:, None] + 0.5) - sep)
    i, j = np.unravel_index(np.argmin(cand), cand.shape)
    if cand[i, j] > 0.02 * sep:
        return None
    return ends[i] + 0.5, starts[j] - 0.5


def detect_framelet(path, index, film, scale, position=None):
    """Marks of one framelet file; ``position`` (0-based) is where on the film it lies, when its
    numbers say so, else its index."""
    img = load_scan(path, film, scale)
    found = _format_edges(img, film, scale)
    if found is None or None in found[1]:
        raise InputError(path, "format edges not found: is this a framelet of this camera?")
    direction, (left, right) = found
    cols = img.shape[1]
    if direction < 0:
        img = cv2.flip(img, 1)
        left, right = right, left
        for line in (left, right):       # mirrored: the point and the course
            line.point = np.array([cols - 1 - line.point[0], line.point[1]])
            line.direction = np.array([-line.direction[0], line.direction[1]])
    expected = film.framelets()[index].direction
    marks = FrameletMarks(str(path), index, direction, img.shape)
    if direction != expected:
        marks.notes.append(f"swept toward {'+' if direction > 0 else '−'}a, expected "
                           f"{'+' if expected > 0 else '−'}a for framelet {index + 1}: direction taken from the scan")
    v0 = (img.shape[0] - 1) / 2
    pos = index if position is None else position
    marks.index = pos
    b_mid = film.first_framelet_b_mm + pos * film.framelet_pitch_mm + film.scan_length_mm / 2

    def first_map(left, right):
        """Film (a, b) → canonical pixels, from the format edges and the framelet's place."""
        uL, uR = left.u_at(v0), right.u_at(v0)
        kk = (uR - uL) / (2 * film.format_edge_a_mm)
        return lambda a, b: np.array([(uL + uR) / 2 + a * kk, v0 + (b - b_mid) * kk])

    # with rows and b now related, the format edges again on rows clear of each side's notches
    left, right = _refit_format_edges(img, film, scale, first_map(left, right), (left, right))
    marks.format_edges = (left, right)
    approx = first_map(left, right)
    marks.gray_scales = find_gray_scales(img, film, scale, lambda a: approx(a, b_mid)[0])
    if marks.gray_scales:
        marks.tone = fit_tone([g.step_levels for g in marks.gray_scales], film.ed["gray_steps"])
    # +b in the image: the long format edges' common course (both run along b)
    e_b = sum(l.n * l.direction * np.sign(l.direction[1]) for l in (left, right))
    marks.teeth = find_teeth(img, film, scale, approx, b_axis_px=e_b,
                             edge_width_px=min(left.width_px, right.width_px))
    # keep only the overlap strips (rows of the scan line's ends) for the registration with the
    # neighbours, so that no more than this framelet is held at full resolution
    k = _px_per_mm(film, scale)
    band = int(np.ceil((film.margin_mm + 1.6 * (film.scan_length_mm - film.framelet_pitch_mm)) * k))
    q = lambda x: np.round(x * 255).astype(np.uint8)   # 8 bits, as scanned: a quarter of the memory
    # with each row's mean: the re-recording dims each framelet toward its long edges — in the
    # overlap, opposite ways in the two — which would shift the correlation peak across the strip;
    # patches are divided by their rows' means (the scene's are the same in both)
    means = lambda x: np.maximum(x.mean(1, dtype=np.float64) * 255, 1.0).astype(np.float32)
    marks.strips = {"low": (0, q(img[:band]), means(img[:band])),
                    "high": (img.shape[0] - band, q(img[-band:]), means(img[-band:]))}
    return marks, approx


def reduce_photo(photo_dir, film, scale=1.0, progress=True):
    """Reduce every framelet scan in ``photo_dir``; returns a :class:`PhotoReduction`."""
    from tqdm import tqdm
    photo_dir = Path(photo_dir)
    files = {}
    for p in sorted(photo_dir.iterdir()):
        m = FRAMELET_NAME.search(p.name)
        if m:
            files[int(m.group(1)) - 1] = p
    if not files:
        raise InputError(photo_dir, "no framelet_NN.png files")
    problems, detected = [], {}
    for i in range(film.n_framelets):
        if i not in files:
            problems.append({"file": f"framelet_{i + 1:02d}", "problem": "missing: its area is masked in the composite"})
    for i, p in tqdm(sorted(files.items()), desc=f"framelets {photo_dir.name}", unit="framelet", leave=False,
                     disable=not progress):
        try:
            marks, approx = detect_framelet(p, i, film, scale)
        except InputError as e:
            problems.append({"file": p.name, "problem": str(e)})
            continue
        for n in marks.notes:
            problems.append({"file": p.name, "problem": n})
        detected[i] = (marks, approx)
    moved = framelet_positions(detected, film)
    for i, pos in moved.items():
        marks, _ = detected[i]
        problems.append({"file": Path(marks.path).name,
                         "problem": f"out of order: its gray-scale numbers place it at framelet {pos + 1}, "
                                    f"not {i + 1}; reduced as framelet {pos + 1}"})
        detected[i] = detect_framelet(Path(marks.path), i, film, scale, position=pos)
    problems += check_numbers(detected, film, scale)
    for i, (marks, _) in sorted(detected.items()):
        for g in marks.gray_scales:
            if not g.number_ok:
                problems.append({"file": Path(marks.path).name, "problem": g.note})
    red = adjust(photo_dir, detected, film, scale)
    red.problems = problems + red.problems
    return red


def _number_offsets(detected, film):
    """For every read number: (framelet key, gray scale, b/pitch − number) from the first map."""
    rows = []
    pitch = film.ed["unit_pitch_mm"]
    for i, (m, approx) in sorted(detected.items()):
        A = np.stack([approx(1.0, 0.0) - approx(0.0, 0.0), approx(0.0, 1.0) - approx(0.0, 0.0)], 1)
        Ai = np.linalg.inv(A)
        for g in m.gray_scales:
            if g.number_ok:
                a, b = Ai @ (g.reference_px - approx(0.0, 0.0))
                rows.append((i, g, b / pitch - g.number))
    return rows


def framelet_positions(detected, film):
    """Framelets whose numbers all say they lie elsewhere: {file index: position}."""
    rows = _number_offsets(detected, film)
    if len(rows) < 4:
        return {}
    base = np.median(np.mod([r[2] for r in rows], 1000))
    per_unit = film.ed["unit_pitch_mm"] / film.framelet_pitch_mm
    out = {}
    for i in sorted({r[0] for r in rows}):
        d = np.array([(r[2] - base + 500) % 1000 - 500 for r in rows if r[0] == i])
        shift = -np.median(d) * per_unit          # framelets
        # two numbers at least, agreeing, a whole number of framelets off, to a place on the film
        if (d.size >= 2 and np.all(np.abs(d) > 0.4) and np.ptp(d) < 0.4 and abs(shift - round(shift)) < 0.2
                and round(shift) and 0 <= i + round(shift) < film.n_framelets):
            out[i] = int(i + round(shift))
    return out


def check_numbers(detected, film, scale=1.0):
    """Every number must fit the running count implied by its position along the film.

    The first map of each framelet places its gray scales in b (from the framelet's index); b/pitch
    minus the number is then the same for the whole photograph. A number off that by more than
    0.4 of a unit is a misread (flagged, left out of the adjustment, never used); a framelet whose
    numbers are all off by the same whole amount is out of order.
    """
    out = []
    rows = [(detected[i][0], g, c) for i, g, c in _number_offsets(detected, film)]
    if len(rows) < 2:
        return out
    c = np.array([r[2] for r in rows])
    base = np.median(np.mod(c, 1000))
    # a tentative reading (one unclear segment) is accepted only where the sequence confirms it
    pitch = film.ed["unit_pitch_mm"]
    for i, (m, approx) in sorted(detected.items()):
        A = np.stack([approx(1.0, 0.0) - approx(0.0, 0.0), approx(0.0, 1.0) - approx(0.0, 0.0)], 1)
        for g in m.gray_scales:
            if not g.number_ok and g.tentative:
                a, b = np.linalg.solve(A, g.reference_px - approx(0.0, 0.0))
                fits = [n for n in g.tentative if abs((b / pitch - n - base + 500) % 1000 - 500) <= 0.4]
                if len(fits) == 1:
                    g.number, g.number_ok = fits[0], True
                    g.note = f"number {fits[0]:03d} read with one segment unclear, confirmed by the sequence"
                    carry_cut_off(m.gray_scales, film, scale)
                else:
                    g.note += f"; of the numerals one segment away ({', '.join(f'{n:03d}' for n in g.tentative)}) " \
                              f"{'none fits' if not fits else 'several fit'} the sequence"
    for m, g, ci in rows:
        d = (ci - base + 500) % 1000 - 500
        if abs(d) > 0.4:
            g.number_ok = False
            g.note = (f"number {g.number:03d} read, but its position says {int(round(g.number + d)) % 1000:03d}: "
                      "misread or framelet out of order; not used")
            out.append({"file": Path(m.path).name, "problem": g.note})
    return out


def _patch(strip, mean, r_lo, r_hi, c_lo, c_hi):
    """Rows r_lo:r_hi, columns c_lo:c_hi of an overlap strip, divided by the rows' means (empty
    when it starts off the strip)."""
    if r_lo < 0 or c_lo < 0:
        return np.zeros((0, 0), np.float32)
    return strip[r_lo:r_hi, c_lo:c_hi].astype(np.float32) / mean[r_lo:r_hi, None]


def overlap_ties(sols, film, scale, n=16, half=12, search_u=4, search_v=3):
    """Tie points between neighbouring framelets, from their common 0.14 mm of scan line.

    Patches of the later framelet's low rows are found in the earlier one's high rows by normalised
    cross-correlation (cv2.matchTemplate) with a parabolic sub-pixel peak; each match is a tie point.
    """
    by_pos = {f.index: j for j, f in enumerate(sols)}
    out = []
    for j, f in enumerate(sols):
        j2 = by_pos.get(f.index + 1)
        if j2 is None:
            continue
        g = sols[j2]
        r0, hi, hi_mean = f.marks.strips["high"]
        _, lo, lo_mean = g.marks.strips["low"]
        A2, t2 = g.matrix()
        A2i = np.linalg.inv(A2)
        b_lo = film.first_framelet_b_mm + g.index * film.framelet_pitch_mm
        b_hi = film.first_framelet_b_mm + f.index * film.framelet_pitch_mm + film.scan_length_mm
        b_mid = (b_lo + b_hi) / 2
        for a in np.linspace(-film.format_edge_a_mm + 1.5, film.format_edge_a_mm - 1.5, n):
            q = A2i @ (np.array([a, b_mid]) - t2) + g.centre_px           # in g (canonical)
            p = np.linalg.solve(f.matrix()[0], np.array([a, b_mid]) - f.matrix()[1]) + f.centre_px
            qi, pi = np.round(q).astype(int), np.round(p).astype(int)
            h = max(2, int((b_hi - b_lo) * _px_per_mm(film, scale) / 2) - 1)
            tpl = _patch(lo, lo_mean, qi[1] - h, qi[1] + h + 1, qi[0] - half, qi[0] + half + 1)
            rr = pi[1] - r0
            win = _patch(hi, hi_mean, rr - h - search_v, rr + h + search_v + 1, pi[0] - half - search_u,
                        pi[0] + half + search_u + 1)
            if (tpl.shape != (2 * h + 1, 2 * half + 1) or win.shape != (2 * h + 2 * search_v + 1, 2 * half + 2 * search_u + 1)
                    or tpl.std() < 0.01 or rr - h - search_v < 0):
                continue
            cc = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
            y, x = np.unravel_index(np.argmax(cc), cc.shape)
            if cc[y, x] < 0.8 or not (0 < y < cc.shape[0] - 1 and 0 < x < cc.shape[1] - 1):
                continue
            dx = 0.5 * (cc[y, x - 1] - cc[y, x + 1]) / (cc[y, x - 1] - 2 * cc[y, x] + cc[y, x + 1])
            dy = 0.5 * (cc[y - 1, x] - cc[y + 1, x]) / (cc[y - 1, x] - 2 * cc[y, x] + cc[y + 1, x])
            # the template's centre q in g matches this point of f (canonical pixels)
            pf = np.array([pi[0] - half - search_u + x + dx + half, r0 + rr - h - search_v + y + dy + h])
            qg = np.array([qi[0], qi[1]], float)
            out.append(("tie", j, 0, pf, np.nan, (j2, qg)))
    return out


def adjust(photo_dir, detected, film, scale, _check_jacobian=None):
    """Least squares over all marks: each framelet's (x, y, skew, t_a, t_b) and the edge-data offset."""
    e = film.ed
    s = film.edge_side
    pitch = e["unit_pitch_mm"]
    sols, obs = [], []
    # unwrap the numbers into one running count along the photograph
    nums = [(i, g) for i, (m, _) in sorted(detected.items()) for g in m.gray_scales if g.number_ok]
    if nums:
        ref = np.median([g.number for _, g in nums])
    for i, (marks, approx) in sorted(detected.items()):
        c = np.array([(marks.shape[1] - 1) / 2, (marks.shape[0] - 1) / 2])
        # initial transform from the first map (approx): invert its linear part
        p0, p1, p2 = approx(0.0, 0.0), approx(1.0, 0.0), approx(0.0, 1.0)
        A = np.linalg.inv(np.stack([p1 - p0, p2 - p0], 1))
        t = A @ (c - p0)
        x0 = np.array([A[0, 0], A[1, 0], 0.0, t[0], t[1]])
        sol = FrameletSolution(marks.index, Path(marks.path).name, marks.direction, marks.shape, x0, c, marks)
        sols.append(sol)
        for tooth in marks.teeth:
            row = film.sawteeth[film.sawteeth[:, 0] == tooth.number][0]
            obs.append(("tooth", len(sols) - 1, tooth.number, tooth.apex_px, row[1], row[2]))
        for g in marks.gray_scales:
            if g.number_ok:
                n = g.number + 1000 * np.round((ref - g.number) / 1000)
                obs.append(("ref", len(sols) - 1, int(g.number), g.reference_px, s * e["gray_a_mm"], float(n)))
        # the format edges are platen edges at a = ∓27.5 mm: two points of each fitted line, a only
        for line, a_edge in zip(marks.format_edges, (-film.format_edge_a_mm, film.format_edge_a_mm)):
            for vv in (0.15 * marks.shape[0], 0.85 * marks.shape[0]):
                obs.append(("edge", len(sols) - 1, 0, np.array([line.u_at(vv), vv]), a_edge, np.nan))
    if not sols:
        raise InputError(photo_dir, "no framelet could be reduced")
    # the edge-data offset: b of the reference point of number 0 (running count)
    b0 = []
    for kind, j, num, px, a, val in obs:
        if kind == "ref":
            b0.append(sols[j].canonical_to_photo(px)[1] - val * pitch)
    off0 = float(np.median(b0)) if b0 else 0.0
    nf = len(sols)

    def unpack(x):
        return x[:5 * nf].reshape(nf, 5), x[5 * nf]

    # σ of each kind of observation (µm at spacecraft scale): 1 µm to start with, then estimated
    # from the residuals (variance components), so that ties across a narrow overlap and sharp
    # marks each count for what they are worth
    sig = {"tooth": 1.0, "ref": 1.0, "edge": 1.0, "tie": 1.0}

    def arrays():
        """The observations as arrays (rebuilt when the list changes)."""
        kinds = np.array([o[0] for o in obs])
        j = np.array([o[1] for o in obs])
        d = np.array([o[3] for o in obs], float) - np.array([sols[i].centre_px for i in j])
        tie = kinds == "tie"
        j2 = np.where(tie, [o[5][0] if o[0] == "tie" else 0 for o in obs], 0)
        d2 = np.array([o[5][1] - sols[o[5][0]].centre_px if o[0] == "tie" else (0.0, 0.0) for o in obs], float)
        ta = np.array([o[4] if o[0] != "tie" else 0.0 for o in obs], float)
        tb = np.array([o[5] if o[0] in ("tooth", "ref") else 0.0 for o in obs], float)
        is_ref = kinds == "ref"
        tb = np.where(is_ref, tb * pitch, tb)                 # refs: b = offset + number · pitch
        w = 1e3 / np.array([sig[k] for k in kinds])           # mm → normalised
        return dict(j=j, d=d, tie=tie, j2=j2, d2=d2, ta=ta, tb=tb, is_ref=is_ref, w=w, edge=kinds == "edge")

    def resid_jac(x):
        c = arrays()
        P, off = unpack(x)
        pa, pb, Ja, Jb = affine_point(P[c["j"]], c["d"])
        qa, qb, Qa, Qb = affine_point(P[c["j2"]], c["d2"])
        t = c["tie"]
        ra = np.where(t, pa - qa, pa - c["ta"])
        rb = np.where(t, pb - qb, np.where(c["edge"], 0.0, pb - c["tb"] - np.where(c["is_ref"], off, 0.0)))
        n = len(obs)
        J = np.zeros((2 * n + 2 * nf, 5 * nf + 1))
        rows = np.arange(n)
        cols = 5 * c["j"][:, None] + np.arange(5)
        J[2 * rows[:, None], cols] = Ja * c["w"][:, None]
        J[2 * rows[:, None] + 1, cols] = np.where(c["edge"][:, None], 0.0, Jb) * c["w"][:, None]
        cols2 = 5 * c["j2"][:, None] + np.arange(5)
        tr = rows[t]
        np.add.at(J, (2 * tr[:, None], cols2[t]), -Qa[t] * c["w"][t, None])
        np.add.at(J, (2 * tr[:, None] + 1, cols2[t]), -Qb[t] * c["w"][t, None])
        J[2 * rows[c["is_ref"]] + 1, 5 * nf] = -c["w"][c["is_ref"]]
        # weak priors: skew 0 ± 1e-3 and rotation 0 ± 5e-3 (the re-recording is nearly square-on),
        # so that a framelet with few marks stays determined
        xx, yy, sk = P[:, 0], P[:, 1], P[:, 2]
        h = np.hypot(xx, yy)
        k = np.arange(nf)
        J[2 * n + 2 * k, 5 * k + 2] = 1 / 1e-3
        J[2 * n + 2 * k + 1, 5 * k] = -xx * yy / h ** 3 / 5e-3
        J[2 * n + 2 * k + 1, 5 * k + 1] = xx ** 2 / h ** 3 / 5e-3
        r = np.empty(2 * n + 2 * nf)
        r[0:2 * n:2], r[1:2 * n:2] = ra * c["w"], rb * c["w"]
        r[2 * n::2], r[2 * n + 1::2] = sk / 1e-3, yy / h / 5e-3
        return r, J

    last = {}

    def evaluated(x):
        """resid_jac at x, once: the solver asks for the residuals and the Jacobian at the same x
        (``last`` is cleared whenever the observations change)."""
        if last.get("x") is None or not np.array_equal(last["x"], x) or last.get("sig") != tuple(sig.values()):
            last.update(x=np.array(x), sig=tuple(sig.values()), rj=resid_jac(x))
        return last["rj"]

    def resid(x):
        return evaluated(x)[0]

    def jac(x):
        return evaluated(x)[1]

    def residuals_um(sol):
        """(n_obs, 2) residuals in µm of the current observations."""
        return sol.fun[:2 * len(obs)].reshape(-1, 2) * np.array([sig[o[0]] for o in obs])[:, None]

    x0 = np.r_[np.concatenate([f.params for f in sols]), off0]
    ties = []
    # each framelet needs marks enough for its 5 parameters; the rest keep their first map
    sol = least_squares(resid, x0, jac=jac, method="lm", x_scale="jac")
    # neighbours registered through their overlap, then solved again with the tie points
    P, _ = unpack(sol.x)
    for f, p in zip(sols, P):
        f.params = p
    # first a wide search (a framelet with few marks may be several pixels off), then a close one
    n_marks = len(obs)
    for su, sv in ((16, 8), (4, 3)):
        ties = overlap_ties(sols, film, scale, search_u=su, search_v=sv)
        obs[n_marks:] = ties
        last.clear()
        sol = least_squares(resid, sol.x, jac=jac, method="lm", x_scale="jac")
        P, _ = unpack(sol.x)
        for f, p in zip(sols, P):
            f.params = p
    # marks that disagree with the rest (a notch leg over a shadow, a speck of dust) are dropped
    # — beyond 4 robust σ — and reported; then the adjustment is solved again without them
    rr = residuals_um(sol)
    kinds = np.array([o[0] for o in obs])
    mag = np.hypot(rr[:, 0], rr[:, 1])
    sigma = 1.4826 * np.median(mag[kinds != "edge"]) / 1.1774 + 1e-3
    drop = (mag > 4 * sigma * 1.1774) & (kinds != "edge") & (kinds != "tie")
    dropped = [obs[i] for i in np.flatnonzero(drop)]
    if dropped:
        obs[:] = [o for i, o in enumerate(obs) if not drop[i]]
        last.clear()
        sol = least_squares(resid, sol.x, jac=jac, method="lm", x_scale="jac")
    # variance components: each kind's σ from its residuals, the redundancy shared out evenly
    # (Helmert's estimate, simplified); three rounds converge to a few per cent
    for _ in range(3):
        kinds = np.array([o[0] for o in obs])
        rr = sol.fun[:2 * len(obs)].reshape(-1, 2)
        share = max(sol.fun.size - sol.x.size, 1) / sol.fun.size
        for kind in sig:
            m = kinds == kind
            if m.sum() >= 5:
                r2 = rr[m, 0] ** 2 if kind == "edge" else rr[m].ravel() ** 2
                sig[kind] = float(np.clip(sig[kind] * np.sqrt(r2.mean() / share), 0.05, 50.0))
        sol = least_squares(resid, sol.x, jac=jac, method="lm", x_scale="jac")
    P, off = unpack(sol.x)
    for f, p in zip(sols, P):
        f.params = p
    if _check_jacobian is not None:            # tests: the analytic Jacobian against differences
        _check_jacobian(resid, jac, sol.x, [o[0] for o in obs])
    # the parameters' covariance, scaled by the unit-weight variance (≈ 1 after the components)
    dof = max(sol.fun.size - sol.x.size, 1)
    sigma0 = float(np.sqrt(np.sum(sol.fun ** 2) / dof))
    cov = sigma0 ** 2 * np.linalg.pinv(sol.jac.T @ sol.jac)
    r = residuals_um(sol)
    rows = []
    for (kind, j, num, px, a, val), rr in zip(obs, r):
        if kind in ("edge", "tie"):
            continue
        fpx = sols[j].marks.to_file_px(px)
        rows.append({"file": sols[j].file, "kind": "sawtooth" if kind == "tooth" else "gray-scale reference",
                     "number": num, "u_px": float(fpx[0]), "v_px": float(fpx[1]),
                     "a_mm": float(a), "b_mm": float(val if kind == "tooth" else off + val * pitch),
                     "residual_a_um": float(rr[0]), "residual_b_um": float(rr[1])})
    mark_r = np.array([[m["residual_a_um"], m["residual_b_um"]] for m in rows])
    red = PhotoReduction(Path(photo_dir), sols, [], rows, float(off), float(np.sqrt(np.mean(mark_r ** 2))),
                         covariance=cov, sigma0=sigma0, sigma_um=dict(sig))
    for kind, j, num, px, a, val in dropped:
        red.problems.append({"file": sols[j].file, "problem": f"{'sawtooth' if kind == 'tooth' else 'gray scale'} "
                             f"{num} disagrees with the other marks by more than 4 σ ({4 * sigma:.1f} µm): not used"})
    red.n_ties = len(ties)
    counts = {}
    for kind, j, *_ in obs:
        if kind not in ("edge", "tie"):
            counts[j] = counts.get(j, 0) + 1
    for j, f in enumerate(sols):
        if counts.get(j, 0) < 2:
            red.problems.append({"file": f.file, "problem": f"only {counts.get(j, 0)} marks besides the format "
                                 "edges: transform weakly determined"})
    return red
