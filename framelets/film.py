"""The Lunar Orbiter film format, defined once (Jones 1969, "Characteristics of Lunar Orbiter
photographs"; SPEC "Film reduction").

Every dimension comes from the camera file (``[film]``, ``[sawteeth]``, ``[sawtooth_shape]``,
``[edge_data]``); this module turns them into geometry, in millimetres at spacecraft-film scale in the
photo frame (a across the film, b along it, origin at the principal point):

* the readout: framelet k (0-based) scans b ∈ [b₀ + k·p, b₀ + k·p + L] (p = 2.54 mm advance,
  L = 2.677 mm scan line), sweeping across a over ``sweep_a_mm``, toward +a for even k (when the
  first sweep is +a) and toward −a for odd k — neighbours overlap by L − p ≈ 0.14 mm;
* the sawteeth: 45° right-triangle notches, apex at the calibrated position, legs meeting the
  format edge ``depth`` either side;
* the edge data: units of pitch ``unit_pitch_mm`` along b, each a three-digit number, a gray scale
  whose reference point is the corner of its first step nearest the format at lowest b, and a line
  pattern; and a continuous row of small rectangles.

A framelet on the 35 mm re-recording is an image whose column axis u runs along the sweep and whose
row axis v runs along b; :func:`framelet_transform` gives the nominal pixel → photo affine map.
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# seven-segment numerals: segments a–g as (a0, b0, a1, b1) in units of the glyph, a down the glyph
# (0 top → 1 bottom), b across it (0 left → 1 right); the stroke width is added when drawn
_SEG = {"a": (0, 0, 0, 1), "b": (0, 1, 0.5, 1), "c": (0.5, 1, 1, 1), "d": (1, 0, 1, 1),
        "e": (0.5, 0, 1, 0), "f": (0, 0, 0.5, 0), "g": (0.5, 0, 0.5, 1)}
DIGIT_SEGMENTS = {0: "abcdef", 1: "bc", 2: "abdeg", 3: "abcdg", 4: "bcfg", 5: "acdfg", 6: "acdefg",
                  7: "abc", 8: "abcdefg", 9: "abcdfg"}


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
    sawteeth: np.ndarray       # (n, 3): number, apex a, apex b
    tooth_depth_mm: float
    format_edge_a_mm: float
    ed: dict                   # the [edge_data] table
    subframes: int = 1         # re-recorded in this many subframes of consecutive framelets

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
                or not all(isinstance(row, list) and len(row) == 3 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in row)
                    for row in table)):
            raise InputError(path, "key 'sawteeth.table': expected at least four [number, x_mm, y_mm] rows of "
                             "finite numbers", toml_line(path, "table"))
        teeth = np.array(table, float)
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
        # number reader, issue 28's fuzzing): positions, then sizes (> 0), then [a, b] pairs
        ed = dict(ed)
        for k in ("gray_a_mm", "gray_offset_b_mm", "number_a_mm", "lines_offset_b_mm"):
            ed[k] = toml_get(ed, k, path, "number", "edge_data.", lo=-1e4, hi=1e4, unit="mm")
        for k in ("unit_pitch_mm", "digit_stroke_mm", "line_width_mm", "line_spacing_mm", "rectangle_pitch_mm",
                  "rectangle_length_mm"):
            ed[k] = pos(ed, k, "edge_data.", hi=100.0)
        ed["digit_gap_mm"] = toml_get(ed, "digit_gap_mm", path, "number", "edge_data.", lo=0.0, hi=100.0, unit="mm")
        for k in ("band_a_mm", "digit_size_mm", "step_size_mm", "rectangles_a_mm"):
            ed[k] = toml_get(ed, k, path, 2, "edge_data.")
        for k in ("digit_size_mm", "step_size_mm"):
            if not all(x > 0 for x in ed[k]):
                raise InputError(path, f"key 'edge_data.{k}' = {ed[k]}: expected two sizes > 0 mm",
                                 toml_line(path, k))
        steps = ed.get("gray_steps")
        if not (isinstance(steps, list) and len(steps) >= 2
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x <= 1 for x in steps)):
            raise InputError(path, "key 'edge_data.gray_steps': expected two or more transmittances in (0, 1]",
                             toml_line(path, "gray_steps"))
        return cls(tuple(camera.format_mm), pos(f, "framelet_pitch_mm", "film."), pos(f, "scan_length_mm", "film."),
                   tuple(sweep), toml_get(f, "first_framelet_b_mm", path, "number", "film."), int(n),
                   +1 if f["first_sweep"] == "+a" else -1, pos(f, "nominal_magnification", "film.", 1e3),
                   toml_get(f, "framelet_margin_mm", path, "number", "film.", lo=0.0, hi=100.0, unit="mm"),
                   pos(f, "scan_pixel_mm", "film.", 10.0),
                   +1 if f["edge_data_side"] == "+a" else -1, teeth, pos(st, "depth_mm", "sawtooth_shape."),
                   pos(st, "format_edge_a_mm", "sawtooth_shape."), ed, int(sub))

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

    # ------------------------------------------------------------------ sawteeth
    def tooth_polygon(self, i):
        """Vertices (a, b) of notch ``i`` of the table: the apex and where its legs meet the format edge."""
        n, a, b = self.sawteeth[i]
        s = np.sign(a)
        edge = s * self.format_edge_a_mm
        d = abs(a - edge)
        return np.array([[edge, b - d], [a, b], [edge, b + d]])

    # ------------------------------------------------------------------ edge data
    def unit_number(self, n):
        return int(n) % 1000

    def reference_point(self, unit_b_mm):
        """(a, b) of a gray scale's reference point, for a unit starting at ``unit_b_mm``."""
        return np.array([self.ed["gray_a_mm"] * self.edge_side, unit_b_mm + self.ed["gray_offset_b_mm"]])

    def units_in(self, b_lo, b_hi, film_offset_mm, first_number):
        """Edge-data units whose extent meets [b_lo, b_hi]: (number, unit start b) pairs.

        ``film_offset_mm`` is the b of the start of unit ``first_number`` (where the photograph lies
        on the edge-data master: a property of each photograph).
        """
        p = self.ed["unit_pitch_mm"]
        k0 = int(np.floor((b_lo - film_offset_mm) / p)) - 1
        k1 = int(np.ceil((b_hi - film_offset_mm) / p)) + 1
        return [(self.unit_number(first_number + k), film_offset_mm + k * p) for k in range(k0, k1 + 1)]

    def digit_rectangles(self, digit, a_top, b_left):
        """Rectangles (a0, b0, a1, b1) in mm of a seven-segment numeral with its top-left at (a_top, b_left).

        The numeral reads along +b with its top toward the format (smaller ``|a|``).
        """
        h, w = self.ed["digit_size_mm"]
        t = self.ed["digit_stroke_mm"]
        out = []
        for seg in DIGIT_SEGMENTS[int(digit)]:
            a0, b0, a1, b1 = _SEG[seg]
            r = (a_top + a0 * (h - t), b_left + b0 * (w - t), a_top + a1 * (h - t) + t, b_left + b1 * (w - t) + t)
            out.append(r)
        return out

    def unit_elements(self, number, unit_b_mm):
        """Every bright element of one edge-data unit: list of (rectangle, transmittance).

        Rectangles are (a0, b0, a1, b1) in mm on the edge-data side (a0 < a1 in ``|a|``).
        """
        e = self.ed
        out = []
        w = e["digit_size_mm"][1]
        for i, ch in enumerate(f"{int(number):03d}"):
            for r in self.digit_rectangles(int(ch), e["number_a_mm"], unit_b_mm + i * (w + e["digit_gap_mm"])):
                out.append((r, 0.95))
        sa, sb = e["step_size_mm"]
        b0 = unit_b_mm + e["gray_offset_b_mm"]
        for i, t in enumerate(e["gray_steps"]):
            out.append(((e["gray_a_mm"], b0 + i * sb, e["gray_a_mm"] + sa, b0 + (i + 1) * sb), t))
        for i in range(3):
            bl = unit_b_mm + e["lines_offset_b_mm"] + i * e["line_spacing_mm"]
            out.append(((e["gray_a_mm"], bl, e["gray_a_mm"] + sa, bl + e["line_width_mm"]), 0.95))
        return out

    def rectangles_in(self, b_lo, b_hi):
        """The continuous row of small rectangles over [b_lo, b_hi] (fixed to the master's origin)."""
        e = self.ed
        p, L = e["rectangle_pitch_mm"], e["rectangle_length_mm"]
        k = np.arange(np.floor(b_lo / p) - 1, np.ceil(b_hi / p) + 1)
        a0, a1 = e["rectangles_a_mm"]
        return [((a0, kk * p, a1, kk * p + L), 0.95) for kk in k]

    def signed(self, rect):
        """A rectangle (in ``|a|``) put on the edge-data side: returns (a_min, b0, a_max, b1)."""
        a0, b0, a1, b1 = rect
        if self.edge_side > 0:
            return (a0, b0, a1, b1)
        return (-a1, b0, -a0, b1)
