"""Measuring on the scans: find features, carry them to every photograph, read them (``lunarshape measure``).

What Jones (1969, "Feature selection and size", "Film reading procedures") did by eye at the
comparator, from the framelet scans of a site alone — no truth file is read:

1. **Film reduction** of every photograph (:func:`framelets.photo.reduce_photo`, or one already
   done, passed in ``reductions``): each framelet's pixel → photo-mm transform and its covariance.
   A photograph without scans, whose reduction fails, or whose scans are of another camera (their
   size does not fit the site's camera), is reported and left out; so are framelets the reduction
   found unusable.
2. **Selection** on every photograph but the first and last of a sequence (Jones: none new there):
   about ``per_photo`` new point-like, well-textured features (:mod:`framelets.features`), denser
   near the principal line, away from those already carried onto the photograph, never in a
   shadow, a saturated area, across a framelet seam, in a masked framelet or on the edge data.
3. **Transfer** to every other photograph the feature falls on, nearest in time first: the
   position predicted from the states, the attitude and the ground point (first the ray's
   meeting with a sphere of the guessed terrain radius, then the forward intersection of the
   readings so far), the window resampled into the target framelet's pixel geometry through both
   framelets' transforms and the photo-to-photo map, a search by normalised cross-correlation,
   then least-squares matching (:mod:`framelets.lsm`, Gruen 1985) on the framelet that holds the
   window whole (a window across a seam on both neighbours is dropped and reported). Each
   reading's covariance: the matching's own (pixels → mm through the framelet's transform) plus
   the film reduction's (:meth:`~framelets.photo.PhotoReduction.reading_covariance`).
4. **Blunders**: every feature's readings are intersected (:func:`closure`) and a reading whose
   2-D residual statistic exceeds the χ²₂ bound is rejected, worst first, while three or more
   photographs remain (closure). What the geometry gets wrong for a whole photograph is solved
   with the ground points, not taken for a blunder: a small rotation of its camera (a start
   attitude 0.03 rad off turns and tilts the bundle of rays) and a time correction (a truncated
   exposure time moves the station up to 95 m along the track, a shift with a parallax) — one
   robust least-squares solution (:func:`pipeline.geometry.site_geometry.photo_corrections`). Then a
   **second pass** after a first attitude solution (:func:`pipeline.jones.procedure.reduce_site` on the
   first-pass readings): every reading re-predicted, the rejected and the missed re-matched in a
   smaller search area, and screened again with the solved attitude. A feature left on fewer
   than ``min_photos`` photographs is dropped.
5. **Error model** (:func:`matching_noise`): σ² = k·σ²_LSM + σ²_floor from the closure of the
   second pass, a variance component estimate — Gruen's covariance follows the window's texture
   but not what differs between two views — alternated with the screening (a blunder still held
   inflates the variances that would reject it).

Predictions: from the states centred on the exposure (:func:`pipeline.geometry.orbit.at_exposure`, as the
reduction does), the start attitude, and a ground point on a sphere of the radius of the features
intersected so far; each photograph's recent offsets from its predictions (median) re-centre the
narrow searches, and a failed narrow search is tried once wide.

Pixels: the scans are matched at a pyramid level (``MeasureOptions.level``): the coarsest whose
blur stays ≥ 2.5 of its pixels — level 0 at ¼ scale (1.5 px), level 1 at 25 µm (6 px of the
file, 3 at the level), where the blurred scan holds nothing its half-resolution copy does not
and matching costs a quarter. Every position written (``matching.csv``, the readings) is in the
file's pixels; level pixel x is file pixel 2^L·x (``cv2.pyrDown``'s sampling).

Writes a site directory for ``reduce``: ``measurements.csv`` (SPEC contract), copies of
``site.toml``, ``states.csv`` and the camera file, ``film_covariance.npz``, ``matching.csv``
(every reading tried, with status and reason), ``problems.csv`` and ``chips.png``.

What it achieves on the six sample sites, and how each choice above was measured, is in
``bench/RESULTS.md`` ("Measuring on the scans").

References
----------
Jones 1969, "Feature selection and size", "Film reading procedures"; Gruen 1985, "Adaptive least
squares correlation"; Baarda 1968 (data snooping); Förstner 1979, "Ein Verfahren zur Schätzung
von Varianz- und Kovarianzkomponenten" (variance components).
"""
import copy
import dataclasses
import logging
import os
import shutil
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
import numpy as np
from pipeline.errors import InputError
from pipeline.io.filmcov import FILE as FILM_COV_FILE, write_film_covariance
from pipeline.io.site import MEASUREMENT_COLUMNS, find_camera, read_site, read_states
from pipeline.io.files import write_csv, write_json
from pipeline.io.progress import quiet
from pipeline.geometry.site_geometry import SiteGeometry, intersect_points
from pipeline.measuring.options import CARRY_MARGIN_MM, HALF_WINDOW_PX, MATCH_COLUMNS, MAX_MATCH_SIGMA_PX, MeasureOptions, REFERENCE_SIGMA_PX
from pipeline.measuring.closure import matching_noise, screen

#: the first pass's scratch site in the temporary directory, named by the process (swept when it died)
TEMPORARY_PREFIX = "lunarshape-measure-"


log = logging.getLogger("lunarshape.measure")


@dataclass
class Reading:
    framelet: int
    uv_px: np.ndarray
    ab_mm: np.ndarray
    cov_mm: np.ndarray               # total: matching + film
    sigma_match_mm: float
    status: str = "accepted"         # accepted | rejected | reference
    reason: str = ""
    ncc: float = float("nan")
    ncc_final: float = float("nan")
    sigma_px: float = float("nan")
    test: float = float("nan")
    pass_no: int = 1
    cov_match_px: np.ndarray = None  # the matching's own covariance (px²), before the error model
    residual_mm: np.ndarray = None   # its closure residual (reading − model, ideal coordinates)
    relief: object = None            # _Relief: what the match estimated of the relief bump, when modelled


