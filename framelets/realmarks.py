"""Marks of real Lunar Orbiter film: :func:`find_marks`.

The detectors are written for the real film as measured on a USGS scan of it
(``bench/real_film/FINDINGS.md``; the data are ISIS3's ``lo.crp.jpg``, public domain): a piece of a
framelet with the format edge and, outside it, the edge data — the gray wedge, the printed number, the sawtooth
notches, the row of white rectangles, the dashed framelet-edge lines. The piece may come in any of
the eight orientations (edge data above, below, left or right; film running either way): it is
turned to the canonical one — edge data above the format, film along the columns with the wedge
brightening toward larger columns — found, and every position is reported in the input image's
pixels.

Order of work:

1. the format edge, in whichever quarter turn shows it (:mod:`~framelets.realmarks_edge`); without
   one, nothing else is looked for: the image is not film, or holds no edge data (``lo.trm.jpg``,
   whose edge data ISIS ``trim`` set to 0, a uniform image, noise, a natural scene);
2. the dashed framelet-edge lines, and from them the pixel size unless it is given;
3. the sawtooth (:mod:`~framelets.realmarks_tooth`); the edge is fitted again without the tooth's
   and the dashes' columns;
4. the film's direction along the columns: from the wedge, else the number's mirror image, else the
   tooth's square side;
5. the wedge and white block, the rectangles (:mod:`~framelets.realmarks_bands`), the number
   (:mod:`~framelets.realmarks_digits`).

Every threshold is a multiple of the image's own noise at the level concerned, or a stated film
dimension (:mod:`~framelets.realmarks_base`, each with its source).
"""
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from framelets.realmarks_base import (
    DASH_SPACING_MM, DASH_WIDTH_MM, EdgeFrame, GROUND_TO_FILM, Mark, NOMINAL_PIXEL_UM, TOOTH_BASE_MM, USGS_SCAN_UM,
    detail)
from framelets.realmarks_bands import Rectangles, Wedge, find_rectangles, find_wedge
from framelets.realmarks_digits import MIN_MARGIN, NumberRead, read_number
from framelets.realmarks_edge import (
    FormatEdge, canonical_transform, dash_spacing_px, find_dashed_lines, find_format_edge, infer_pixel_mm,
    refit_format_edge)
from framelets.realmarks_tooth import find_teeth

#: the columns of the csv written by ``lunarshape marks``
MARK_COLUMNS = ("kind", "number", "x_px", "y_px", "sigma_px", "detail")


