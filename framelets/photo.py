"""Reduce the framelet scans of one photograph to photographic coordinates.

For every framelet: read and check the file, recognise its sweep direction, find the format edges
(a first map of pixels to film), the gray scales (sub-pixel reference points, numbers, levels) and
the sawteeth (sub-pixel corners on the frame edge, as the USGS measured them). Then one least-squares adjustment over all marks of all framelets
solves each framelet's transform — magnification, rotation, skew and shift, the model of the
35 mm re-recording — together with where the photograph lies on the edge-data master (the b of the
gray scales, common to the photograph), with tie points between neighbours from their overlap;
each kind of observation (sawteeth, gray-scale references, format edges, ties) is weighted by its
own σ, estimated from its residuals (variance components), and the parameters' covariance is kept
(:meth:`PhotoReduction.film_factor`). Residuals of every mark are reported. Problems (a missing,
unreadable or blank framelet; an unread number; a framelet out of order) are reported and the rest
is processed.

Failures are loud and carried. Each place of the film takes one file, decided by the gray-scale
numbers (:func:`place_framelets`): swapped framelets go to their places, a duplicate name or a
second claim on a place is refused, a framelet whose numbers fit no place of this photograph is
foreign and refused, a number beyond the format is refused; each is named in ``problems``. After
the adjustment a framelet whose transform is not determined by what it kept — no mark and no tie,
overlaps that match nowhere, gray scales off the sequence where its sawteeth hold it, a transform
no re-recording makes, or a corner σ above :data:`MAX_CORNER_SIGMA_UM` — is *unusable*
(:attr:`FrameletSolution.usable`, ``reason``): masked in the composite, and
:meth:`PhotoReduction.to_photo`, :meth:`~PhotoReduction.reading_covariance` and
:meth:`~PhotoReduction.film_factor` raise :class:`UnusableFramelet` for it rather than return a
place nothing determines (a NaN would travel further than an exception). Its covariance is kept
honest: a prior of one scan line on its place along b stands where marks are missing, so an
undetermined framelet shows σ of mm, not the 0.01 µm a pseudo-inverse gave its null direction.

Measured at ¼ scale (13.9 µm a pixel at spacecraft scale) on five rendered photographs of IP-5
(bench/film_accuracy.py, framelets askew by up to ±20 mrad): sawtooth corners 0.024 px RMS across
the frame edge, 0.095 px along it; gray-scale references 0.07–0.10 px; test-point photo
coordinates 0.42 µm RMS; magnification 8·10⁻⁶.

References
----------
Jones 1969, "Film reading procedures" and "Lunar Orbiter photographic data characteristics".
"""
import logging
import re
from dataclasses import dataclass, field
from typing import NamedTuple
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares

from pipeline.errors import InputError
from pipeline.io.progress import quiet
from framelets.detect import (FrameletMarks, carry_cut_off, find_gray_scales, find_teeth, load_scan, scan_scale,
                     _px_per_mm)
from framelets.edges import fit_edge
from framelets.tone import fit_tone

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
    # whether its transform is determined by what the adjustment kept (marks, overlap ties) to
    # within the bound of :func:`adjust`; an unusable framelet is masked and gives no reading
    usable: bool = True
    reason: str = ""              # why not, when not usable
    n_marks: int = 0              # sawteeth and gray-scale references the adjustment kept
    n_ties: int = 0               # overlap ties with its neighbours the adjustment kept
    sigma_corner_um: float = float("nan")   # largest σ (a or b) of its image corners, from the covariance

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
        """2×3 affine from the file's own pixel (u, v) to photo (a, b) mm: :meth:`matrix` after
        :meth:`canonical` (a reversed sweep mirrors u about the file's last column), written out
        since the measuring asks for it at every match."""
        x, y, sk, ta, tb = (float(p) for p in self.params)
        s = -1.0 if self.direction < 0 else 1.0
        du = (self.shape[1] - 1 if self.direction < 0 else 0.0) - self.centre_px[0]
        dv = -self.centre_px[1]
        return np.array([[s * x, sk * x - y, x * du + (sk * x - y) * dv + ta],
                         [s * y, sk * y + x, y * du + (sk * y + x) * dv + tb]])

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

    refused: list = field(default_factory=list)     # dicts: file, reason — files not reduced at all
    rejected_marks: list = field(default_factory=list)   # marks the adjustment rejected (dicts as marks)
    scale: float = None               # scan resolution relative to 25 µm per pixel (read from the scans)

    def framelet(self, framelet_index):
        """The solution of the framelet at a place (0-based), usable or not.

        Raises
        ------
        UnusableFramelet
            No file was reduced at that place (missing, refused, out of range).
        """
        for f in self.framelets:
            if f.index == framelet_index:
                return f
        raise UnusableFramelet(framelet_index, "", "not reduced (missing or refused: see the problems)")

    def usable_framelet(self, framelet_index):
        """The solution of a framelet readings may be taken from.

        Raises
        ------
        UnusableFramelet
            The framelet was not reduced, or its transform is not determined by marks (its
            ``reason`` says why): readings on it are refused, never given a made-up place.
        """
        f = self.framelet(framelet_index)
        if not f.usable:
            raise UnusableFramelet(framelet_index, f.file, f.reason)
        return f

    @property
    def usable(self):
        """0-based places of the framelets readings may be taken from."""
        return {f.index for f in self.framelets if f.usable}

    def statistics(self):
        """The photograph's film reduction in numbers, as ``film_reduction.json`` lists each:
        adjustment RMS, marks, overlap ties, edge-data offset, σ₀, the σ of each kind of mark, the
        usable framelets (1-based) and why the others are not."""
        return {"adjustment_rms_um": self.rms_um, "n_marks": len(self.marks), "n_ties": self.n_ties,
                "edge_data_offset_mm": self.edge_offset_mm, "sigma0": self.sigma0,
                "sigma_of_marks_um": self.sigma_um,
                "usable_framelets": sorted(i + 1 for i in self.usable),
                "unusable_framelets": {f.file: f.reason for f in self.framelets if not f.usable}}

    def reading_covariance(self, framelet_index, u_px, v_px):
        """Covariance (mm²) of the photo coordinates of readings on one framelet, from the errors
        of its adjusted transform: shape (n, 2, 2) for n readings (u_px, v_px arrays).

        Readings on one framelet share these errors, and framelets of one photograph share them
        through the adjustment: :meth:`film_factor` gives the whole correlated part. Raises
        :class:`UnusableFramelet` on a framelet that is not usable.
        """
        f = self.usable_framelet(framelet_index)
        j = next(k for k, g in enumerate(self.framelets) if g.index == f.index)
        # only this framelet's five parameters enter: J C_jj Jᵀ (the rest of film_factor's F is zero)
        J = f.photo_jacobian(np.stack([np.atleast_1d(u_px), np.atleast_1d(v_px)], -1))
        Cj = self.covariance[5 * j:5 * j + 5, 5 * j:5 * j + 5]
        return np.einsum("nip,pq,njq->nij", J, Cj, J)

    def film_factor(self, readings):
        """The film reduction's share of the readings' covariance as a factor F C Fᵀ.

        ``readings``: (framelet index, u_px array, v_px array) groups; returns F of shape
        (2 · n readings, n parameters) — rows a, b per reading, in the order given — and C.
        Raises :class:`UnusableFramelet` when a group is on a framelet that is not usable.
        """
        pos = {f.index: j for j, f in enumerate(self.framelets)}
        blocks = []
        n_par = self.covariance.shape[0]
        for fi, u, v in readings:
            self.usable_framelet(fi)
            j = pos[fi]
            Jr = self.framelets[j].photo_jacobian(np.stack([np.atleast_1d(u), np.atleast_1d(v)], -1))
            F = np.zeros((Jr.shape[0], 2, n_par))
            F[:, :, 5 * j:5 * j + 5] = Jr
            blocks.append(F.reshape(-1, n_par))
        return np.vstack(blocks) if blocks else np.zeros((0, n_par)), self.covariance

    def to_photo(self, framelet_index, u_px, v_px):
        """Photographic coordinates (mm) of a reading on a framelet (its file's own pixels).

        Raises :class:`UnusableFramelet` when the framelet was not reduced or is not usable: a
        reading there has no determined place, and a NaN would travel further than an exception.
        """
        f = self.usable_framelet(framelet_index)
        return f.file_to_photo(np.stack([np.asarray(u_px, float), np.asarray(v_px, float)], -1))