@dataclass
class _Relief:
    """A match that estimated the relief bump (level pixels: its move ``match.relief_px`` and
    variance ``match.relief_var_px2``) and its parallax of height, ``e_px`` (level px per 10 m)."""

    match: object
    e_px: np.ndarray

    @property
    def per10(self):
        return float(np.linalg.norm(self.e_px))


@dataclass
class Feature:
    fid: str
    ref_photo: str
    ref_framelet: int
    ref_uv: np.ndarray
    X_km: np.ndarray
    readings: dict = field(default_factory=dict)     # photo id → Reading
    tried: dict = field(default_factory=dict)        # photo id → Reading (failed attempts)

    def accepted(self):
        return {p: r for p, r in self.readings.items() if r.status in ("accepted", "reference")}


def _matching_level(opt, scale):
    """(pyramid level matched on, total Gaussian σ in that level's pixels) at scan ``scale``."""
    blur_file = opt.blur_px if opt.blur_px is not None else opt.px(scale, 1.5, 0.0)
    level = opt.level if opt.level is not None else max(0, int(np.floor(np.log2(max(blur_file, 1e-9) / 2.5))))
    return level, blur_file / 2 ** level


def _to_float16(img):
    """``img`` as float16, rounded to nearest as numpy's ``astype`` rounds (bit for bit), by OpenCV:
    11× faster on a ¼-scale framelet (numpy converts element by element in software)."""
    import cv2
    return cv2.multiply(np.ascontiguousarray(img), 1.0, dtype=cv2.CV_16F)


def _to_float32(img):
    """``img`` (float16) as float32, exactly, by OpenCV (9× faster than numpy's ``astype``)."""
    import cv2
    return cv2.multiply(np.ascontiguousarray(img), 1.0, dtype=cv2.CV_32F)