@dataclass
class FilmMarks:
    """Everything found on one piece of real film.

    Attributes
    ----------
    marks : list of Mark
        Every mark, in the input image's pixels (empty when there is no format edge).
    edge : FormatEdge or None
        The fitted format edge (canonical pixels, with its ends in the input's).
    pixel_um : float
        Pixel size at film scale used for every millimetre (µm).
    pixel_source : str
        ``given``, ``dashed lines`` (2.54 mm over their spacing) or ``nominal`` (50 µm / 7.2).
    dash_pixel_um : float
        The pixel size the dashed lines imply (NaN without two of them).
    dash_spacing_px : list of float
        Spacing of consecutive dashed lines at the image's middle (px).
    quarter_turns : int
        ``np.rot90(image, quarter_turns)`` has the edge data above.
    flipped : bool
        Whether the film then runs toward smaller columns (mirrored to canonical).
    wedge, rectangles, number, teeth
        The detectors' records (frame pixels), or None / empty.
    notes : list of str
        What was not found, and why; orientation evidence; conflicts.
    dash_segments : list of tuple
        Each dashed line's ends ``((x, y), (x, y))`` in the input image (for drawing).
    """

    marks: list = field(default_factory=list)
    edge: FormatEdge = None
    pixel_um: float = NOMINAL_PIXEL_UM
    pixel_source: str = "nominal"
    dash_pixel_um: float = np.nan
    dash_spacing_px: list = field(default_factory=list)
    quarter_turns: int = 0
    flipped: bool = False
    wedge: Wedge = None
    rectangles: Rectangles = None
    number: NumberRead = None
    teeth: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    dash_segments: list = field(default_factory=list)

    def of_kind(self, kind):
        """The marks of one kind."""
        return [m for m in self.marks if m.kind == kind]

    def summary(self):
        """A few lines for the command line: edge, wedge, number, tooth, rectangles, dashes."""
        if self.edge is None:
            return ["no format edge found: " + "; ".join(self.notes)]
        e = self.edge
        out = [f"format edge: tilt {e.tilt_mrad:+.2f} mrad, rms {e.rms_px:.2f} px over {e.n_columns} columns, "
               f"10-90 % rise {e.rise_px:.2f} px; pixel {self.pixel_um:.4f} µm ({self.pixel_source})"]
        if self.wedge is not None:
            w = self.wedge
            out.append(f"gray wedge: {len(w.steps)} steps, pitch {w.pitch_mm:.4f} mm, levels "
                       + " ".join(f"{s.level_dn:.1f}" for s in w.steps) + " DN"
                       + (f"; white block {len(w.white_block['levels_dn'])} level(s)" if w.white_block else ""))
        else:
            out.append("gray wedge: not found")
        if self.number is not None:
            n = self.number
            out.append(f"number: {n.text} ({'accepted' if n.ok else 'FLAGGED, not accepted: ' + n.reason}); scores "
                       + ", ".join(f"{d.digit}:{d.score:.3f} (next {d.second_digit}:{d.second_score:.3f}, margin "
                                   f"{d.margin:.3f}, needs {d.needed_margin:.3f})" for d in n.digits))
        else:
            out.append("number: not found")
        for i, m in enumerate(self.of_kind("tooth-corner-square")):
            t = self.teeth[i]
            sl = self.of_kind("tooth-corner-slant")[i]
            out.append(f"sawtooth {i + 1}: square corner ({m.x_px:.1f}, {m.y_px:.1f}), slanted corner "
                       f"({sl.x_px:.1f}, {sl.y_px:.1f}); height {t.height_mm:.3f} mm, base {t.base_mm:.3f} mm")
        if not self.teeth:
            out.append("sawtooth: not found")
        if self.rectangles is not None:
            r = self.rectangles
            out.append(f"rectangles: {len(r.index)}, pitch {r.pitch_mm:.4f} mm, length {r.length_mm:.3f} mm, "
                       f"{r.near_mm:.3f}–{r.far_mm:.3f} mm from the edge")
        else:
            out.append("rectangles: not found")
        if self.dash_spacing_px:
            out.append(f"dashed lines: spacing {', '.join(f'{s:.2f}' for s in self.dash_spacing_px)} px → "
                       f"{self.dash_pixel_um:.4f} µm per px (nominal {NOMINAL_PIXEL_UM:.4f}, "
                       f"{(self.dash_pixel_um / NOMINAL_PIXEL_UM - 1) * 100:+.2f} %)")
        else:
            out.append(f"dashed lines: {len(self.of_kind('dashed-line'))} found, no spacing")
        return out + [f"note: {n}" for n in self.notes]


def load_image(path):
    """An 8-bit grey image from a file — JPEG, PNG, TIFF, or a PDS3 ``.IMG`` / ISIS ``.cub``
    (:func:`framelets.scanfile.read_pixels`) — or :class:`~pipeline.errors.InputError`."""
    from framelets.scanfile import read_pixels
    img = read_pixels(path)
    if min(img.shape) < 32:
        raise InputError(path, f"is {img.shape[1]} × {img.shape[0]} px; a piece of film needs ≥ 32 px a side")
    return img


def find_marks(image, pixel_um=None):
    """Find the marks of a piece of real Lunar Orbiter film.

    Parameters
    ----------
    image : ndarray or path
        The scan (2-D grey, or colour averaged to grey; or a file name).
    pixel_um : float, optional
        Its pixel size at spacecraft-film scale (µm): the USGS product's pixel / 7.2. When absent it
        is measured from two dashed framelet-edge lines 2.54 mm apart (if found, on a 50 or 25 µm
        product), else the 50 µm product's 6.944 µm is assumed.

    Returns
    -------
    FilmMarks
        With no marks at all when no format edge is found (then ``notes`` says so).
    """
    if isinstance(image, (str, Path)):
        image = load_image(image)
    img = np.asarray(image, float)
    if img.ndim == 3:
        img = img.mean(2)
    if img.ndim != 2 or min(img.shape) < 32:
        raise InputError("image", f"shape {np.shape(image)}; expected a 2-D image ≥ 32 px a side")
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        return _find(img, pixel_um)