#: the largest turn of a framelet's scan against the film a re-recording makes: real film lies
#: 14–17 mrad askew (lo.crp.jpg, FINDINGS §1), the renderer draws up to ±20 mrad
MAX_ROTATION_RAD = 0.035


class UnusableFramelet(LookupError):
    """A reading was asked of a framelet that was not reduced or whose transform is not determined."""

    def __init__(self, index, file, reason):
        self.index, self.file, self.reason = index, file, reason
        super().__init__(f"framelet {index + 1}{f' ({file})' if file else ''}: {reason}")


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
        # just outside the format, inside the notches' reach (half their height), clear of the
        # edge's blur and its course across the rows (20 mrad over a framelet's rows)
        off = 0.5 * film.tooth_height_mm * k + 0.01 * rows + 1.0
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

    The first fit takes rows where both sides look dark just outside the format; beside a notch
    its lit side runs off within the profiles' reach and tilts the line by mrad. Here the notches'
    rows (corner "a" to corner "b") come from the tooth table through the first map (``approx``),
    widened by ``margin_mm`` for its error. A side with too few clear rows keeps its first fit.
    """
    k = _px_per_mm(film, scale)
    rows = img.shape[0]
    v = np.arange(2.0, rows - 2.0)
    out = []
    for side, line in zip((-1.0, 1.0), lines):
        teeth = film.sawteeth[np.sign(film.sawteeth[:, 1]) == side]
        a_edge = side * film.format_edge_a_mm
        lo = np.array([approx(a_edge, b - margin_mm)[1] for b in teeth[:, 2]])
        hi = np.array([approx(a_edge, b + margin_mm)[1] for b in teeth[:, 3]])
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


def detect_framelet(path, index, film, scale, position=None, on_scan=None):
    """Marks of one framelet file; ``position`` (0-based) is where on the film it lies, when its
    numbers say so, else its index. ``on_scan(path, image)``, when given, is handed the decoded
    scan (float32 in [0, 1], as in the file) before it is searched."""
    if not 0 <= index < film.n_framelets:
        raise InputError(path, f"framelet number {index + 1} outside 1–{film.n_framelets} of this format")
    img = load_scan(path, film, scale)
    if on_scan is not None:
        on_scan(path, img)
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
        """Film (a, b) → canonical pixels, from the format edges and the framelet's place.

        Turned with the edges: real film lies up to ~20 mrad askew to the scan lines (16 mrad on
        lo.crp.jpg, FINDINGS §1), which moves a notch 0.45 mm along b at the format edge."""
        uL, uR = left.u_at(v0), right.u_at(v0)
        e_b = sum(l.direction * np.sign(l.direction[1]) for l in (left, right))
        e_b = e_b / np.linalg.norm(e_b)
        e_a = np.array([e_b[1], -e_b[0]])          # canonical columns run toward +a
        kk = (uR - uL) * e_a[0] / (2 * film.format_edge_a_mm)
        c = np.array([(uL + uR) / 2, v0])
        return lambda a, b: c + kk * (a * e_a + (b - b_mid) * e_b)

    # with rows and b now related, the format edges again on rows clear of each side's notches
    left, right = _refit_format_edges(img, film, scale, first_map(left, right), (left, right))
    marks.format_edges = (left, right)
    approx = first_map(left, right)
    marks.gray_scales = find_gray_scales(img, film, scale, approx)
    k = _px_per_mm(film, scale)
    if marks.gray_scales:
        # the tone from gray scales clear of the scan line's dimmed ends (the re-recording loses
        # brightness within ~0.15 mm of them): on film askew by 20 mrad the edge data, 28 mm from the
        # framelet's centre, moves 0.56 mm along b, and a gray scale there reads a γ 0.04 off.
        # The wedge's darkest steps lie in the strip's noise (4–12 DN on real film): the tone from
        # the steps of transmittance ≥ 0.1
        lo, hi = (film.margin_mm + 0.2) * k, img.shape[0] - 1 - (film.margin_mm + 0.2) * k
        T = np.asarray(film.ed["gray_steps"])
        use = T >= 0.1
        L = film.ed["step_length_mm"] * k
        levels = []
        for g in marks.gray_scales:              # each step's centre row: a step in a dimmed end is left out
            centre = g.reference_px[1] - (T.size - np.arange(T.size) - 0.5) * L
            levels.append(np.where((centre >= lo) & (centre <= hi), g.step_levels, np.nan)[use])
        marks.tone = fit_tone(levels, T[use])
    marks.teeth = find_teeth(img, film, scale, approx, (left, right),
                             edge_width_px=min(left.width_px, right.width_px))
    # keep only the overlap strips (rows of the scan line's ends) for the registration with the
    # neighbours, so that no more than this framelet is held at full resolution
    band = int(np.ceil((film.margin_mm + 1.6 * (film.scan_length_mm - film.framelet_pitch_mm)) * k))
    q = lambda x: np.round(x * 255).astype(np.uint8)   # 8 bits, as scanned: a quarter of the memory
    # with each row's mean: the re-recording dims each framelet toward its long edges — in the
    # overlap, opposite ways in the two — which would shift the correlation peak across the strip;
    # patches are divided by their rows' means (the scene's are the same in both)
    means = lambda x: np.maximum(x.mean(1, dtype=np.float64) * 255, 1.0).astype(np.float32)
    marks.strips = {"low": (0, q(img[:band]), means(img[:band])),
                    "high": (img.shape[0] - band, q(img[-band:]), means(img[-band:]))}
    return marks, approx


# the numbers of a genuine framelet, placed by its first map (format edges and its place), fit the
# photograph's running count to the first map's error: the re-recording's registration and the
# magnification over half a framelet, measured ≤ 0.05 units (64 µm) on rendered photographs. A
# misread number is off by whole units; a framelet of another photograph by any amount (each
# photograph lies elsewhere on the edge-data master). Off by more than this in the fraction of a
# unit is therefore no misread and no other place of this photograph.
FIT_UNITS = 0.15


def _wrap(x):
    """Differences of running counts, wrapped into [−500, 500) (the numbers repeat every 1000)."""
    return (np.asarray(x, float) + 500) % 1000 - 500


def _sequence_base(c):
    """The photograph's running-count offset b/pitch − number, from every read number.

    The mode, not the median: a foreign or misplaced framelet's numbers stay out of it, and the
    count wraps at 1000 (a median of values either side of 0 ≡ 1000 would fall between).
    """
    c = np.asarray(c, float)
    D = _wrap(c[None, :] - c[:, None])
    k = int(np.argmax((np.abs(D) <= FIT_UNITS).sum(1)))
    near = D[k][np.abs(D[k]) <= FIT_UNITS]
    return float((c[k] + np.median(near)) % 1000)


def framelet_files(photo_dir):
    """The framelet scans of a photograph's directory: its files named as framelets
    (:data:`FRAMELET_NAME`), sorted; none for a directory that is missing or holds none. What
    "has scans" means everywhere (the film reduction reads exactly these)."""
    photo_dir = Path(photo_dir)
    if not photo_dir.is_dir():
        return []
    return sorted(p for p in photo_dir.iterdir() if FRAMELET_NAME.search(p.name))


def reduce_photo(photo_dir, film, scale=None, progress=True, on_scan=None):
    """Reduce every framelet scan in ``photo_dir``; returns a :class:`PhotoReduction`.

    ``on_scan(path, image)``, when given, receives each scan as it is decoded (float32 in [0, 1]),
    for a caller that works on the same images next (the measuring) and need not decode them again.

    ``scale`` (the scan resolution relative to 25 µm per pixel) is read from the scans' size when
    None; a stated one that contradicts the scans is an :class:`InputError`
    (:func:`framelets.detect.scan_scale`). The scale used is ``PhotoReduction.scale``.

    Every file named ``framelet_N`` is a candidate for place N; its gray-scale numbers confirm
    the place, move it (out of order, swapped) or refuse it (another photograph's: foreign).
    Files out of the format's range, duplicate names, two files claiming one place, missing
    places, framelets without gray scales and framelets the adjustment cannot determine are all
    reported in ``problems`` (each naming its file); only one file is ever reduced per place.

    Raises
    ------
    InputError
        ``photo_dir`` is missing, not a directory, unreadable, holds no framelet files, or no
        framelet in it could be reduced.
    """
    from pipeline.io.progress import bar as progress_bar
    photo_dir = Path(photo_dir)
    if not photo_dir.exists():
        raise InputError(photo_dir, "photograph directory not found")
    if not photo_dir.is_dir():
        raise InputError(photo_dir, "not a directory: expected a photograph's directory of framelet scans")
    try:
        entries = sorted(photo_dir.iterdir())
    except OSError as e:
        raise InputError(photo_dir, f"cannot list the directory ({e.strerror or e})") from e
    problems, refused, named = [], [], {}
    for p in entries:
        m = FRAMELET_NAME.search(p.name)
        if not m:
            continue
        n = int(m.group(1))
        if not 1 <= n <= film.n_framelets:
            why = f"framelet number {n} outside 1–{film.n_framelets} of this format: not used"
            problems.append({"file": p.name, "problem": why})
            refused.append({"file": p.name, "reason": why})
            continue
        named.setdefault(n - 1, []).append(p)
    if not named:
        raise InputError(photo_dir, f"no framelet_NN.png files numbered 1–{film.n_framelets}")
    scale = scan_scale([p for ps in named.values() for p in ps], film, scale)
    for i, ps in sorted(named.items()):
        if len(ps) > 1:
            names = ", ".join(p.name for p in ps)
            for p in ps:
                problems.append({"file": p.name, "problem": f"duplicate name: {names} all name framelet {i + 1}; "
                                 "which is used is decided by their gray-scale numbers (below)"})
    cands = []
    for i, ps in progress_bar(sorted(named.items()), desc=f"framelets {photo_dir.name}", unit="framelet", leave=False,
                      disable=not progress or quiet()):
        for p in ps:
            try:
                marks, approx = detect_framelet(p, i, film, scale, on_scan=on_scan)
            except InputError as e:
                problems.append({"file": p.name, "problem": str(e)})
                refused.append({"file": p.name, "reason": str(e)})
                continue
            problems += [{"file": p.name, "problem": n} for n in marks.notes]
            cands.append(_Candidate(p, i, marks, approx))
    used, place_problems, place_refused = place_framelets(cands, film)
    for i, ps in sorted(named.items()):
        if len(ps) > 1 and i in used and used[i].named == i:
            place_problems.append({"file": used[i].path.name, "problem": f"of the files named framelet {i + 1}, "
                                   f"this one is used as framelet {i + 1}"
                                   + (": its numbers fit there" if used[i].kind == "fits" else "")})
    problems += place_problems
    refused += place_refused
    detected = {}
    for pos, c in sorted(used.items()):
        if pos != c.named:
            detected[pos] = detect_framelet(c.path, c.named, film, scale, position=pos)
        else:
            detected[pos] = (c.marks, c.approx)
    for i in range(film.n_framelets):
        if i not in detected:
            why = place_problems_for(i, cands, used)
            problems.append({"file": f"framelet_{i + 1:02d}", "problem": "missing: its area is masked in the composite"
                             + (f" ({why})" if why else "")})
    problems += check_numbers(detected, film, scale)
    for i, (marks, _) in sorted(detected.items()):
        name = Path(marks.path).name
        if not marks.gray_scales:
            problems.append({"file": name, "problem": "no gray scales found: its place rests on its sawteeth, "
                             "format edges and overlap ties alone"})
        for g in marks.gray_scales:
            if not g.number_ok:
                problems.append({"file": name, "problem": g.note})
    if not detected:
        raise InputError(photo_dir, "no framelet could be reduced")
    red = adjust(photo_dir, detected, film, scale)
    red.problems = problems + red.problems
    red.refused = refused
    red.scale = scale
    return red


@dataclass
class _Candidate:
    """A file that names a place, with what its numbers say (``kind``: fits, moved, foreign, name)."""
    path: Path
    named: int                    # 0-based place from its file name
    marks: FrameletMarks
    approx: object
    kind: str = "name"            # fits: numbers confirm the named place; moved: they place it at
    place: int = -1               # ``place``; foreign: they fit no place; name: they say nothing;
                                  # swapped: none read, but a moved file left ``place`` to it
    offsets: np.ndarray = None    # its numbers' running-count offsets from the photograph's (units)
    single: bool = False          # moved on the word of one number
    swapped_with: str = ""        # swapped: the moved file whose named place this one takes


def place_problems_for(i, cands, used):
    """Why place ``i`` holds no framelet, from the files that named it (empty when none did)."""
    out = []
    for c in cands:
        if c.named == i and used.get(i) is not c:
            where = (f"its numbers place it at framelet {c.place + 1}" if c.kind == "moved"
                     else "its numbers fit no place of this photograph" if c.kind == "foreign" else "not used")
            out.append(f"{c.path.name}: {where}")
    return "; ".join(out)


def place_framelets(cands, film):
    """Decide which file holds each place of the film, from the gray-scale numbers.

    Each candidate's read numbers, placed by its first map, are compared with the photograph's
    running count (:func:`_sequence_base`): they fit its named place, or all agree on another
    place a whole number of framelets away (out of order, swapped: m framelets move the numbers by
    m · 2.54 / 2.06 units), or are off by an amount neither a place nor a misread (whole units)
    gives, and the file is another photograph's (foreign). A single number
    off by whole units may be a misread: it moves the file only to a place no file's numbers
    confirm. A file with no number read whose named place a moved file takes, while that file's
    own named place is left to no one, is the other half of a swap and takes that place. Then each
    place takes one file: a file whose numbers say so before one placed by its
    name alone; of several whose numbers fit, the one with the place's own two-digit name; two
    files moved onto one place are both refused (neither is known to be the one).

    Returns
    -------
    used : dict
        place → :class:`_Candidate`.
    problems, refused : list of dict
        ``file, problem`` for every decision that is not "fits its name", and ``file, reason`` for
        every file not used.
    """
    problems, refused = [], []
    rows = _number_offsets({k: (c.marks, c.approx) for k, c in enumerate(cands)}, film)
    # units of the edge data a framelet's advance moves its numbers: 2.54 / 2.06 = 1.233 on real
    # film, so a moved framelet's numbers are off by no whole number of units (no misread does that)
    per_framelet = film.framelet_pitch_mm / film.ed["unit_pitch_mm"]
    base = _sequence_base([r[2] for r in rows]) if rows else 0.0
    for k, c in enumerate(cands):
        d = _wrap(np.array([r[2] for r in rows if r[0] == k]) - base)
        c.offsets, c.place = d, c.named
        if d.size == 0:
            continue
        fit = np.abs(d) <= FIT_UNITS
        if fit.sum() >= max((~fit).sum(), 1):
            c.kind = "fits"            # a misread among them is flagged by check_numbers
            continue
        off = d[~fit]
        common = float(np.median(off))
        agree = np.abs(off - common) <= FIT_UNITS
        m = int(round(common / per_framelet))           # framelets it would have moved
        if (agree.all() and m != 0 and abs(common - m * per_framelet) <= FIT_UNITS
                and 0 <= c.named - m < film.n_framelets):
            c.kind, c.place = "moved", c.named - m
            c.single = off.size == 1
        elif agree.all() and (abs(common - round(common)) > FIT_UNITS or off.size >= 2):
            c.kind = "foreign"         # no misread (whole units) and no place of this photograph's film
    confirmed = {c.named for c in cands if c.kind == "fits"}
    for c in cands:
        if c.kind == "moved" and c.single and c.place in confirmed:
            c.kind, c.place = "name", c.named        # one number, maybe misread, against a confirmed place
    # a swap: a file whose numbers say nothing, whose named place another file's numbers take, while
    # the place that file's name gave is claimed by no other — the two files were exchanged
    movers = {}
    for c in cands:
        if c.kind == "moved":
            movers.setdefault(c.place, []).append(c)
    for c in cands:
        m = movers.get(c.named, [])
        if c.kind == "name" and len(m) == 1 and not any(
                x.kind != "foreign" and x.place == m[0].named for x in cands):
            c.kind, c.place, c.swapped_with = "swapped", m[0].named, m[0].path.name
    used = {}
    nums = lambda c: ", ".join(f"{g.number:03d}" for g in c.marks.gray_scales if g.number_ok)
    for c in cands:
        if c.kind == "foreign":
            why = (f"foreign: its gray-scale numbers ({nums(c)}) are {float(np.median(c.offsets)):+.2f} units off this "
                   "photograph's edge-data sequence — not a misread (whole units), not another framelet's place: "
                   "a framelet of another photograph? not used")
            problems.append({"file": c.path.name, "problem": why})
            refused.append({"file": c.path.name, "reason": why})
    by_place = {}
    for c in cands:
        if c.kind != "foreign":
            by_place.setdefault(c.place, []).append(c)
    for pos, L in sorted(by_place.items()):
        fits = [c for c in L if c.kind == "fits"]
        moved = [c for c in L if c.kind in ("moved", "swapped")]
        plain = [c for c in L if c.kind == "name"]
        own = re.compile(rf"framelet_{pos + 1:02d}\.", re.I)
        if fits:
            winner = sorted(fits, key=lambda c: (not own.match(c.path.name), c.path.name))[0]
        elif len(moved) == 1:
            winner = moved[0]
        elif not moved and len(plain) == 1:
            winner = plain[0]
        else:
            winner = None
        if winner is not None:
            used[pos] = winner
            if winner.kind == "moved":
                problems.append({"file": winner.path.name, "problem":
                                 f"out of order: its gray-scale numbers place it at framelet {pos + 1}, not "
                                 f"{winner.named + 1}; reduced as framelet {pos + 1}"})
            elif winner.kind == "swapped":
                problems.append({"file": winner.path.name, "problem":
                                 f"swapped: no gray-scale number of its own read, but {winner.swapped_with}'s "
                                 f"numbers move that file to framelet {winner.named + 1} and leave framelet "
                                 f"{pos + 1} empty: place it at framelet {pos + 1}, as the file it was "
                                 f"exchanged with; reduced as framelet {pos + 1} (its marks must fit there)"})
        for c in L:
            if c is winner:
                continue
            if winner is None:
                why = (f"{len(L)} files claim framelet {pos + 1} ({', '.join(x.path.name for x in L)}) and "
                       "their numbers do not tell which it is: none used")
            else:
                why = (f"framelet {pos + 1} is held by {winner.path.name}, "
                       f"{'whose numbers fit there' if winner.kind != 'name' else 'the only file placed there'}; "
                       f"this file's {'numbers also place it there' if c.kind != 'name' else 'numbers do not confirm it'}"
                       f"{' (the same scan)' if _same_file(c.path, winner.path) else ''}: not used")
            problems.append({"file": c.path.name, "problem": why})
            refused.append({"file": c.path.name, "reason": why})
    for pos, c in used.items():
        if c.kind == "name" and c.marks.gray_scales and not any(g.number_ok for g in c.marks.gray_scales):
            problems.append({"file": c.path.name, "problem": f"no gray-scale number read: placed at framelet "
                             f"{pos + 1} by its file name alone"})
    return used, problems, refused


def _same_file(p, q):
    try:
        return p.stat().st_size == q.stat().st_size and p.read_bytes() == q.read_bytes()
    except OSError:
        return False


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
    base = _sequence_base([r[2] for r in rows])
    # a tentative reading (one or two unclear digits) is accepted only where the sequence confirms it
    pitch = film.ed["unit_pitch_mm"]
    for i, (m, approx) in sorted(detected.items()):
        A = np.stack([approx(1.0, 0.0) - approx(0.0, 0.0), approx(0.0, 1.0) - approx(0.0, 0.0)], 1)
        for g in m.gray_scales:
            if not g.number_ok and g.tentative:
                a, b = np.linalg.solve(A, g.reference_px - approx(0.0, 0.0))
                fits = [n for n in g.tentative if abs((b / pitch - n - base + 500) % 1000 - 500) <= 0.4]
                if len(fits) == 1:
                    g.number, g.number_ok = fits[0], True
                    g.note = f"number {fits[0]:03d} read with a digit unclear, confirmed by the sequence"
                    carry_cut_off(m.gray_scales, film, scale)
                else:
                    g.note += f"; of its possible readings ({', '.join(f'{n:03d}' for n in g.tentative)}) " \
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


def overlap_ties(sols, film, scale, n=16, half=12, search_u=4, search_v=3, stats=None):
    """Tie points between neighbouring framelets, from their common 0.14 mm of scan line.

    Patches of the later framelet's low rows are found in the earlier one's high rows by normalised
    cross-correlation (cv2.matchTemplate) with a parabolic sub-pixel peak; each match is a tie point.
    ``stats`` (a dict), when given, receives for each neighbour pair (j, j2) of ``sols`` the
    number of patches with texture enough to be searched and the number that matched: an overlap
    whose textured patches match nowhere is not the same ground (a framelet of another photograph,
    or a wrong place).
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
        tried = matched = 0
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
            tried += 1
            cc = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
            y, x = np.unravel_index(np.argmax(cc), cc.shape)
            if cc[y, x] < 0.8 or not (0 < y < cc.shape[0] - 1 and 0 < x < cc.shape[1] - 1):
                continue
            matched += 1
            dx = 0.5 * (cc[y, x - 1] - cc[y, x + 1]) / (cc[y, x - 1] - 2 * cc[y, x] + cc[y, x + 1])
            dy = 0.5 * (cc[y - 1, x] - cc[y + 1, x]) / (cc[y - 1, x] - 2 * cc[y, x] + cc[y + 1, x])
            # the template's centre q in g matches this point of f (canonical pixels)
            pf = np.array([pi[0] - half - search_u + x + dx + half, r0 + rr - h - search_v + y + dy + h])
            qg = np.array([qi[0], qi[1]], float)
            out.append(Observation("tie", j, 0, pf, np.nan, np.nan, j2, qg))
        if stats is not None:
            stats[(j, j2)] = (tried, matched)
    return out


class Observation(NamedTuple):
    """One observation of a photograph's framelet adjustment (:func:`adjust`).

    A mark on framelet ``framelet`` (its position in the solutions) at canonical pixel ``px``: a
    sawtooth's corner on the frame edge (``"tooth"``, corner ``corner``, at photo mm (a_mm, b)), a gray-scale reference point (``"ref"``,
    at a_mm, ``b`` its number as a running count along the photograph: b = offset + b·pitch), a
    point of a format edge (``"edge"``, a_mm only; ``b`` NaN); or a tie (``"tie"``) between the
    framelet's ``px`` and pixel ``other_px`` of framelet ``other`` across their overlap.
    """

    kind: str
    framelet: int
    number: int                 # the sawtooth's or the gray scale's number; 0 for edges and ties
    px: np.ndarray
    a_mm: float                 # NaN for a tie
    b: float                    # b (mm) of a tooth, the running count of a ref; NaN otherwise
    other: int = 0              # a tie's other framelet
    other_px: np.ndarray = None  # and its pixel there
    corner: str = ""            # a tooth's corner on the frame edge, "a" or "b" (the USGS fiducial's letter)


#: the kinds of observation, each with its own σ (the variance components)
_KINDS = ("tooth", "ref", "edge", "tie")


class _Adjustment:
    """The least-squares problem of one photograph: every framelet's (x, y, skew, t_a, t_b) and the
    edge-data offset, from its observations, each kind weighted by its own σ (``sigma_um``: 1 µm to
    start with, then estimated from the residuals, so that ties across a narrow overlap and sharp
    marks each count for what they are worth)."""

    def __init__(self, sols, obs, film, pitch_mm):
        self.sols, self.obs, self.film, self.pitch = sols, obs, film, pitch_mm
        self.nf = len(sols)
        self.sigma_um = {k: 1.0 for k in _KINDS}
        self.tb_first = np.array([f.params[4] for f in sols])     # the first maps' places along b
        self._last = {}

    def unpack(self, x):
        return x[:5 * self.nf].reshape(self.nf, 5), x[5 * self.nf]

    def set_observations(self, obs):
        """Replace the observations (the residuals' cache with them)."""
        self.obs[:] = obs
        self._last.clear()

    def arrays(self):
        """The observations as arrays (rebuilt when the list changes)."""
        obs, sols, sig = self.obs, self.sols, self.sigma_um
        kinds = np.array([o.kind for o in obs])
        j = np.array([o.framelet for o in obs])
        d = np.array([o.px for o in obs], float) - np.array([sols[i].centre_px for i in j])
        tie = kinds == "tie"
        j2 = np.where(tie, [o.other if o.kind == "tie" else 0 for o in obs], 0)
        d2 = np.array([o.other_px - sols[o.other].centre_px if o.kind == "tie" else (0.0, 0.0) for o in obs], float)
        ta = np.array([o.a_mm if o.kind != "tie" else 0.0 for o in obs], float)
        tb = np.array([o.b if o.kind in ("tooth", "ref") else 0.0 for o in obs], float)
        is_ref = kinds == "ref"
        tb = np.where(is_ref, tb * self.pitch, tb)           # refs: b = offset + number · pitch
        w = 1e3 / np.array([sig[k] for k in kinds])           # mm → normalised
        return dict(j=j, d=d, tie=tie, j2=j2, d2=d2, ta=ta, tb=tb, is_ref=is_ref, w=w, edge=kinds == "edge")

    def resid_jac(self, x):
        c = self.arrays()
        nf, film = self.nf, self.film
        P, off = self.unpack(x)
        pa, pb, Ja, Jb = affine_point(P[c["j"]], c["d"])
        qa, qb, Qa, Qb = affine_point(P[c["j2"]], c["d2"])
        t = c["tie"]
        ra = np.where(t, pa - qa, pa - c["ta"])
        rb = np.where(t, pb - qb, np.where(c["edge"], 0.0, pb - c["tb"] - np.where(c["is_ref"], off, 0.0)))
        n = len(self.obs)
        J = np.zeros((2 * n + 3 * nf, 5 * nf + 1))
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
        # so that a framelet with few marks stays determined; and its place along b, t_b, at the
        # first map's (from its file name or numbers) ± one scan line: the format edges fix a only,
        # so a framelet without marks or ties has nothing else to say where along b it lies — it
        # could be mirrored, or another place's — and its covariance must say so rather than
        # leave t_b out of the inverse (zero variance, the 0.01 µm of an undetermined framelet).
        # Against marks of ~1 µm this prior weighs (1 µm / 2.7 mm)² ≈ 10⁻⁷: nothing.
        xx, yy, sk = P[:, 0], P[:, 1], P[:, 2]
        h = np.hypot(xx, yy)
        k = np.arange(nf)
        m = 2 * n + 3 * k
        J[m, 5 * k + 2] = 1 / 1e-3
        J[m + 1, 5 * k] = -xx * yy / h ** 3 / 5e-3
        J[m + 1, 5 * k + 1] = xx ** 2 / h ** 3 / 5e-3
        J[m + 2, 5 * k + 4] = 1 / film.scan_length_mm
        r = np.empty(2 * n + 3 * nf)
        r[0:2 * n:2], r[1:2 * n:2] = ra * c["w"], rb * c["w"]
        r[2 * n::3], r[2 * n + 1::3] = sk / 1e-3, yy / h / 5e-3
        r[2 * n + 2::3] = (P[:, 4] - self.tb_first) / film.scan_length_mm
        return r, J

    def _evaluated(self, x):
        """resid_jac at x, once: the solver asks for the residuals and the Jacobian at the same x
        (the cache is cleared whenever the observations change)."""
        last = self._last
        if last.get("x") is None or not np.array_equal(last["x"], x) or last.get("sig") != tuple(self.sigma_um.values()):
            last.update(x=np.array(x), sig=tuple(self.sigma_um.values()), rj=self.resid_jac(x))
        return last["rj"]

    def resid(self, x):
        return self._evaluated(x)[0]

    def jac(self, x):
        return self._evaluated(x)[1]

    def solve(self, x0):
        return least_squares(self.resid, x0, jac=self.jac, method="lm", x_scale="jac")

    def apply(self, sol):
        """Put the solution's transforms into the framelets; returns the edge-data offset (mm)."""
        P, off = self.unpack(sol.x)
        for f, p in zip(self.sols, P):
            f.params = p
        return off

    def residuals_um(self, sol):
        """(n_obs, 2) residuals in µm of the current observations."""
        return sol.fun[:2 * len(self.obs)].reshape(-1, 2) * np.array([self.sigma_um[o.kind] for o in self.obs])[:, None]

    def covariance(self, sol):
        """The parameters' covariance, scaled by the unit-weight variance (≈ 1 after the components).

        With the priors on t_b, skew and rotation the normal matrix is regular: its inverse, not a
        pseudo-inverse (which gives an undetermined direction zero variance)."""
        dof = max(sol.fun.size - sol.x.size, 1)
        s0 = float(np.sqrt(np.sum(sol.fun ** 2) / dof))
        N = sol.jac.T @ sol.jac
        try:
            return s0, s0 ** 2 * np.linalg.inv(N)
        except np.linalg.LinAlgError:
            return s0, s0 ** 2 * np.linalg.pinv(N)


def _first_solutions(detected, film):
    """Each framelet's first transform (from its first map) and its marks as observations."""
    ref_a = float(film.reference_point(0.0)[0])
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
        sols.append(FrameletSolution(marks.index, Path(marks.path).name, marks.direction, marks.shape, x0, c, marks))
        j = len(sols) - 1
        for tooth in marks.teeth:
            _, a_edge, b_a, b_b = film.sawteeth[film.sawteeth[:, 0] == tooth.number][0]
            for px, b, corner in zip(tooth.corners_px, (b_a, b_b), "ab"):
                if np.isfinite(px).all():
                    obs.append(Observation("tooth", j, tooth.number, px, a_edge, b, corner=corner))
        for g in marks.gray_scales:
            if g.number_ok:
                n = g.number + 1000 * np.round((ref - g.number) / 1000)
                obs.append(Observation("ref", j, int(g.number), g.reference_px, ref_a, float(n)))
        # the format edges are platen edges at a = ∓27.5 mm: two points of each fitted line, a only
        for line, a_edge in zip(marks.format_edges, (-film.format_edge_a_mm, film.format_edge_a_mm)):
            for vv in (0.15 * marks.shape[0], 0.85 * marks.shape[0]):
                obs.append(Observation("edge", j, 0, np.array([line.u_at(vv), vv]), a_edge, np.nan))
    return sols, obs


def _with_overlap_ties(problem, sol, film, scale):
    """Neighbours registered through their overlap (a wide search — a framelet with few marks may
    be several pixels off — then a close one), solved again with the tie points after each."""
    n_marks = len(problem.obs)
    for su, sv in ((16, 8), (4, 3)):
        tie_stats = {}       # of the last (close) search: patches tried and matched per neighbour pair
        ties = overlap_ties(problem.sols, film, scale, search_u=su, search_v=sv, stats=tie_stats)
        problem.set_observations(problem.obs[:n_marks] + ties)
        sol = problem.solve(sol.x)
        problem.apply(sol)
    return sol, tie_stats


def _without_outliers(problem, sol):
    """Marks that disagree with the rest (a notch leg over a shadow, a speck of dust), beyond 4
    robust σ, dropped and the adjustment solved again; returns (solution, dropped, robust σ µm)."""
    rr = problem.residuals_um(sol)
    kinds = np.array([o.kind for o in problem.obs])
    mag = np.hypot(rr[:, 0], rr[:, 1])
    sigma = 1.4826 * np.median(mag[kinds != "edge"]) / 1.1774 + 1e-3
    drop = (mag > 4 * sigma * 1.1774) & (kinds != "edge") & (kinds != "tie")
    dropped = [problem.obs[i] for i in np.flatnonzero(drop)]
    if dropped:
        problem.set_observations([o for i, o in enumerate(problem.obs) if not drop[i]])
        sol = problem.solve(sol.x)
    return sol, dropped, sigma


def _variance_components(problem, sol, rounds=3):
    """Each kind's σ from its residuals, the redundancy shared out evenly (Helmert's estimate,
    simplified); three rounds converge to a few per cent."""
    sig = problem.sigma_um
    for _ in range(rounds):
        kinds = np.array([o.kind for o in problem.obs])
        rr = sol.fun[:2 * len(problem.obs)].reshape(-1, 2)
        share = max(sol.fun.size - sol.x.size, 1) / sol.fun.size
        for kind in sig:
            m = kinds == kind
            if m.sum() >= 5:
                r2 = rr[m, 0] ** 2 if kind == "edge" else rr[m].ravel() ** 2
                sig[kind] = float(np.clip(sig[kind] * np.sqrt(r2.mean() / share), 0.05, 50.0))
        sol = problem.solve(sol.x)
    return sol


def _touches(o, bad):
    """A ref or tie of a refuted framelet: what it says is not to be believed."""
    return o.kind in ("ref", "tie") and (o.framelet in bad or (o.kind == "tie" and o.other in bad))


def _mark_row(o, sols, off, pitch, res_um):
    """A mark's row of ``marks.csv``: its file pixel, photo mm and residual (µm)."""
    fpx = sols[o.framelet].marks.to_file_px(o.px)
    return {"file": sols[o.framelet].file, "kind": "sawtooth" if o.kind == "tooth" else "gray-scale reference",
            "number": o.number, "corner": o.corner, "u_px": float(fpx[0]), "v_px": float(fpx[1]),
            "a_mm": float(o.a_mm), "b_mm": float(o.b if o.kind == "tooth" else off + o.b * pitch),
            "residual_a_um": float(res_um[0]), "residual_b_um": float(res_um[1])}


def adjust(photo_dir, detected, film, scale, _check_jacobian=None):
    """Least squares over all marks: each framelet's (x, y, skew, t_a, t_b) and the edge-data offset.

    The stages: first transforms from the framelets' first maps (:func:`_first_solutions`);
    solved on the marks; overlap ties with the neighbours (:func:`_with_overlap_ties`); outlying
    marks dropped (:func:`_without_outliers`); each kind's σ estimated (:func:`_variance_components`);
    framelets whose own observations refute them solved again without their refs and ties
    (:func:`_refuted_framelets`); the covariance, and a framelet whose corners it does not hold to
    :data:`MAX_CORNER_SIGMA_UM` marked unusable.
    """
    pitch = film.ed["unit_pitch_mm"]
    sols, obs = _first_solutions(detected, film)
    if not sols:
        raise InputError(photo_dir, "no framelet could be reduced")
    # the edge-data offset: b of the reference point of number 0 (running count)
    b0 = [sols[o.framelet].canonical_to_photo(o.px)[1] - o.b * pitch for o in obs if o.kind == "ref"]
    off0 = float(np.median(b0)) if b0 else 0.0
    problem = _Adjustment(sols, obs, film, pitch)
    # each framelet needs marks enough for its 5 parameters; the rest keep their first map
    sol = problem.solve(np.r_[np.concatenate([f.params for f in sols]), off0])
    problem.apply(sol)
    sol, tie_stats = _with_overlap_ties(problem, sol, film, scale)
    sol, dropped, sigma = _without_outliers(problem, sol)
    sol = _variance_components(problem, sol)
    off = problem.apply(sol)
    if _check_jacobian is not None:            # tests: the analytic Jacobian against differences
        _check_jacobian(problem.resid, problem.jac, sol.x, [o.kind for o in problem.obs])
    verdict = _refuted_framelets(sols, problem.obs, dropped, tie_stats, film, scale, off, pitch)
    # what a refuted framelet's refs and ties say is not to be believed: they would pull the
    # photograph's edge-data offset and its neighbours; solved again without them, the framelet
    # keeps its own sawteeth and edges, and its covariance says how little that determines
    bad = {j for j, why in verdict.items() if why}
    if bad and any(_touches(o, bad) for o in problem.obs):
        problem.set_observations([o for o in problem.obs if not _touches(o, bad)])
        sol = problem.solve(sol.x)
        off = problem.apply(sol)
    sigma0, cov = problem.covariance(sol)
    corner = _corner_sigma_um(sols, cov)
    obs = problem.obs
    n_marks, _ = _marks_per_framelet(obs, len(sols))
    for j, f in enumerate(sols):
        f.n_marks = int(n_marks[j])
        f.n_ties = sum(1 for o in obs if o.kind == "tie" and j in (o.framelet, o.other))
        f.sigma_corner_um = float(corner[j])
        if not verdict[j] and corner[j] > MAX_CORNER_SIGMA_UM:
            verdict[j] = (f"σ at its corners {corner[j]:.1f} µm, above {MAX_CORNER_SIGMA_UM:g} µm: not determined "
                          f"by its {f.n_marks} marks and {f.n_ties} overlap ties")
        f.usable, f.reason = not verdict[j], verdict[j]
    rows = [_mark_row(o, sols, off, pitch, rr) for o, rr in zip(obs, problem.residuals_um(sol))
            if o.kind not in ("edge", "tie")]
    rejected = []
    for o in dropped:              # their residuals against the final transforms
        f = sols[o.framelet]
        pa, pb, _, _ = affine_point(f.params[None, :], (np.asarray(o.px, float) - f.centre_px)[None, :])
        b_true = o.b if o.kind == "tooth" else off + o.b * pitch
        rejected.append(_mark_row(o, sols, off, pitch, ((pa[0] - o.a_mm) * 1e3, (pb[0] - b_true) * 1e3)))
    good = [m for m in rows if sols[[f.file for f in sols].index(m["file"])].usable]
    mark_r = np.array([[m["residual_a_um"], m["residual_b_um"]] for m in good]).reshape(-1, 2)
    red = PhotoReduction(Path(photo_dir), sols, [], rows, float(off),
                         float(np.sqrt(np.mean(mark_r ** 2))) if mark_r.size else float("nan"),
                         covariance=cov, sigma0=sigma0, sigma_um=dict(problem.sigma_um), rejected_marks=rejected)
    for o in dropped:
        red.problems.append({"file": sols[o.framelet].file, "problem": f"{'sawtooth' if o.kind == 'tooth' else 'gray scale'} "
                             f"{o.number} disagrees with the other marks by more than 4 σ ({4 * sigma:.1f} µm): not used"})
    red.n_ties = sum(1 for o in obs if o.kind == "tie")
    for f in sols:
        if not f.usable:
            red.problems.append({"file": f.file, "problem": f"unusable: {f.reason}; its area is masked in the "
                                 "composite and no reading is taken from it"})
        elif f.n_marks < 2:
            red.problems.append({"file": f.file, "problem": f"only {f.n_marks} marks besides the format edges, "
                                 f"{f.n_ties} overlap ties: usable, corner σ {f.sigma_corner_um:.1f} µm"})
    return red


# σ of a framelet's image corners above which it is not determined. The error model: a feature is
# pointed to 4 m on the Moon, ≈ 5 µm on the 80 mm camera's film from the sites' 50–60 km; a
# framelet held by its marks and ties is at 0.5–2 µm there at the ¼-scale fixture (marks of
# 0.05–0.1 px of 13.9 µm, a few per framelet; less at full scale). A transform known worse than the
# pointing would dominate every reading on the framelet, and that error is shared by all of them —
# it does not average out over features — so beyond it the framelet gives no reading; a framelet
# that nothing but the priors holds is at hundreds of µm to mm (the t_b prior), far past it.
MAX_CORNER_SIGMA_UM = 5.0
# a framelet with no mark of its own is held by its overlap ties only if they are this many, over
# at least half its scan line
MIN_TIES_ALONE = 6


def _corner_sigma_um(sols, cov):
    """Largest σ (a or b, µm) over each framelet's four image corners, from the covariance."""
    out = []
    for j, f in enumerate(sols):
        rows, cols = f.shape
        Jc = f.photo_jacobian(np.array([[0.0, 0.0], [cols - 1.0, 0.0], [0.0, rows - 1.0], [cols - 1.0, rows - 1.0]]))
        C = cov[5 * j:5 * j + 5, 5 * j:5 * j + 5]
        var = np.einsum("nip,pq,niq->ni", Jc, C, Jc)
        out.append(float(np.sqrt(max(var.max(), 0.0)) * 1e3))
    return np.array(out)


def _marks_per_framelet(obs, nf):
    """Per framelet, its marks (sawteeth and gray-scale references) and its references among them,
    counted as marks, not observations: a notch's two corners, 0.216 mm apart, are one mark."""
    marks, refs = np.zeros(nf, int), np.zeros(nf, int)
    for j, kind, _ in {(o.framelet, o.kind, o.number) for o in obs if o.kind in ("tooth", "ref")}:
        marks[j] += 1
        refs[j] += kind == "ref"
    return marks, refs


def _refuted_framelets(sols, obs, dropped, tie_stats, film, scale, off, pitch):
    """Framelets (positions in ``sols``) whose own observations are not to be believed:
    {j: reason, or "" when none}.

    From what the adjustment kept, not from what detection found: the sawteeth and gray-scale
    references left after the outlier rejection (gray scales all rejected while sawteeth or ties
    hold it: foreign edge data), the overlap ties (textured overlaps that match nowhere), no mark
    and no tie at all, and a transform beyond what a re-recording does. The posterior σ is judged
    afterwards (:data:`MAX_CORNER_SIGMA_UM`), once these are out of the adjustment.
    """
    nf = len(sols)
    marks, refs = _marks_per_framelet(obs, nf)
    ties = np.zeros(nf, int)
    tie_u = [[] for _ in range(nf)]          # where along the scan line each framelet's ties lie (px)
    for o in obs:
        if o.kind == "tie":
            ties[o.framelet] += 1
            ties[o.other] += 1
            tie_u[o.framelet].append(float(o.px[0]))
            tie_u[o.other].append(float(o.other_px[0]))
    # an overlap that is textured but matches nowhere: patches searched ≥ 4, none alike. A
    # framelet whose every overlap fails so, beside a neighbour that ties elsewhere (so it is the
    # neighbour that is in place), is not this ground: another photograph's, or a wrong place
    tied = {j for (j, j2), (tried, hit) in tie_stats.items() for j in (j, j2) if hit > 0}
    failed = {}
    for (j, j2), (tried, hit) in tie_stats.items():
        if tried >= 4 and hit == 0:
            failed.setdefault(j, []).append(j2)
            failed.setdefault(j2, []).append(j)
    # marks with an observation rejected (one corner of a notch is enough: its corners disagree)
    n_dropped, _ = _marks_per_framelet(dropped, nf)
    out = {}
    for j, f in enumerate(sols):
        why = ""
        tie_span = np.ptp(tie_u[j]) / f.shape[1] if ties[j] else 0.0      # of its scan line
        held_by_ties = ties[j] >= MIN_TIES_ALONE and tie_span >= 0.5
        d_refs = [o for o in dropped if o.kind == "ref" and o.framelet == j]
        x, y, sk = f.params[:3]
        mag_err = f.magnification(film, scale) / film.magnification - 1
        if d_refs and refs[j] == 0 and (marks[j] > 0 or ties[j] > 0):
            db = [(sols[j].canonical_to_photo(o.px)[1] - off - o.b * pitch) * 1e3 for o in d_refs]
            why = (f"its gray scales lie {np.median(db):+.0f} µm off this photograph's edge-data sequence where its "
                   f"{'sawteeth' if marks[j] else 'overlap ties'} place it: a framelet of another photograph (foreign)?")
        elif j in failed and j not in tied and any(k in tied for k in failed[j]):
            why = ("its overlap with " + " and ".join(sols[k].file for k in failed[j]) +
                   " matches nowhere (textured patches, none alike): not the same ground — another photograph's "
                   "(foreign), mirrored or swapped, or too degraded to match")
        elif marks[j] == 0 and ties[j] == 0:
            why = "no sawtooth or gray-scale reference kept and no overlap tie: its place is not determined by marks"
        elif 0 < marks[j] <= n_dropped[j] and not held_by_ties:
            # its own marks contradict each other, so they say nothing of which is right: only
            # ties could. A blurred framelet whose two sawteeth disagreed by 20 µm kept the wrong
            # one and was measured 18 µm off at a corner σ of 2.3 µm
            why = (f"its marks disagree ({n_dropped[j]} rejected, {marks[j]} kept) and its {ties[j]} overlap ties "
                   f"span {tie_span:.0%} of its scan line (≥ {MIN_TIES_ALONE} "
                   "over half needed to say which mark is right): its place is not determined")
        elif marks[j] == 0 and not held_by_ties:
            # the priors on rotation and scale, not the data, would then give its σ: a blurred
            # framelet held so was measured 81 µm off at a corner σ of 3.5 µm
            why = (f"no sawtooth or gray-scale reference kept, and its {ties[j]} overlap ties span "
                   f"{tie_span:.0%} of its scan line (≥ {MIN_TIES_ALONE} over half needed): "
                   "its rotation and scale along the line are not determined")
        elif abs(mag_err) > 0.05 or abs(np.arctan2(y, x)) > MAX_ROTATION_RAD or abs(sk) > 0.01:
            why = (f"transform out of what a re-recording does (magnification {mag_err:+.1%} from nominal, rotation "
                   f"{np.arctan2(y, x):+.3f} rad, skew {sk:+.4f})")
        out[j] = why
    return out