class _Scans:
    """Framelet images of the site at pyramid level ``level``, loaded on demand or handed over by
    the film reduction that decoded them (:meth:`prime`), the most recent kept. Pixel x of level
    L is file pixel 2^L·x (``cv2.pyrDown``'s sampling); ``blur_px`` is the total Gaussian σ
    wanted, in level pixels.

    Kept as float16 in [0, 1]: half the memory of float32, so that a whole site at 25 µm (IP-5:
    520 framelets of 16 Mpx, 8 MB each at level 1) fits the budget. Its spacing, at most 2⁻¹¹,
    is a 1.4·10⁻⁴ rms rounding, far below the film grain (about 10⁻²) and the 8-bit scan's own
    step (1/255). Users convert the crops they work on."""

    def __init__(self, site_dir, reductions, blur_px=0.0, level=0, budget_bytes=4 << 30, file_shape=None, film=None,
                 scale=1.0):
        self.site_dir, self.red, self.blur_px, self.level = Path(site_dir), reductions, blur_px, level
        self.film, self.scale = film, scale            # to read a scan as the film reduction does
        # as many as fit in the budget: the carrying visits the photographs about each new one in
        # turn, a window of about ten photographs sliding along the sequence, and a least-recently
        # used cache smaller than that window misses on nearly every visit (IP-5 at 25 µm with
        # float32 and room for 262 framelets: each decoded 2.6 times, half the measuring's time)
        rows, cols = file_shape or (next(iter(reductions.values())).framelets[0].shape if reductions else (1, 1))
        self.keep = max(30, int(budget_bytes * 4 ** level // (2 * rows * cols)))
        self.cache = OrderedDict()
        self.prime_s = 0.0              # time spent making level images of what the film reduction decoded

    def shape(self, file_shape):
        """Shape of a level image of a file of ``file_shape`` (pyrDown rounds up)."""
        r, c = file_shape
        for _ in range(self.level):
            r, c = (r + 1) // 2, (c + 1) // 2
        return r, c

    def _read(self, pid, sol):
        """The scan as the film reduction reads it (:func:`framelets.detect.load_scan`: 8 bits, the
        readout's dashed lines erased), so that a primed image and a read one are equal."""
        import cv2
        from framelets.detect import erase_readout_dashes
        img = cv2.imread(str(self.red[pid].photo_dir / sol.file), cv2.IMREAD_GRAYSCALE)
        if self.film is not None:
            erase_readout_dashes(img, self.film, self.scale)
        return img

    def cached_uint8(self, pid, sol):
        """Framelet ``sol`` of ``pid`` as uint8: from the cache if there (at level 0), else read from its file."""
        import cv2
        img = self.cache.get((pid, Path(sol.file).name)) if self.level == 0 else None
        # to the nearest gray level (numpy's float16 arithmetic, which it emulates, is 3× slower)
        return cv2.convertScaleAbs(img, alpha=255.0) if img is not None else self._read(pid, sol)

    def level_image(self, img01):
        """The level image (float16) of a decoded scan ``img01`` (float32 in [0, 1], file pixels)."""
        import cv2
        img = img01
        for _ in range(self.level):
            img = cv2.pyrDown(img)
        # pyrDown's kernel (1 4 6 4 1)/16 has σ = 1 px of the level it reads: Σ_l 4^-l in level-L px²
        pyr2 = sum(4.0 ** -l for l in range(1, self.level + 1))
        blur = np.sqrt(max(self.blur_px ** 2 - pyr2, 0.0))
        if blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur)
        return _to_float16(img)

    def _put(self, key, img):
        self.cache[key] = img
        self.cache.move_to_end(key)
        if len(self.cache) > self.keep:
            self.cache.popitem(last=False)

    def prime(self, pid, path, img01):
        """Keep the level image of the scan ``path`` of ``pid`` that the film reduction has just
        decoded (``img01`` as :func:`framelets.detect.load_scan` returns it), so it is not decoded twice."""
        t0 = time.perf_counter()
        self._put((pid, Path(path).name), self.level_image(img01))
        self.prime_s += time.perf_counter() - t0

    def image(self, pid, index):
        sol = self.red[pid].framelet(index)
        key = (pid, Path(sol.file).name)
        if key in self.cache:
            self.cache.move_to_end(key)
            return self.cache[key]
        # the film reduction's own conversion (load_scan), so a primed image and a read one are equal
        img = self.level_image(np.multiply(self._read(pid, sol), np.float32(1.0 / 255.0), dtype=np.float32))
        self._put(key, img)
        return img


class _AtLevel:
    """A framelet's pixel → photo map at pyramid level L: level pixel x is file pixel 2^L·x."""

    def __init__(self, sol, lv, shape):
        self.sol, self.lv, self.shape, self.index = sol, lv, shape, sol.index

    def pixel_to_photo_affine(self):
        P = self.sol.pixel_to_photo_affine().copy()
        P[:, :2] *= self.lv
        return P

    def file_to_photo(self, uv):
        return self.sol.file_to_photo(np.asarray(uv, float) * self.lv)


def _start_attitude(site, given):
    """Sequence → (swing, tilt, roll): the given one, else the site.toml's nominal values, else zero."""
    out = {}
    raw = {s.get("name"): s for s in site.raw.get("sequence", []) if isinstance(s, dict)}
    for name in site.sequences:
        if given and name in given:
            out[name] = tuple(float(x) for x in given[name])
        else:
            s = raw.get(name, {})
            out[name] = tuple(float(s.get(k, 0.0)) for k in ("swing_rad", "tilt_rad", "roll_rad"))
    return out


def _reduce_film(site_dir, site, pids, scale, reductions, problems, progress, on_scan=None):
    """Film reduction of every photograph with scans; returns photo id → PhotoReduction.
    ``on_scan(pid, path, image)`` receives each scan the film reduction decodes."""
    from framelets.film import FilmFormat
    from framelets.photo import framelet_files, reduce_photo
    from pipeline.io.progress import bar as progress_bar
    film = FilmFormat.from_camera(site.camera)
    out = {}
    for pid in progress_bar(pids, desc="film reduction", unit="photo", disable=not progress or quiet()):
        pdir = Path(site_dir) / "scans" / pid
        if not framelet_files(pdir):
            problems.append({"photo": pid, "file": str(pdir), "problem": "no scans of this photograph: not measured"})
            continue
        red = reductions.get(pid) if reductions is not None else None
        if red is None:
            try:
                red = reduce_photo(pdir, film, scale, progress=False,
                                   on_scan=None if on_scan is None else partial(on_scan, pid))
            except InputError as e:
                problems.append({"photo": pid, "file": str(e.path), "problem": f"film reduction failed: {e}"})
                continue
            if reductions is not None:
                reductions[pid] = red
        problems += [{"photo": pid, **p} for p in red.problems]
        if not red.usable:
            problems.append({"photo": pid, "file": str(pdir), "problem": "no usable framelet (film reduction "
                             "failed or scans of another camera): not measured"})
            continue
        out[pid] = red
    return film, out


class _Measurer:
    def __init__(self, site_dir, site, states, film, reds, scale, opt, scans=None):
        from framelets import lsm
        self.lsm = lsm
        self.site, self.states, self.film, self.reds, self.scale, self.opt = site, states, film, reds, scale, opt
        # pixel sizes are those of the level matched on: scale / 2^level behaves as the scan's scale
        self.level, self.blur = _matching_level(opt, scale)
        self.lv = 2 ** self.level
        self.s = scale / self.lv
        self.smooth = (opt.detect_smooth_px / self.lv if opt.detect_smooth_px is not None
                       else opt.px(self.s, 4.0, 1.0))
        if scans is None or scans.level != self.level or scans.blur_px != self.blur:
            scans = _Scans(site_dir, reds, self.blur, self.level, film=film, scale=scale)
        scans.red = reds
        self.scans = scans
        self.h = int(round(opt.half_window_px / self.lv if opt.half_window_px else opt.px(self.s, HALF_WINDOW_PX)))
        self.px_mm = film.scan_pixel_mm / film.magnification / self.s          # of a level pixel
        self.time = dict(zip(states.photo_id, states.time_s))
        self.frs = film.framelets()
        self.noise = (1.0, 0.0)          # (k, σ²_floor mm²) of the matching, estimated in the second pass
        self.shifts = {}                 # photo id → offsets of its matches from their predictions (mm)

    # -- pixels ↔ photo mm
    def at_level(self, pid, index):
        """Framelet ``index`` of ``pid`` as seen at the matching level (:class:`_AtLevel`)."""
        sol = self.reds[pid].framelet(index)
        return _AtLevel(sol, self.lv, self.scans.shape(sol.shape))

    def search_boxes(self, pid, ab, search_px):
        """Search areas for a window about predicted photo point ``ab``: on each usable framelet
        near it, the square of ``search_px`` clamped along the sweep's normal to where the window
        lies whole on the framelet's own film (framelet, centre uv, (radius u, radius v))."""
        red = self.reds[pid]
        k = int(np.floor((ab[1] - self.film.first_framelet_b_mm) / self.film.framelet_pitch_mm))
        out = []
        need = self.h * 1.05 + 2.5                      # px from the scan line's ends
        for i in (k - 1, k, k + 1):
            if i not in red.usable:
                continue
            sol = self.at_level(pid, i)
            P = sol.pixel_to_photo_affine()
            uv = np.linalg.solve(P[:, :2], ab - P[:, 2])
            b0 = self.frs[i].b_start_mm
            # rows of this framelet's own film, as distances (px) from the predicted point along v
            dv_px = P[1, 1]                             # mm of b per row (v runs along b)
            lo = (b0 - ab[1]) / dv_px + need            # rows below the point that are allowed
            hi = (b0 + self.film.scan_length_mm - ab[1]) / dv_px - need
            v_lo, v_hi = max(-search_px, lo), min(search_px, hi)
            if v_hi - v_lo < 1.0:
                continue
            rows, cols = sol.shape
            if not (need + search_px <= uv[0] <= cols - need - search_px - 1):
                continue
            c = uv + [0.0, 0.5 * (v_lo + v_hi)]
            out.append((i, c, (search_px, 0.5 * (v_hi - v_lo))))
        return out

    def reading(self, pid, fr, uv, cov_px, reference=False):
        """Photo mm and covariance (matching + film) of a reading at file pixel ``uv`` (``cov_px``
        in file px²): the matching part k·Σ_LSM + σ²_floor·I (:func:`matching_noise`), or Σ as
        given for a reference."""
        ab, Cm, Cf = self.reading_parts([(pid, fr, uv, cov_px)])
        k, floor2 = (1.0, 0.0) if reference else self.noise
        Cm = Cm[0] * k + floor2 * np.eye(2)
        return ab[0], Cm + Cf[0], float(np.sqrt(np.trace(Cm) / 2))

    def reading_parts(self, items):
        """Photo mm of readings and the two parts of their covariance, unscaled: the matching's
        L Σ Lᵀ (L the framelet's pixel → mm affine) and the film reduction's, (n, 2) and
        (n, 2, 2) each, for ``items`` (photo id, framelet, file pixel uv, Σ in file px²) — by
        framelet, each framelet's readings at once."""
        n = len(items)
        ab, Cm, Cf = np.empty((n, 2)), np.empty((n, 2, 2)), np.empty((n, 2, 2))
        groups = {}
        for i, (pid, fr, _, _) in enumerate(items):
            groups.setdefault((pid, fr), []).append(i)
        for (pid, fr), idx in groups.items():
            red = self.reds[pid]
            sol = red.framelet(fr)
            L = sol.pixel_to_photo_affine()[:, :2]
            uv = np.array([items[i][2] for i in idx], float).reshape(-1, 2)
            cov = np.array([items[i][3] for i in idx], float).reshape(-1, 2, 2)
            ab[idx] = sol.file_to_photo(uv)
            Cm[idx] = L @ cov @ L.T
            Cf[idx] = red.reading_covariance(fr, uv[:, 0], uv[:, 1])
        return ab, Cm, Cf

    # -- selection
    def select(self, pid, n, taken_ab):
        from framelets.features import candidates, choose, framelet_region, selection_mask
        red = self.reds[pid]
        uv_all, ab_all, sc_all, fr_all = [], [], [], []
        for i in sorted(red.usable):
            img = _to_float32(self.scans.image(pid, i))
            sol = self.at_level(pid, i)
            region = framelet_region(sol, self.film, img.shape, self.h, self.s)
            mask = selection_mask(img, region, self.h)
            uv, eig, con = candidates(img, mask, self.h, max_n=60, blob_px=np.sqrt(max(self.smooth ** 2 - self.blur ** 2, 1.0)))
            if len(uv) == 0:
                continue
            uv_all.append(uv * self.lv)                       # file pixels (an integer level pixel)
            ab_all.append(sol.file_to_photo(uv.astype(float)))
            sc_all.append(eig)
            fr_all.append(np.full(len(uv), i))
        if not uv_all:
            return []
        uv, ab, sc, fr = map(np.concatenate, (uv_all, ab_all, sc_all, fr_all))
        idx = choose(ab, sc, n, self.opt.sigma_b_mm, min_separation_mm=2.0, taken_ab_mm=taken_ab,
                     min_score=np.percentile(sc, 25))
        return [(int(fr[i]), uv[i], ab[i]) for i in idx]

    # -- transfer
    def match(self, f, pid, X, search_px, pass_no):
        """Predict feature ``f`` on photograph ``pid`` from ground point X and match it there.

        Returns a Reading (status accepted or rejected with a reason) or None when the feature does
        not fall on the photograph."""
        ref = self.reds[f.ref_photo].framelet(f.ref_framelet)
        ab_j = f.readings[f.ref_photo].ab_mm      # the reference pixel in photo mm, converted once
        # the parallax of height (with relief): how a higher ground point moves on this
        # photograph, less how its move on the reference maps here (photo mm per 10 m): along the base
        ab_pred, ahead, Jjk, e_ab = self.geom.transfer(f.ref_photo, pid, ab_j, X,
                                                       rise_km=0.01 if self.opt.relief else None)
        if not ahead or not self.site.camera.in_format(ab_pred[0], ab_pred[1], 1.0):
            return None
        ab_k = ab_pred + self.photo_shift(pid)
        boxes = self.search_boxes(pid, ab_k, search_px)
        if not boxes:
            return Reading(-1, np.full(2, np.nan), ab_k, np.eye(2), np.nan, "rejected",
                           "window crosses a framelet seam or a masked framelet: not matched", pass_no=pass_no)
        Lj = ref.pixel_to_photo_affine()[:, :2]
        searches, e_pxs = [], []
        for fr, centre, radius in boxes:
            Lk = self.reds[pid].framelet(fr).pixel_to_photo_affine()[:, :2]
            search = (self.scans.image(pid, fr), centre, np.linalg.solve(Lk, Jjk @ Lj), radius)
            if self.opt.relief:
                e_pxs.append(np.linalg.solve(Lk, e_ab) / self.lv)          # level pixels per 10 m
                search += ((e_pxs[-1], self.smooth * self.opt.relief),)
            searches.append(search)
        # on the level's pixels (the affine between two scans is the same at every level)
        k, m = self.lsm.match_any(self.scans.image(f.ref_photo, f.ref_framelet), f.ref_uv / self.lv, searches,
                                  self.h, min_ncc=self.opt.min_ncc,
                                  weight_sigma_px=None if not self.opt.weight_sigma else self.opt.weight_sigma * self.h)
        fr_k = boxes[k][0] if k >= 0 else boxes[0][0]
        uv_k = (boxes[k][1] if k >= 0 else boxes[0][1]) * self.lv
        level_match, m = m, self.in_file_px(m)
        sol_k = self.reds[pid].framelet(fr_k)
        if not m.ok:
            return Reading(fr_k, uv_k, ab_k, np.eye(2), np.nan, "rejected", f"matching: {m.reason}",
                           ncc=m.ncc, pass_no=pass_no)
        # the matched window must lie on this framelet's own film (never across its seam)
        b_m = sol_k.file_to_photo(m.uv_px)[1]
        b0 = self.frs[fr_k].b_start_mm
        if min(b_m - b0, b0 + self.film.scan_length_mm - b_m) < (self.h + 1) * self.px_mm:
            return Reading(fr_k, m.uv_px, ab_k, np.eye(2), np.nan, "rejected",
                           "matched window crosses a framelet seam", ncc=m.ncc, pass_no=pass_no)
        if m.sigma_px > MAX_MATCH_SIGMA_PX * self.lv:
            return Reading(fr_k, m.uv_px, ab_k, np.eye(2), np.nan, "rejected",
                           f"matching: σ {m.sigma_px / self.lv:.2f} px above {MAX_MATCH_SIGMA_PX:g} px (too little "
                           "texture in the window)", ncc=m.ncc, pass_no=pass_no)
        ab, C, s_match = self.reading(pid, fr_k, m.uv_px, m.cov_px)
        self.shifts.setdefault(pid, []).append(ab - ab_pred)
        return Reading(fr_k, m.uv_px, ab, C, s_match, "accepted", "", m.ncc, m.ncc_final, m.sigma_px,
                       pass_no=pass_no, cov_match_px=m.cov_px,
                       relief=_Relief(level_match, e_pxs[max(k, 0)]) if self.opt.relief else None)

    def in_file_px(self, m):
        """A match on the level's pixels as one on the file's (level pixel x is file pixel 2^L·x)."""
        return dataclasses.replace(m, uv_px=m.uv_px * self.lv, cov_px=m.cov_px * self.lv ** 2)

    def joint_relief(self, f):
        """One relief bump for the feature, seen by each photograph through its own parallax.

        Each match estimates its bump's move q_k (px) alone, and a photograph near the reference
        (small parallax c_k, px per 10 m) sees it hardly at all, so its q_k mostly adds noise to
        the point. The bump is a property of the ground: its height β (in 10 m) is their
        least-squares common value (:func:`framelets.lsm.common_bump`), and every accepted
        reading becomes its match with q = β c_k given (:meth:`framelets.lsm.Match.with_relief`,
        no second matching). Returns β, or None when fewer than two matches estimated it."""
        est = [(p, r) for p, r in f.readings.items() if r.status == "accepted" and r.relief is not None
               and r.relief.match.relief_var_px2 > 0 and r.relief.per10 > 0]
        if len(est) < 2:
            return None
        beta, _ = self.lsm.common_bump([r.relief.match.relief_px for _, r in est],
                                       [r.relief.match.relief_var_px2 for _, r in est],
                                       [r.relief.per10 for _, r in est])
        for p, r in est:
            # the match with the bump given: the linearised solution of its own normal equations
            # (framelets.lsm.Match.with_relief), on the level's pixels, then the file's
            m = self.in_file_px(r.relief.match.with_relief(beta * r.relief.per10, r.relief.e_px))
            r.ab_mm, r.cov_mm, r.sigma_match_mm = self.reading(p, r.framelet, m.uv_px, m.cov_px)
            r.uv_px, r.cov_match_px, r.sigma_px = m.uv_px, m.cov_px, m.sigma_px
            r.relief = None                        # given now, not estimated
        self.refine(f)
        return beta

    def set_noise(self, k, floor2_mm2, features):
        """Adopt the matching error model (k, σ²_floor) and recompute every accepted reading's covariance."""
        self.noise = (k, floor2_mm2)
        rs = [(p, r) for f in features for p, r in f.readings.items() if r.status == "accepted"]
        if not rs:
            return
        ab, Cm, Cf = self.reading_parts([(p, r.framelet, r.uv_px, r.cov_match_px) for p, r in rs])
        Cm = Cm * k + floor2_mm2 * np.eye(2)
        s_match = np.sqrt(np.trace(Cm, axis1=1, axis2=2) / 2)
        for (_, r), abi, Ci, si in zip(rs, ab, Cm + Cf, s_match):
            r.ab_mm, r.cov_mm, r.sigma_match_mm = abi, Ci, float(si)

    def photo_shift(self, pid, last=40, least=5):
        """Median offset (mm) of the recent matches on ``pid`` from their predictions.

        What the start attitude and the states get wrong is nearly common to a photograph's
        features (a time error moves the whole photograph along the track); removing it keeps
        the narrow searches centred. Zero until ``least`` matches are known."""
        d = self.shifts.get(pid, [])[-last:]
        return np.median(d, axis=0) if len(d) >= least else np.zeros(2)

    def refine(self, f):
        """Forward intersection of the accepted readings (the ground point for predictions)."""
        acc = f.accepted()
        if len(acc) < 2:
            return
        pids = list(acc)
        X, ok = intersect_points(self.geom, pids, np.zeros(len(pids)), np.array([acc[p].ab_mm for p in pids]),
                                 np.array([acc[p].cov_mm for p in pids]), f.X_km[None])
        X = X[0]
        if ok[0] and np.all(np.isfinite(X)) and abs(np.linalg.norm(X) - np.linalg.norm(f.X_km)) < 20.0:
            f.X_km = X

    def carry(self, f, pids, search_first, search_later, pass_no, only=None):
        """Match feature ``f`` on photographs ``pids``, nearest in time to its reference first."""
        t0 = self.time[f.ref_photo]
        pids = self.geom.may_see(f.X_km, [p for p in pids if p != f.ref_photo and (only is None or p in only)],
                                 CARRY_MARGIN_MM)
        for pid in sorted(pids, key=lambda p: abs(self.time[p] - t0)):
            narrow = len(f.accepted()) >= 2
            r = self.match(f, pid, f.X_km, search_later if narrow else search_first, pass_no)
            if narrow and search_later != search_first and r is not None and r.status == "rejected" and \
                    r.reason.startswith(("matching: correlation", "matching: ambiguous", "matching: moved")):
                r = self.match(f, pid, f.X_km, search_first, pass_no)   # the wide search once more
            if r is None:
                f.readings.pop(pid, None)
                continue
            f.readings[pid] = r
            if r.status == "accepted":
                self.refine(f)

    def set_reference_sigma(self, f):
        """The reference reading's σ: its pixel *is* the feature's point, so its matching part is
        nil by definition (a floor of :data:`REFERENCE_SIGMA_PX`) and each match carries the
        relative error of both windows; plus the film reduction's part."""
        ref = f.readings[f.ref_photo]
        s_px = REFERENCE_SIGMA_PX * self.lv                   # in file pixels
        ab, C, sm = self.reading(f.ref_photo, f.ref_framelet, f.ref_uv.astype(float), np.eye(2) * s_px ** 2,
                                 reference=True)
        ref.ab_mm, ref.cov_mm, ref.sigma_match_mm, ref.sigma_px = ab, C, sm, s_px


def _photos_by_sequence(site, measured):
    return {s: [p for p in ps if p in measured] for s, ps in site.sequences.items()}


def measure_site(site_dir, out_dir, scale=None, options=None, reductions=None):
    """Find, carry and read features on the scans of a site; write a site directory for ``reduce``.

    Parameters
    ----------
    site_dir : site directory with ``site.toml``, ``states.csv``, the camera and ``scans/<photo>/``
    out_dir : directory to write (created; the caller publishes it, e.g. through ``OutputSet``)
    scale : scan resolution relative to 25 µm per pixel; None reads it from the scans' image size
        (every photograph's; a photograph scanned at another resolution than most is reported and
        left out)
    options : :class:`MeasureOptions`
    reductions : dict photo id → PhotoReduction, reused and filled (film reductions already done)

    Returns
    -------
    (out_dir, problems, summary)
    """
    opt = options or MeasureOptions()
    site_dir, out_dir = Path(site_dir), Path(out_dir)
    site = read_site(site_dir)
    states = read_states(site_dir / "states.csv", site)
    pids = [p for ps in site.sequences.values() for p in ps]
    problems = []
    # the film reduction hands its decoded scans to the measuring's cache (at the site's scale,
    # from the first photograph's scan size when not given; a photograph at another is not kept)
    scans = _primed_scans(site_dir, site, pids, scale, opt)
    t0 = time.perf_counter()
    film, reds = _reduce_film(site_dir, site, pids, scale, reductions if reductions is not None else {},
                              problems, opt.progress, on_scan=None if scans is None else scans.prime)
    t_film = time.perf_counter() - t0 - (scans.prime_s if scans is not None else 0.0)
    t0 = time.perf_counter()
    scale = _one_scale(site_dir, reds, scale, problems, opt.min_photos)
    me = _Measurer(site_dir, site, states, film, reds, scale, opt, scans)
    att0 = _start_attitude(site, opt.start_attitude)
    me.geom = SiteGeometry.of(site, states, att0)
    features = _first_pass(me, site, reds, opt)
    screen(me.geom, features, robust=True, pass_no=1, min_photos=opt.min_photos, alpha=opt.screen_alpha)
    summary = {"first_pass_attitude": None, "start_attitude": {k: list(v) for k, v in att0.items()},
               "screen_alpha": opt.screen_alpha}
    if opt.second_pass:
        att1, roll_solved = _first_attitude(site_dir, site, states, features, me, problems)
        measured_sequences = sum(1 for ps in _photos_by_sequence(site, reds).values() if ps)
        if att1 is not None and measured_sequences > 1 and not roll_solved:
            att1, summary["cross_sequence_pass"] = _observe_roll(site_dir, site, states, features, me, reds,
                                                                 opt, problems, att1)
        if att1 is not None:
            summary["first_pass_attitude"] = {k: list(v) for k, v in att1.items()}
            me.geom = SiteGeometry.of(site, states, att1)
            summary["matching_noise"] = _second_pass(me, features, reds, opt)
    _drop_short(features, opt.min_photos)
    if not any(len(f.accepted()) >= opt.min_photos for f in features):
        raise InputError(site_dir / "scans", f"no feature was measured on {opt.min_photos} or more photographs "
                         f"({len(features)} selected on {len(reds)} photographs, {len(problems)} problem(s)): the "
                         "scans hold no texture to match, or do not belong to this site's states and camera")
    # the measuring's share: making level images of the scans the film reduction decoded is its work
    summary["timing_s"] = {"film_reduction": t_film, "measuring": time.perf_counter() - t0 + me.scans.prime_s,
                           "photos_reduced": len(reds)}
    _write(out_dir, site_dir, site, me, features, problems, summary, opt)
    return out_dir, problems, summary


def _one_scale(site_dir, reds, scale, problems, min_photos):
    """The site's scan resolution: the one given, or the most common of the photographs' (one
    scanned at another is reported and left out); ``min_photos`` photographs must remain (a
    feature is kept only on that many: fewer could give no reading)."""
    if scale is None and reds:
        from collections import Counter
        scale = Counter(r.scale for r in reds.values()).most_common(1)[0][0]
        for pid in [p for p, r in reds.items() if r.scale != scale]:
            problems.append({"photo": pid, "file": str(site_dir / "scans" / pid),
                             "problem": f"scanned at scale {reds[pid].scale:g}, the site's other photographs at "
                                        f"{scale:g}: not measured"})
            del reds[pid]
        log.info("scan resolution read from the scans: scale %g", scale)
    if len(reds) < min_photos:
        raise InputError(site_dir / "scans", f"{len(reds)} photograph(s) could be measured: at least {min_photos} "
                         f"are needed, a feature being kept only on {min_photos} ({len(problems)} problem(s): "
                         + "; ".join(f"{p.get('photo', '?')}: {p['problem']}" for p in problems[:3])
                         + ("; …" if len(problems) > 3 else "") + ")")
    return scale


def _search_px(me, opt):
    """The searches' radii in the matching level's pixels: first transfer, later ones, second pass."""
    s_first = opt.search_first_px / me.lv if opt.search_first_px else opt.px(me.s, 40)
    s_later = opt.search_px / me.lv if opt.search_px else opt.px(me.s, 10)
    s_second = opt.search_second_px / me.lv if opt.search_second_px else opt.px(me.s, 5)
    return s_first, s_later, s_second


def _first_pass(me, site, reds, opt):
    """Features selected on every photograph but a sequence's first and last, each carried to every
    photograph it falls on; returns them with their references' σ set."""
    from pipeline.io.progress import bar as progress_bar
    s_first, s_later, _ = _search_px(me, opt)
    seqs = _photos_by_sequence(site, reds)
    features = []
    bar = progress_bar(total=sum(len(v) for v in seqs.values()), desc="features", unit="photo",
                       disable=not opt.progress or quiet())
    for name, ps in site.sequences.items():
        for j, pid in enumerate(ps):
            if pid not in reds:
                continue
            bar.update()
            if j == 0 or j == len(ps) - 1:
                continue                 # Jones: no new features on the first and last photograph
            taken = []
            if features:                 # where the features so far fall here (all at once)
                a, b, ahead = me.geom.project(pid, np.array([f.X_km for f in features]))
                taken = list(zip(a[ahead], b[ahead]))     # NaN ones (far off the film) occupy nothing
            # the terrain radius guessed for a new feature's first prediction: the median of the
            # features intersected so far (nearest first), since a 1 km error in it moves the
            # prediction by its parallax, about 100 m per 6 km of base at 50 km height
            known = [np.linalg.norm(g.X_km) for g in features[::-1] if len(g.accepted()) >= 2][:40]
            r_guess = float(np.median(known)) if len(known) >= 5 else opt.radius_guess_km
            for fr, uv, ab in me.select(pid, opt.per_photo, np.array(taken) if taken else None):
                X = me.geom.on_sphere(pid, ab[0], ab[1], r_guess)
                if not np.all(np.isfinite(X)):
                    continue
                f = Feature(f"P{pid}-{len([g for g in features if g.ref_photo == pid]) + 1:02d}", pid, fr,
                            uv.astype(float), X)
                f.readings[pid] = Reading(fr, uv.astype(float), ab, np.eye(2), np.nan, "reference")
                me.carry(f, list(reds), s_first, s_later, 1)
                features.append(f)
    bar.close()
    for f in features:
        me.set_reference_sigma(f)
    return features


def _observe_roll(site_dir, site, states, features, me, reds, opt, problems, att1):
    """Side-lapping sequences, yet the first attitude holds roll at 0: from the start attitude too
    few features were carried across them (a feature's ground point and the other sequence's
    prediction are each off by the start's error, up to 50 px at ¼ in tilt and swing). From the
    first attitude only the rolls are off: carry across once more, widely (:func:`_cross_sequence_pass`),
    screen, and solve again, so that roll is observed before the second pass narrows the search.
    Returns the attitude to go on from and the summary's entry; a failed solution keeps the
    first attitude and restores its readings."""
    me.geom = SiteGeometry.of(site, states, att1)
    kept = copy.deepcopy([(f.readings, f.X_km) for f in features])
    n_cross = _cross_sequence_pass(me, features, reds, opt)
    screen(me.geom, features, robust=True, pass_no=1, min_photos=opt.min_photos, alpha=opt.screen_alpha)
    again, roll_solved = _first_attitude(site_dir, site, states, features, me, problems, again=True)
    if again is None:
        for f, (readings, X) in zip(features, kept):
            f.readings, f.X_km = readings, X
    log.info("roll not observable from the first pass: %d features carried across the sequences again from the "
             "first attitude; roll %s", n_cross, "now solved" if roll_solved else "still held at 0" if again is not None
             else "still held at 0 (the solution failed; the first attitude and its readings are kept)")
    entry = {"features_carried": n_cross, "roll_solved": bool(roll_solved), "solved_again": again is not None,
             "attitude_before": {k: list(v) for k, v in att1.items()}}
    return (again if again is not None else att1), entry


def _cross_sequence_pass(me, features, reds, opt):
    """Every feature carried, with the first transfer's wide search, to the photographs of the other
    sequences it is not yet read on; returns how many features gained a reading there."""
    s_first, _, _ = _search_px(me, opt)
    seq_of = me.site.sequence_of
    me.shifts = {}               # the offsets were learnt against the start attitude's predictions
    gained = 0
    for f in features:
        own = seq_of[f.ref_photo]
        other = [p for p in reds if seq_of[p] != own
                 and (p not in f.readings or f.readings[p].status == "rejected")]
        if not other:
            continue
        for p in other:
            f.readings.pop(p, None)
        me.refine(f)
        me.carry(f, other, s_first, s_first, 1)
        gained += any(p in f.readings and f.readings[p].status == "accepted" for p in other)
    return gained


def _second_pass(me, features, reds, opt):
    """After a first attitude: every reading re-predicted, the rejected and the missed re-matched
    in a smaller search, the relief estimated per feature, then the error model and the screening
    alternately. Returns the error model (k, floor) for the summary."""
    from pipeline.io.progress import bar as progress_bar
    _, _, s_second = _search_px(me, opt)
    me.shifts = {}               # offsets from the start attitude's predictions no longer apply
    for f in progress_bar(features, desc="second pass", unit="feature", disable=not opt.progress or quiet()):
        retry = [p for p in reds if p not in f.readings or f.readings[p].status == "rejected"]
        for p in retry:
            f.readings.pop(p, None)
        me.refine(f)
        me.carry(f, retry, s_second * 2, s_second, 2)
        me.set_reference_sigma(f)
    if opt.relief and opt.joint_relief:
        for f in progress_bar(features, desc="relief", unit="feature", disable=not opt.progress or quiet()):
            me.joint_relief(f)
    # the error model and the screening, alternately: readings the second pass still
    # holds wrong inflate the model's variances, which let them through the screening
    for rnd in range(opt.noise_rounds):
        k, floor_px = matching_noise(me, features, opt.min_photos)
        log.info("matching error model from the closure (round %d of %d, then screened again): "
                 "σ² = %.2f·σ²_LSM + (%.3f px)²", rnd + 1, opt.noise_rounds, k, floor_px)
        screen(me.geom, features, robust=False, pass_no=2, min_photos=opt.min_photos,
               alpha=opt.screen_alpha)
    return {"k": k, "floor_px": floor_px, "floor_um": floor_px * me.px_mm * 1e3}


def _drop_short(features, min_photos):
    """A feature left on fewer than ``min_photos`` photographs has no closure check: its readings
    are rejected, with the reason."""
    for f in features:
        acc = f.accepted()
        if len(acc) < min_photos:
            for r in f.readings.values():
                if r.status != "rejected":
                    r.status = "rejected"
                    r.reason = f"feature on {len(acc)} photograph(s): fewer than {min_photos}, no closure check"


def _primed_scans(site_dir, site, pids, scale, opt):
    """A :class:`_Scans` for the film reduction to fill, or None when no scan size can be read."""
    from framelets.detect import scan_scale
    from framelets.film import FilmFormat
    from framelets.photo import framelet_files
    film = FilmFormat.from_camera(site.camera)
    for pid in pids:
        files = framelet_files(Path(site_dir) / "scans" / pid)
        if not files:
            continue
        try:
            s = scan_scale(files, film, scale)
        except InputError:
            return None                    # the film reduction reports it
        level, blur = _matching_level(opt, s)
        return _Scans(site_dir, None, blur, level, file_shape=film.framelet_shape_px(s), film=film, scale=s)
    return None


def _first_attitude(site_dir, site, states, features, me, problems, again=False):
    """Attitude of every sequence from the first-pass readings (Jones' reduction, no charts), and
    whether roll was solved; (None, False) when the solution fails (reported in ``problems``;
    ``again``: the solution after the cross-sequence pass, whose failure keeps the first one)."""
    from pipeline.errors import SolutionError
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    from pipeline.io.publish import sweep_temporary
    sweep_temporary(TEMPORARY_PREFIX)                  # what a killed run left
    with tempfile.TemporaryDirectory(prefix=f"{TEMPORARY_PREFIX}{os.getpid()}-") as tmp:
        tmp = Path(tmp)
        _copy_site(site_dir, site, tmp)
        write_csv(tmp / "measurements.csv", MEASUREMENT_COLUMNS, _rows(features, 3))
        try:
            # first-pass readings still hold the blunders a far-off start attitude let through:
            # features off the surface are screened by the dozen, the reduction not refused for it
            red = reduce_site(tmp, ReduceOptions(charts=False, progress=False, max_off_surface_fraction=0.5))
        except (InputError, SolutionError) as e:
            # the scratch site's paths are no file of the user's: name the site's own
            why = str(e).replace(str(tmp), str(Path(site_dir)))
            what = ("the attitude solution after carrying the features across the sequences failed "
                    f"({why}); the first attitude and its readings are kept" if again else
                    f"first attitude solution failed ({why}); the second pass is skipped")
            problems.append({"photo": "", "file": str(site_dir), "problem": what})
            return None, False
    ang = red.attitude.angles_rad
    return ({s: tuple(float(x) if np.isfinite(x) else 0.0 for x in ang[i]) for i, s in enumerate(red.sequences)},
            bool(np.all(red.attitude.solved[:, 2])))


def _rows(features, min_photos):
    rows = []
    for f in features:
        acc = f.accepted()
        if len(acc) < min_photos:
            continue
        for p, r in acc.items():
            rows.append((f.fid, p, float(r.ab_mm[0]), float(r.ab_mm[1]), float(np.sqrt(np.trace(r.cov_mm) / 2))))
    return rows


def _copy_site(site_dir, site, out):
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(site_dir / "site.toml", out / "site.toml")
    shutil.copyfile(site_dir / "states.csv", out / "states.csv")
    cam = find_camera(site_dir, site.raw["camera"])
    shutil.copyfile(cam, out / (cam.name if cam.parent == site_dir else "camera.toml"))


def _write(out_dir, site_dir, site, me, features, problems, summary, opt):
    out_dir.mkdir(parents=True, exist_ok=True)
    _copy_site(site_dir, site, out_dir)
    rows = _rows(features, opt.min_photos)
    write_csv(out_dir / "measurements.csv", MEASUREMENT_COLUMNS, rows)
    mrows = []
    fc = dict(feature_id=[], photo_id=[], column=[], jacobian_mm=[], sigma_independent_mm=[], cov={})
    for f in features:
        for p, r in f.readings.items():
            mrows.append((f.fid, p, r.status, r.reason, r.pass_no, r.framelet + 1 if r.framelet >= 0 else "",
                          *(float(x) for x in r.uv_px), r.ncc, r.ncc_final, r.sigma_px, r.sigma_match_mm, r.test,
                          float(r.ab_mm[0]), float(r.ab_mm[1])))
            if r.status in ("accepted", "reference") and len(f.accepted()) >= opt.min_photos:
                red = me.reds[p]
                col = [j for j, s in enumerate(red.framelets) if s.index == r.framelet][0]
                fc["feature_id"].append(f.fid)
                fc["photo_id"].append(p)
                fc["column"].append(5 * col)
                fc["jacobian_mm"].append(red.framelet(r.framelet).photo_jacobian(np.asarray(r.uv_px, float)))
                fc["sigma_independent_mm"].append(max(r.sigma_match_mm, 1e-7))
                fc["cov"][p] = red.covariance
    write_csv(out_dir / "matching.csv", MATCH_COLUMNS, mrows)
    write_film_covariance(out_dir / FILM_COV_FILE, **fc)
    write_csv(out_dir / "problems.csv", ["photo", "file", "problem"],
              [(p.get("photo", ""), p.get("file", ""), p["problem"]) for p in problems])
    n_feat = len({r[0] for r in rows})
    status = [r.status for f in features for r in f.readings.values()]
    summary.update({"scale": me.scale, "n_photos_measured": len(me.reds), "n_features_selected": len(features),
                    "n_features": n_feat, "n_readings": len(rows),
                    "n_rejected": status.count("rejected"), "half_window_px": me.h, "level": me.level, "problems": len(problems)})
    write_json(out_dir / "measure.json", summary)
    film_stats = {pid: red.statistics() for pid, red in me.reds.items()}
    write_json(out_dir / "film_reduction.json", {"scale": me.scale, "photos": film_stats, "problems": problems})
    if opt.pictures is not None:
        opt.pictures(out_dir, me, features, opt.chips)