def _find(img, pixel_um):
    """:func:`find_marks` on a float image (warnings of empty slices silenced by the caller)."""
    given = pixel_um is not None
    px_mm = (pixel_um if given else NOMINAL_PIXEL_UM) / 1000.0
    res = FilmMarks(pixel_um=px_mm * 1000, pixel_source="given" if given else "nominal")
    found = find_format_edge(img, px_mm)
    if found is None:
        res.notes.append("no format edge: no straight dark-to-scene step across the scan in any orientation "
                         "(not film, or no edge data)")
        return res
    k, edge, canon, valid, noise = found
    res.quarter_turns = k
    # ---- the dashed lines and the pixel size
    trials = [px_mm] if given else [NOMINAL_PIXEL_UM / 1000] + [s / GROUND_TO_FILM / 1000 for s in USGS_SCAN_UM[1:]]
    dashes, implied = [], None
    for trial in trials:
        dashes = find_dashed_lines(canon, valid, trial)
        implied = infer_pixel_mm(dashes, canon.shape[0] / 2, trial)
        if implied is not None or given:
            break
    if implied is not None:
        res.dash_pixel_um = implied * 1000
        res.dash_spacing_px = [float(s) for s in dash_spacing_px(dashes, canon.shape[0] / 2)]
        if not given:
            if abs(implied / px_mm - 1) > 0.2:                  # a 25 µm product: the edge again at its scale
                again = find_format_edge(img, implied)
                if again is not None and again[0] == k:
                    k, edge, canon, valid, noise = again
            px_mm = implied
            res.pixel_source = "dashed lines"
    elif not given:
        res.notes.append("pixel size not measured (no two dashed lines 2.54 mm apart): the 50 µm product's assumed")
    if given and implied is not None and abs(implied / px_mm - 1) > 0.02:
        res.notes.append(f"the dashed lines imply {implied * 1000:.3f} µm per px, not the {px_mm * 1000:.3f} given")
    res.pixel_um = px_mm * 1000
    _, to_input = canonical_transform(img.shape, k, False)
    w = canon.shape[1]
    skip = np.zeros(w, bool)
    half = int(np.ceil(DASH_WIDTH_MM / px_mm)) + 2
    for L in dashes:
        for y in (0, canon.shape[0] - 1):
            x = int(round(L.a_px + L.b * y))
            skip[max(x - half, 0):x + half + 1] = True
    # ---- the tooth, then the edge without the tooth's and the dashes' columns
    frame = EdgeFrame(canon, valid, edge.a_px, edge.b, to_input, px_mm)
    skip_edge = skip.copy()
    for t in find_teeth(frame, noise, skip):
        xs = sorted([t.square_corner_px[0], t.slant_corner_px[0]])
        margin = frame.px(0.25 * TOOTH_BASE_MM[1])
        skip_edge[max(int(xs[0] - margin), 0):int(xs[1] + margin) + 1] = True
    edge = refit_format_edge(canon, valid, noise, edge, px_mm, skip_edge, img.shape, k)
    res.edge = edge
    frame = EdgeFrame(canon, valid, edge.a_px, edge.b, to_input, px_mm)
    # ---- which way the film runs
    wedge = find_wedge(frame, noise, skip)
    if wedge is not None:
        flip = wedge.direction < 0
        res.notes.append(f"film direction from the gray wedge (levels rise toward {'smaller' if flip else 'larger'} "
                         "columns of the turned image)")
    else:
        num = read_number(frame, noise, skip, _blur(edge))
        if num is not None and abs(num.mirrored_score - num.unmirrored_score) > MIN_MARGIN:
            flip = num.unmirrored_score > num.mirrored_score
            res.notes.append("film direction from the printed number's mirror image")
        else:
            teeth = find_teeth(frame, noise, skip)
            flip = bool(teeth) and teeth[0].square_side < 0
            res.notes.append("film direction from the sawtooth's square side" if teeth else
                             "film direction unknown (no wedge, number or tooth): taken as scanned")
    if flip:
        frame.flip()
        skip = skip[::-1].copy()
    res.flipped = bool(flip)
    _collect(res, frame, noise, skip, edge, dashes, to_input, canon.shape)
    return res


