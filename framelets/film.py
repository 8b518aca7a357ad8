"""The Lunar Orbiter film format, defined once (Jones 1969, "Characteristics of Lunar Orbiter
photographs"; SPEC "Film reduction").

Every dimension comes from the camera file (``[film]``, ``[sawteeth]``, ``[sawtooth_shape]``,
``[edge_data]``); this module turns them into geometry, in millimetres at spacecraft-film scale in the
photo frame (a across the film, b along it, origin at the principal point):

* the readout: framelet k (0-based) scans b ∈ [b₀ + k·p, b₀ + k·p + L] (p = 2.54 mm advance,
  L = 2.677 mm scan line), sweeping across a over ``sweep_a_mm``, toward +a for even k (when the
  first sweep is +a) and toward −a for odd k — neighbours overlap by L − p ≈ 0.14 mm;
* the sawteeth: notches in the frame edge as they are on the film (``bench/real_film/FINDINGS.md``
  §5, §7): each is tabulated by its two corners on the frame edge, "a" and "b", as the USGS measured
  them (PDS Lunar Orbiter local data dictionary, ``LO:FIDUCIAL_ID``); one side stands square to the
  edge on the ``square_corner``, ``height_mm`` out, the other slants back to the other corner;
* the edge data, as on real film (lo.crp.jpg, ``bench/real_film/FINDINGS.md`` §§2–4): units of
  pitch ``unit_pitch_mm`` along b, each a typeset three-digit number stacked across the film and a
  gray wedge of square steps brightening along +b, whose reference point is the outer corner of its
  brightest step's end; resolving-bar groups between the format and the wedge; beyond the wedge a
  continuous row of rectangles and 45° lines.

A framelet on the 35 mm re-recording is an image whose column axis u runs along the sweep and whose
row axis v runs along b; :func:`framelet_transform` gives the nominal pixel → photo affine map.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

@dataclass(frozen=True)
class Framelet:
    index: int          # 0-based, in order of film advance (increasing b)
    b_start_mm: float   # b where its scan line starts
    direction: int      # +1: the sweep (image columns) runs toward +a; −1 toward −a
    subframe: int = 0   # which subframe of the re-recording (the high-resolution photo has three)


@dataclass(frozen=True)
class FilmFormat:
    """Geometry of the film format of one camera."""

    format_mm: tuple
    framelet_pitch_mm: float
    scan_length_mm: float
    sweep_a_mm: tuple
    first_framelet_b_mm: float
    n_framelets: int
    first_direction: int
    magnification: float
    margin_mm: float
    scan_pixel_mm: float
    edge_side: int
    sawteeth: np.ndarray       # (n, 4): number, a of the frame edge, b of corner "a", b of corner "b"
    tooth_height_mm: float     # the square side, frame edge to apex
    square_corner: int         # 2 (corner "a") or 3 (corner "b"): the table's column the square side stands on
    format_edge_a_mm: float
    ed: dict                   # the [edge_data] table
    subframes: int = 1         # re-recorded in this many subframes of consecutive framelets
    dashes: dict = None        # the readout's dashed lines: inset_mm, period_mm, duty, width_mm

    @classmethod
    def from_camera(cls, camera):
        """Build the format from a :class:`pipeline.geometry.camera.Camera` (its camera file).

        Every key is checked (type, finiteness, sign); a camera file without the film tables, or
        with a malformed one, is an :class:`~pipeline.errors.InputError` naming the file and key.
        """
        from pipeline.errors import InputError
        from pipeline.io.text import toml_get, toml_line
        r, path = camera.raw, Path(camera.path or camera.name)

        def pos(t, k, where, hi=1e4):
            return toml_get(t, k, path, "number", where, lo=1e-9, hi=hi, unit="mm")

        f = toml_get(r, "film", path, "table")
        st = toml_get(r, "sawtooth_shape", path, "table")
        ed = toml_get(r, "edge_data", path, "table")
        saw = toml_get(r, "sawteeth", path, "table")
        table = saw.get("table")
        if (not isinstance(table, list) or len(table) < 4
                or not all(isinstance(row, list) and len(row) == 4 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in row)
                    for row in table)):
            raise InputError(path, "key 'sawteeth.table': expected at least four [number, a_mm, b_a_mm, b_b_mm] "
                             "rows of finite numbers", toml_line(path, "table"))
        teeth = np.array(table, float)
        n_ok = (teeth[:, 0] == np.round(teeth[:, 0])) & (teeth[:, 0] >= 1)
        if not n_ok.all() or len(np.unique(teeth[:, 0])) != len(teeth):
            raise InputError(path, "key 'sawteeth.table': expected each notch's number once, a whole number ≥ 1",
                             toml_line(path, "table"))
        bad = np.flatnonzero(~(teeth[:, 2] < teeth[:, 3]))
        if bad.size:
            raise InputError(path, f"key 'sawteeth.table', notch {int(teeth[bad[0], 0])}: corner \"a\" "
                             f"(b {teeth[bad[0], 2]:g} mm) must lie at smaller b than corner \"b\" "
                             f"({teeth[bad[0], 3]:g} mm)", toml_line(path, "table"))
        if st.get("square_corner") not in ("a", "b"):
            raise InputError(path, f"key 'sawtooth_shape.square_corner' = {st.get('square_corner')!r}: expected "
                             "'a' or 'b'", toml_line(path, "square_corner"))
        sweep = toml_get(f, "sweep_a_mm", path, 2, "film.")
        if not sweep[0] < sweep[1]:
            raise InputError(path, f"key 'film.sweep_a_mm' = {sweep}: expected [from, to] with from < to",
                             toml_line(path, "sweep_a_mm"))
        n = toml_get(f, "framelets_per_photo", path, "number", "film.", lo=1, hi=1000)
        sub = toml_get(f, "subframes", path, "number", "film.", default=1, lo=1, hi=n)
        for k in ("first_sweep", "edge_data_side"):
            if f.get(k) not in ("+a", "-a"):
                raise InputError(path, f"key 'film.{k}' = {f.get(k)!r}: expected '+a' or '-a'", toml_line(path, k))
        # every key the renderer and the detectors read (a dropped one was a KeyError deep in the
        # number reader, issue 28's fuzzing): sizes (> 0), levels (0, 1], [from, to] distances out
        ed = dict(ed)
        for k in ("unit_pitch_mm", "wedge_b_mm", "step_length_mm", "digit_stroke_mm", "rectangle_pitch_mm",
                  "rectangle_length_mm", "diagonal_spacing_mm", "diagonal_width_mm", "bar_group_mm", "bar_gap_mm"):
            ed[k] = pos(ed, k, "edge_data.", hi=100.0)
        for k in ("mark_level", "diagonal_level"):
            ed[k] = toml_get(ed, k, path, "number", "edge_data.", lo=1e-6, hi=1.0)
        for k in ("number_b_mm", "digit_size_mm", "wedge_out_mm", "rectangles_out_mm", "diagonals_out_mm", "bars_out_mm"):
            ed[k] = toml_get(ed, k, path, 2, "edge_data.")
            if not (0 <= ed[k][0] < ed[k][1] if k != "digit_size_mm" else min(ed[k]) > 0):
                raise InputError(path, f"key 'edge_data.{k}' = {ed[k]}: expected "
                                 f"{'two sizes > 0 mm' if k == 'digit_size_mm' else '[from, to] mm with 0 ≤ from < to'}",
                                 toml_line(path, k))
        ed["digit_out_mm"] = toml_get(ed, "digit_out_mm", path, 3, "edge_data.")
        for k, n_min in (("gray_steps", 4), ("bar_pitches_mm", 1)):
            v = ed.get(k)
            if not (isinstance(v, list) and len(v) >= n_min
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x <= 1 for x in v)):
                raise InputError(path, f"key 'edge_data.{k}': expected {n_min} or more "
                                 f"{'levels in (0, 1]' if k == 'gray_steps' else 'pitches in (0, 1] mm'}",
                                 toml_line(path, k))
        if not all(x < y for x, y in zip(ed["gray_steps"], ed["gray_steps"][1:])):
            raise InputError(path, f"key 'edge_data.gray_steps' = {ed['gray_steps']}: expected levels rising along "
                             "the wedge (darkest first)", toml_line(path, "gray_steps"))
        dashes = {k: pos(f, f"dash_{k}", "film.", hi=1.0) for k in ("inset_mm", "period_mm", "width_mm")}
        dashes["duty"] = toml_get(f, "dash_duty", path, "number", "film.", lo=1e-6, hi=1.0 - 1e-6)
        if not dashes["inset_mm"] < pos(f, "scan_length_mm", "film.") / 2:
            raise InputError(path, f"key 'film.dash_inset_mm' = {dashes['inset_mm']}: expected less than half the "
                             "scan line", toml_line(path, "dash_inset_mm"))
        edge = pos(st, "format_edge_a_mm", "sawtooth_shape.")
        off = np.flatnonzero(np.abs(np.abs(teeth[:, 1]) - edge) > 1e-6)
        if off.size:
            raise InputError(path, f"key 'sawteeth.table', notch {int(teeth[off[0], 0])}: a = {teeth[off[0], 1]:g} mm, "
                             f"expected ±format_edge_a_mm ({edge:g}): the corners lie on the frame edge",
                             toml_line(path, "table"))
        d_out = ed["digit_out_mm"]
        if not (0 <= d_out[0] < d_out[1] < d_out[2]):
            raise InputError(path, f"key 'edge_data.digit_out_mm' = {d_out}: expected three distances ≥ 0 mm, rising "
                             "outward (the most significant digit nearest the format)", toml_line(path, "digit_out_mm"))
        if not ed["number_b_mm"][1] - ed["number_b_mm"][0] >= ed["digit_size_mm"][0] - 1e-9:
            raise InputError(path, f"key 'edge_data.number_b_mm' = {ed['number_b_mm']}: expected it to hold a glyph's "
                             f"height ({ed['digit_size_mm'][0]:g} mm)", toml_line(path, "number_b_mm"))
        wedge_end = ed["wedge_b_mm"] + len(ed["gray_steps"]) * ed["step_length_mm"]
        if not wedge_end < ed["unit_pitch_mm"] + ed["number_b_mm"][0]:
            raise InputError(path, f"key 'edge_data.unit_pitch_mm' = {ed['unit_pitch_mm']}: the wedge ends at "
                             f"{wedge_end:g} mm, expected before the next unit's number", toml_line(path, "unit_pitch_mm"))
        T = np.asarray(ed["gray_steps"])
        if int(np.sum(T > 0.5 * T.max())) < 2:
            raise InputError(path, "key 'edge_data.gray_steps': expected two or more steps above half the brightest "
                             "(the wedge is found by its bright end)", toml_line(path, "gray_steps"))
        return cls(tuple(camera.format_mm), pos(f, "framelet_pitch_mm", "film."), pos(f, "scan_length_mm", "film."),
                   tuple(sweep), toml_get(f, "first_framelet_b_mm", path, "number", "film."), int(n),
                   +1 if f["first_sweep"] == "+a" else -1, pos(f, "nominal_magnification", "film.", 1e3),
                   toml_get(f, "framelet_margin_mm", path, "number", "film.", lo=0.0, hi=100.0, unit="mm"),
                   pos(f, "scan_pixel_mm", "film.", 10.0),
                   +1 if f["edge_data_side"] == "+a" else -1, teeth, pos(st, "height_mm", "sawtooth_shape.", 10.0),
                   2 if st["square_corner"] == "a" else 3, pos(st, "format_edge_a_mm", "sawtooth_shape."), ed, int(sub),
                   dashes)

    # ------------------------------------------------------------------ readout
    def framelets(self):
        per = -(-self.n_framelets // self.subframes)       # framelets per subframe, rounded up
        return [Framelet(k, self.first_framelet_b_mm + k * self.framelet_pitch_mm,
                         self.first_direction * (1 if k % 2 == 0 else -1), k // per)
                for k in range(self.n_framelets)]

    def framelet_shape_px(self, scale=1.0):
        """(rows, cols) of a framelet scan at the nominal magnification; ``scale`` < 1 for small fixtures."""
        px = self.scan_pixel_mm / self.magnification / scale        # spacecraft-film mm per pixel
        rows = int(round((self.scan_length_mm + 2 * self.margin_mm) / px))
        cols = int(round((self.sweep_a_mm[1] - self.sweep_a_mm[0]) / px))
        return rows, cols

    def framelet_transform(self, fr, scale=1.0, magnification=None):
        """Nominal 2×3 affine map from framelet pixel (col u, row v) centres to photo (a, b) mm.

        Columns follow the sweep (toward +a or −a), rows follow +b; pixel (0, 0) is the first
        pixel of the sweep at the margin before the scan line.
        """
        m = self.magnification if magnification is None else magnification
        px = self.scan_pixel_mm / m / scale
        a0 = self.sweep_a_mm[0] if fr.direction > 0 else self.sweep_a_mm[1]
        b0 = fr.b_start_mm - self.margin_mm
        return np.array([[fr.direction * px, 0.0, a0 + fr.direction * px / 2],
                         [0.0, px, b0 + px / 2]])

    def dash_rows_px(self, scale=1.0):
        """Rows (pixel-centre coordinates) of the readout's two dashed lines on a framelet scan: the
        lines stand ``dash_inset_mm`` inside the scan line's ends, in the scan's own raster."""
        px = self.scan_pixel_mm / self.magnification / scale
        d = self.dashes["inset_mm"]
        return np.array([self.margin_mm + d, self.margin_mm + self.scan_length_mm - d]) / px - 0.5

    # ------------------------------------------------------------------ sawteeth
    def tooth_corners(self, i):
        """Corners "a" and "b" of notch ``i`` of the table: (2, 2) array of (a, b) mm on the frame edge."""
        _, a, b_a, b_b = self.sawteeth[i]
        return np.array([[a, b_a], [a, b_b]])

    def tooth_apex(self, i):
        """(a, b) of notch ``i``'s apex: ``tooth_height_mm`` outward from the frame edge, above the square corner."""
        a = self.sawteeth[i, 1]
        return np.array([a + np.sign(a) * self.tooth_height_mm, self.sawteeth[i, self.square_corner]])

    def tooth_polygon(self, i):
        """Vertices (a, b) of notch ``i``: corner "a", the apex, corner "b" — the lit notch outside the frame edge."""
        ca, cb = self.tooth_corners(i)
        return np.array([ca, self.tooth_apex(i), cb])

    def corner_table(self):
        """Every tabulated corner: (number, corner ('a' or 'b'), a_mm, b_mm), notch by notch."""
        return [(int(n), c, float(a), float(b)) for n, a, b_a, b_b in self.sawteeth for c, b in (("a", b_a), ("b", b_b))]

    # ------------------------------------------------------------------ edge data
    # Distances across the film are "out" of the frame edge (mm beyond ``format_edge_a_mm`` on the
    # edge-data side); rectangles are (|a|₀, b₀, |a|₁, b₁) with |a| = format edge + out, put on the
    # edge-data side by :meth:`signed`.
    def unit_number(self, n):
        return int(n) % 1000

    def out_abs_a(self, out_mm):
        """``|a|`` of a distance ``out_mm`` beyond the frame edge."""
        return self.format_edge_a_mm + np.asarray(out_mm, float)

    def wedge_end_b(self, unit_b_mm):
        """b where the unit's wedge ends (its brightest step meets the dark)."""
        e = self.ed
        return unit_b_mm + e["wedge_b_mm"] + len(e["gray_steps"]) * e["step_length_mm"]

    def reference_point(self, unit_b_mm):
        """(a, b) of a unit's reference point: the corner of its wedge's brightest step on the wedge's
        outer side — where the two strongest, cleanest edges of the edge data meet (the step's end
        against the dark gap before the next number, its side against the dark beyond the wedge)."""
        return np.array([self.edge_side * float(self.out_abs_a(self.ed["wedge_out_mm"][1])),
                         self.wedge_end_b(unit_b_mm)])

    def units_in(self, b_lo, b_hi, film_offset_mm, first_number):
        """Edge-data units whose extent meets [b_lo, b_hi]: (number, unit start b) pairs.

        ``film_offset_mm`` is the b of the start of unit ``first_number`` (where the photograph lies
        on the edge-data master: a property of each photograph).
        """
        p = self.ed["unit_pitch_mm"]
        k0 = int(np.floor((b_lo - film_offset_mm) / p)) - 1
        k1 = int(np.ceil((b_hi - film_offset_mm) / p)) + 1
        return [(self.unit_number(first_number + k), film_offset_mm + k * p) for k in range(k0, k1 + 1)]

    def wedge_steps(self, unit_b_mm):
        """The unit's gray wedge: (rectangle, level) of each step, darkest first, along +b."""
        e = self.ed
        o0, o1 = self.out_abs_a(e["wedge_out_mm"])
        L, b0 = e["step_length_mm"], unit_b_mm + e["wedge_b_mm"]
        return [((float(o0), b0 + i * L, float(o1), b0 + (i + 1) * L), float(t)) for i, t in enumerate(e["gray_steps"])]

    def glyph_boxes(self, number, unit_b_mm):
        """The unit's printed number: (digit, centre ``|a|``, (b of its foot, b of its top)) of each glyph.

        Typeset, ``digit_size_mm`` = [height along b, width across], its top toward +b and its right
        side outward, most significant digit nearest the format — as a reader sees them in the photo
        frame, mirror-imaged in the scan's pixels (FINDINGS §3).
        """
        e = self.ed
        foot, top = e["number_b_mm"]
        return [(int(ch), float(self.out_abs_a(o)), (unit_b_mm + foot, unit_b_mm + top))
                for ch, o in zip(f"{int(number):03d}", e["digit_out_mm"])]

    def bars(self, unit_b_mm):
        """The unit's resolving-bar groups (FINDINGS §4d: three-bar groups of 31 → 14 µm pitch,
        0.22–0.53 mm out, along and across the film): list of (rectangle, level)."""
        e = self.ed
        o0, o1 = e["bars_out_mm"]
        out = []
        b = unit_b_mm + e["wedge_b_mm"]
        for g, pitch in enumerate(e["bar_pitches_mm"]):
            length = e["bar_group_mm"]
            w = pitch / 2
            for j in range(3):
                if g % 2 == 0:       # bars along the film, stacked outward
                    a0 = self.format_edge_a_mm + o0 + j * pitch
                    out.append(((a0, b, a0 + w, b + length), e["mark_level"]))
                else:                # bars across the film, side by side along b
                    out.append(((self.format_edge_a_mm + o0, b + j * pitch, self.format_edge_a_mm + o1, b + j * pitch + w),
                                e["mark_level"]))
            b += length + e["bar_gap_mm"]
        return out

    def rectangles_in(self, b_lo, b_hi):
        """The continuous row of rectangles over [b_lo, b_hi] (fixed to the master's origin)."""
        e = self.ed
        p, L = e["rectangle_pitch_mm"], e["rectangle_length_mm"]
        k = np.arange(np.floor(b_lo / p) - 1, np.ceil(b_hi / p) + 1)
        a0, a1 = self.out_abs_a(e["rectangles_out_mm"])
        return [((float(a0), kk * p, float(a1), kk * p + L), e["mark_level"]) for kk in k]

    def diagonals_in(self, b_lo, b_hi):
        """The 45° lines over [b_lo, b_hi]: (polygon in (``|a|``, b), level) each, rising toward +b outward."""
        e = self.ed
        o0, o1 = e["diagonals_out_mm"]
        sp, w = e["diagonal_spacing_mm"], e["diagonal_width_mm"] * np.sqrt(2)    # width across → along b
        a0, a1 = float(self.out_abs_a(o0)), float(self.out_abs_a(o1))
        k = np.arange(np.floor((b_lo - (o1 - o0)) / sp) - 1, np.ceil(b_hi / sp) + 1)
        return [(np.array([(a0, kk * sp), (a1, kk * sp + (a1 - a0)), (a1, kk * sp + (a1 - a0) + w), (a0, kk * sp + w)]),
                 e["diagonal_level"]) for kk in k]

    def signed(self, rect):
        """A rectangle (in ``|a|``) put on the edge-data side: returns (a_min, b0, a_max, b1)."""
        a0, b0, a1, b1 = rect
        if self.edge_side > 0:
            return (a0, b0, a1, b1)
        return (-a1, b0, -a0, b1)