def _blur(edge):
    """The scan's Gaussian σ (px) along the film and across it, from the format edge's rise.

    The rise across the film (the slow-scan direction) is the edge's; along the film edges are about
    half as wide (1.0 against 2.1 px, FINDINGS §1).
    """
    s_across = max(edge.rise_px, 1.0) / 2.563            # 10–90 % of a Gaussian edge is 2.563 σ
    return (0.5 * s_across, s_across)


def _collect(res, frame, noise, skip, edge, dashes, to_input, shape):
    """Every detector on the final (canonical, edge-aligned) frame; the marks in input pixels."""
    marks = res.marks
    add = marks.append
    # format edge
    xm = (frame.width - 1) / 2
    x, y = frame.to_input(xm, frame.e0_px)
    add(Mark("format-edge", 0, float(x), float(y), float(edge.rms_px / np.sqrt(edge.n_columns)),
             detail(tilt_mrad=edge.tilt_mrad, rms_px=edge.rms_px, n_columns=edge.n_columns, rise_px=edge.rise_px,
                    dark_dn=edge.dark_dn, scene_dn=edge.scene_dn, from_px=edge.p0_px, to_px=edge.p1_px)))
    # gray wedge and white block
    wedge = find_wedge(frame, noise, skip)
    res.wedge = wedge
    if wedge is not None:
        if wedge.direction < 0:
            res.notes.append("the gray wedge darkens toward larger columns after turning: direction conflict")
        for s, sig in zip(wedge.steps, _step_sigmas(wedge)):
            x, y = frame.to_input(0.5 * (s.x0_px + s.x1_px), wedge.row_px)
            add(Mark("wedge-step", s.number, float(x), float(y), sig,
                     detail(level_dn=s.level_dn, std_dn=s.std_dn, noise_dn=s.noise_dn,
                            length_mm=frame.mm(s.x1_px - s.x0_px), near_mm=wedge.near_mm, far_mm=wedge.far_mm)))
        first = 1 if len(wedge.edges_px) == len(wedge.steps) else 2
        for i, (xe, sig, lo, hi) in enumerate(wedge.edges_px):
            x, y = frame.to_input(xe, wedge.row_px)
            add(Mark("wedge-step-edge", first + i, float(x), float(y), float(sig),
                     detail(from_dn=lo, to_dn=hi, pitch_mm=wedge.pitch_mm)))
        wb = wedge.white_block
        if wb is not None:
            x, y = frame.to_input(0.5 * (wb["x0_px"] + wb["x1_px"]), wedge.row_px)
            add(Mark("white-block", 1, float(x), float(y), 0.5,
                     detail(length_mm=frame.mm(wb["x1_px"] - wb["x0_px"]), levels_dn=wb["levels_dn"],
                            cut_by_scan_end=int(wb["cut"]))))
    # sawteeth
    res.teeth = find_teeth(frame, noise, skip)
    for i, t in enumerate(res.teeth, 1):
        if t.square_side < 0:
            res.notes.append(f"sawtooth {i}: square side toward smaller columns after turning")
        for kind, p, sig in (("tooth-apex", t.apex_px, t.sigma_px), ("tooth-corner-square", t.square_corner_px, t.sigma_px),
                             ("tooth-corner-slant", t.slant_corner_px, 1.0)):
            x, y = frame.to_input(*p)
            add(Mark(kind, i, float(x), float(y), float(sig),
                     detail(height_mm=t.height_mm, height_half_light_mm=t.height_half_mm, base_mm=t.base_mm,
                            base_half_light_mm=t.base_half_mm, square_mrad=t.square_angle_mrad,
                            slant_deg=t.slant_angle_deg, slant_half_light_deg=t.slant_half_angle_deg)))
    # rectangles
    excl = ()
    if wedge is not None:
        hw = 0.5 * frame.px(0.205)
        excl = (wedge.row_px - hw, wedge.row_px + hw)
    rect = find_rectangles(frame, noise, skip, excl)
    res.rectangles = rect
    if rect is not None:
        for (cx, cy), sig, i in zip(rect.centres_px, rect.sigmas_px, rect.index):
            x, y = frame.to_input(cx, cy)
            add(Mark("rectangle", int(i) + 1, float(x), float(y), float(sig),
                     detail(pitch_mm=rect.pitch_mm, length_mm=rect.length_mm, near_mm=rect.near_mm, far_mm=rect.far_mm)))
    # the printed number
    num = read_number(frame, noise, skip, _blur(edge), _occupied(frame, wedge, rect))
    res.number = num
    if num is not None:
        for d in num.digits:
            x, y = frame.to_input(*d.centre_px)
            add(Mark("digit", d.digit if d.ok else -1, float(x), float(y), 0.5,
                     detail(read=d.digit, score=d.score, next=d.second_digit, next_score=d.second_score,
                            margin=d.margin, needed=d.needed_margin, ok=int(d.ok), font=d.font,
                            height_mm=frame.mm(d.height_px))))
        cx = np.mean([d.centre_px[0] for d in num.digits])
        cy = np.mean([d.centre_px[1] for d in num.digits])
        x, y = frame.to_input(cx, cy)
        add(Mark("number", num.value, float(x), float(y), 0.5,
                 detail(text=num.text, accepted=int(num.ok), min_margin=min(d.margin for d in num.digits),
                        mirrored_score=num.mirrored_score, unmirrored_score=num.unmirrored_score)
                 + ("" if num.ok else f";FLAGGED=not accepted: {num.reason}")))
        if num.mirrored_score < num.unmirrored_score:
            res.notes.append("the number reads better unmirrored: direction conflict")
    # dashed lines (canonical, unflipped pixels)
    ym = (shape[0] - 1) / 2
    order = sorted(dashes, key=lambda L: L.a_px + L.b * ym, reverse=frame.flipped)
    for i, L in enumerate(order, 1):
        ends = [to_input(L.a_px + L.b * yy, yy) for yy in (0.0, shape[0] - 1.0)]
        res.dash_segments.append(tuple((float(a), float(b)) for a, b in ends))
        x, y = to_input(L.a_px + L.b * ym, ym)
        add(Mark("dashed-line", i, float(x), float(y), float(L.rms_px / np.sqrt(L.n_rows)),
                 detail(tilt_mrad=np.arctan(L.b) * 1e3, to_edge_normal_mrad=(np.arctan(L.b) + np.arctan(edge.b)) * 1e3,
                        period_mm=L.period_px * res.pixel_um / 1000, spacing_px=res.dash_spacing_px,
                        pixel_um=res.dash_pixel_um, film_advance_mm=DASH_SPACING_MM)))


def _occupied(frame, wedge, rect):
    """Frame pixels of the format and of the other bands, which bound the printed number."""
    occ = np.zeros(frame.img.shape, bool)
    occ[int(frame.row_at(0.02)):] = True
    if wedge is not None:
        hw = 0.5 * frame.px(0.205)
        r0, r1 = int(wedge.row_px - hw), int(wedge.row_px + hw) + 1
        x0 = int(min(s.x0_px for s in wedge.steps))
        x1 = int(max(s.x1_px for s in wedge.steps)) + 1
        occ[max(r0, 0):r1, max(x0, 0):x1] = True
        if wedge.white_block is not None:
            occ[max(r0, 0):r1, max(int(wedge.white_block["x0_px"]), 0):int(wedge.white_block["x1_px"]) + 1] = True
    if rect is not None and np.isfinite(rect.near_mm):
        occ[max(int(frame.row_at(rect.far_mm)), 0):int(frame.row_at(rect.near_mm)) + 1] = True
    return occ


def _step_sigmas(wedge):
    """Uncertainty of each step's centre along the film: half the quadratic sum of its ends'."""
    sig = {round(e[0], 6): e[1] for e in wedge.edges_px}
    out = []
    for s in wedge.steps:
        a = sig.get(round(s.x0_px, 6), 1.0)
        b = sig.get(round(s.x1_px, 6), 1.0)
        out.append(float(0.5 * np.hypot(a, b)))
    return out


def write_marks_csv(marks, path):
    """``marks.csv``: one row per mark, the columns of :data:`MARK_COLUMNS` (positions to 1e-4 px)."""
    from pipeline.io.files import write_csv
    write_csv(path, MARK_COLUMNS, ([m.kind, int(m.number), round(float(m.x_px), 4), round(float(m.y_px), 4),
                                    round(float(m.sigma_px), 4), m.detail] for m in marks))


_COLOURS = {"format-edge": (0, 0, 255), "wedge-step": (0, 200, 255), "wedge-step-edge": (0, 255, 255),
            "white-block": (0, 255, 128), "digit": (255, 128, 0), "number": (255, 64, 0),
            "tooth-apex": (255, 0, 255), "tooth-corner-square": (255, 0, 255), "tooth-corner-slant": (200, 100, 255),
            "rectangle": (255, 255, 0), "dashed-line": (128, 0, 255)}


def _ascii(text):
    """The Hershey fonts of OpenCV draw ASCII only."""
    for a, b in (("µ", "u"), ("→", "->"), ("≥", ">="), ("–", "-"), ("×", "x"), ("σ", "s"), ("±", "+-")):
        text = text.replace(a, b)
    return text.encode("ascii", "replace").decode()


def draw_marks(image, res, scale=2, panel_px=560):
    """The image with every mark drawn and labelled, and the summary beside it (BGR; OpenCV only).

    Parameters
    ----------
    image : ndarray
        The input image (grey or colour).
    res : FilmMarks
        What :func:`find_marks` found on it.
    scale : int
        Magnification of the image.
    panel_px : int
        Width of the text panel to its right.

    Returns
    -------
    ndarray
        ``uint8`` BGR picture.
    """
    import cv2
    g = np.asarray(image, float)
    if g.ndim == 3:
        g = g.mean(2)
    g = np.clip(g, 0, 255).astype(np.uint8)
    big = cv2.cvtColor(cv2.resize(g, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)

    def P(x, y):
        return int(round((x + 0.5) * scale - 0.5)), int(round((y + 0.5) * scale - 0.5))
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.18 * scale
    e = res.edge
    if e is not None:
        cv2.line(big, P(*e.p0_px), P(*e.p1_px), _COLOURS["format-edge"], 1, cv2.LINE_AA)
        cv2.putText(big, f"format edge {e.tilt_mrad:+.1f} mrad", (P(*e.p0_px)[0] + 4, P(*e.p0_px)[1] + 14), font, fs,
                    _COLOURS["format-edge"], 1, cv2.LINE_AA)
    for p0, p1 in res.dash_segments:
        cv2.line(big, P(*p0), P(*p1), _COLOURS["dashed-line"], 1, cv2.LINE_AA)
    labels = {"tooth-apex": "apex", "tooth-corner-square": "square", "tooth-corner-slant": "slant"}
    for m in res.marks:
        c = _COLOURS.get(m.kind, (0, 255, 0))
        p = P(m.x_px, m.y_px)
        label = ""
        if m.kind == "format-edge":
            continue
        if m.kind == "dashed-line":
            cv2.drawMarker(big, p, c, cv2.MARKER_DIAMOND, 10, 1)
            label = f"dash {m.number}"
        elif m.kind == "digit":
            cv2.circle(big, p, int(6 * scale), c, 1, cv2.LINE_AA)
            label = "?" if m.number < 0 else str(m.number)
        elif m.kind == "number":
            cv2.drawMarker(big, p, c, cv2.MARKER_SQUARE, 6, 1)
            label = "number " + ("?" if m.number < 0 else str(m.number))
        elif m.kind in labels:
            cv2.drawMarker(big, p, c, cv2.MARKER_CROSS, 10, 1)
            label = labels[m.kind]
        elif m.kind == "wedge-step-edge":
            cv2.drawMarker(big, p, c, cv2.MARKER_TILTED_CROSS, 8, 1)
        elif m.kind == "white-block":
            cv2.circle(big, p, 3, c, -1)
            label = "white block"
        else:
            cv2.circle(big, p, 2, c, -1)
            label = f"{'step ' if m.kind == 'wedge-step' else ''}{m.number}"
        if label:
            cv2.putText(big, label, (p[0] + 5, p[1] - 5), font, fs, c, 1, cv2.LINE_AA)
    panel = np.zeros((big.shape[0], panel_px, 3), np.uint8)
    y = 16
    for line in res.summary():
        words, cur = _ascii(line).split(" "), ""
        for w in words:
            if cv2.getTextSize(cur + " " + w, font, 0.4, 1)[0][0] > panel_px - 12 and cur:
                cv2.putText(panel, cur, (6, y), font, 0.4, (230, 230, 230), 1, cv2.LINE_AA)
                y, cur = y + 15, "   " + w
            else:
                cur = (cur + " " + w) if cur else w
        cv2.putText(panel, cur, (6, y), font, 0.4, (230, 230, 230), 1, cv2.LINE_AA)
        y += 19
    return np.hstack([big, panel])
