"""Real Lunar Orbiter film: the marks found on a USGS scan (ISIS3's lo.crp.jpg, public domain) against
what was measured on it by hand (bench/real_film/FINDINGS.md, cited by section), nothing where
nothing is, the ``lunarshape marks`` command, and the USGS-measured fiducials of three frames.

Every tolerance is the uncertainty FINDINGS states for the measurement, or the one the task set.
"""
import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from framelets.realmarks import MARK_COLUMNS, find_marks
from framelets.realmarks_edge import canonical_transform
from pipeline.errors import InputError

DATA = Path(__file__).resolve().parent / "data" / "real"
CRP, TRM, FIDUCIALS = DATA / "lo.crp.jpg", DATA / "lo.trm.jpg", DATA / "fiducials.csv"


@pytest.fixture(scope="module")
def crp():
    return cv2.imread(str(CRP), cv2.IMREAD_GRAYSCALE)


@pytest.fixture(scope="module")
def found(crp):
    return find_marks(crp)


def _one(res, kind, number=None):
    ms = [m for m in res.marks if m.kind == kind and (number is None or m.number == number)]
    assert len(ms) == 1, (kind, number, ms)
    return ms[0]


def _detail(m):
    return dict(kv.split("=", 1) for kv in m.detail.split(";") if "=" in kv)


# ---------------------------------------------------------------------------------- lo.crp.jpg
def test_format_edge(found):
    # FINDINGS §1: tilt +16.8 mrad, uncertain by about ±2 mrad with the scene (the task: ±3); rms 0.56 px;
    # the edge at y = 239.7 at x = 61 and 245.8 at x = 427 (edge data above: no turn)
    e = found.edge
    assert abs(e.tilt_mrad - 16.8) <= 3.0
    assert e.rms_px < 1.0
    assert found.quarter_turns == 0 and not found.flipped
    y_at = lambda x: e.a_px + e.b * x                                    # noqa: E731
    assert abs(y_at(61) - 239.7) < 1.2 and abs(y_at(427) - 245.8) < 1.2    # ±0.6 px wander, twice
    assert 1.0 < e.rise_px < 3.5                                         # 10–90 % 2.08 px


def test_gray_wedge(found):
    # FINDINGS §2: eight steps, levels 4.4 … 227.4 DN rising toward +x, boundaries (50 % crossings)
    # scattered < 0.8 px about the pitch, the two darkest uncertain by ~2 px
    w = found.wedge
    lv = [s.level_dn for s in w.steps]
    assert len(w.steps) >= 8
    assert all(b > a for a, b in zip(lv, lv[1:]))
    edges = [m for m in found.marks if m.kind == "wedge-step-edge"]
    x = {m.number: m.x_px for m in edges}
    for k, ref in zip(range(1, 9), (188.6, 216.9, 247.5, 276.5, 306.2, 335.6, 364.3, 394.4)):
        assert abs(x[k] - ref) <= (2.0 if k <= 2 else 0.8), (k, x[k], ref)
    assert abs(w.pitch_mm - 0.2046) < 0.8 * 2 / 29.46 * 0.2046           # two boundaries' scatter over a step
    ref_dn = (4.4, 6.5, 11.7, 28.7, 68.6, 152.1, 198.6, 227.4)
    for s, ref, sd in zip(w.steps, ref_dn, (2.2, 3.3, 5.5, 6.6, 14.0, 14.5, 10.5, 10.9)):
        # the step means differ only by which pixels are averaged: within their std over √(~100 px)
        assert abs(s.level_dn - ref) < max(1.0, 3 * sd / 10), (s.number, s.level_dn, ref)
    # the band: near side 0.54 mm, far side 0.745 mm from the edge, constant to ±1 px (FINDINGS §2)
    assert abs(w.near_mm - 0.5417) < 1.5 * 0.00694 and abs(w.far_mm - 0.743) < 1.5 * 0.00694
    # the white block ends at x = 126.55, cut by the scan's start at x ≈ 54 (FINDINGS §2)
    wb = _one(found, "white-block")
    assert "cut_by_scan_end=1" in wb.detail
    assert abs(found.wedge.white_block["x1_px"] - 126.55) < 1.0


def test_number_846(found):
    # FINDINGS §3: "846", typeset, mirror-imaged; the most significant digit nearest the format
    n = found.number
    assert n.ok and n.value == 846 and n.text == "846"
    num = _one(found, "number")
    assert num.number == 846 and "accepted=1" in num.detail
    for d in n.digits:
        assert d.score >= 0.6 and d.margin >= d.needed_margin >= 0.05
    assert n.mirrored_score > n.unmirrored_score + 0.05                  # it is printed mirror-imaged
    # glyph centres ±0.5 px (threshold extents, FINDINGS §3): "8" (150.5, 201.8), "4" (150.3, 161.5),
    # "6" (148.1, 125.4); the "4"'s box includes a thin stroke above it (FINDINGS §3 footnote)
    centres = {m.number: (m.x_px, m.y_px) for m in found.marks if m.kind == "digit"}
    for dgt, (x, y) in {8: (150.5, 201.8), 4: (150.3, 161.5), 6: (148.1, 125.4)}.items():
        assert np.hypot(centres[dgt][0] - x, centres[dgt][1] - y) < 1.5, (dgt, centres[dgt])


def test_sawtooth(found):
    # FINDINGS §5: square corner (203.3, 242.1); height 0.124 (outer light) – 0.131 mm (half light),
    # ±1 px; the outer-light corner at x ≈ 170 (between 170 and 186 by definition)
    assert len(found.teeth) == 1
    sq = _one(found, "tooth-corner-square", 1)
    assert np.hypot(sq.x_px - 203.3, sq.y_px - 242.1) <= 2.0
    t = found.teeth[0]
    assert 0.12 <= t.height_mm <= 0.14
    assert t.square_side == 1                                            # the square side at larger x
    sl = _one(found, "tooth-corner-slant", 1)
    assert 168 <= sl.x_px <= 186 and abs(sl.y_px - 241.5) < 2
    assert 0.155 - 0.01 <= t.base_mm <= 0.232 + 0.01                       # USGS a–b: 0.21–0.24 mm (§7)
    ap = _one(found, "tooth-apex", 1)
    assert abs(ap.x_px - 204.6) < 2 and 222 <= ap.y_px <= 226


def test_rectangles(found):
    # FINDINGS §4a: nine complete, 0.239 mm long, pitch 0.2825 mm ±4 %, 1.058–1.173 mm from the edge
    r = found.rectangles
    assert len(r.index) == 9
    assert abs(r.pitch_mm / 0.2825 - 1) <= 0.04
    assert abs(r.length_mm - 0.239) < 0.8 * 2 * 0.00694                  # std 0.8 px, twice
    assert abs(r.near_mm - 1.058) < 0.01 and abs(r.far_mm - 1.173) < 0.01


def test_dashed_lines_and_pixel(found):
    # FINDINGS §4c: x = 61.76 − 0.00189 y and 428.35 − 0.00344 y (rms 0.45 / 0.40 px), 366.27 px apart
    # → 6.935 µm per px against the nominal 6.944 (50 µm / 7.2)
    d = sorted((m for m in found.marks if m.kind == "dashed-line"), key=lambda m: m.x_px)
    assert len(d) == 2
    for m, (a, b) in zip(d, ((61.76, -0.00189), (428.35, -0.00344))):
        assert abs(m.x_px - (a + b * m.y_px)) < 0.5
    assert found.dash_spacing_px and abs(found.dash_spacing_px[0] - 366.3) <= 1.5
    assert found.pixel_source == "dashed lines"
    assert abs(found.pixel_um / 6.94 - 1) <= 0.005
    assert abs(found.dash_pixel_um - 6.935) < 0.02                        # 0.3 px of 366, FINDINGS' scatter


def test_every_orientation_gives_the_same_marks(crp, found):
    # the film turned (edge data left, right, below) and mirrored: the same marks, at the same places
    base = {(m.kind, m.number): (m.x_px, m.y_px) for m in found.marks}
    for k, flip in ((1, False), (2, True), (3, True)):
        view, to_input = canonical_transform(crp.shape, k, flip)
        res = find_marks(np.ascontiguousarray(view(crp)))
        got = {(m.kind, m.number): to_input(m.x_px, m.y_px) for m in res.marks}
        assert set(got) == set(base), (k, flip, set(got) ^ set(base))
        dev = max(np.hypot(got[q][0] - base[q][0], got[q][1] - base[q][1]) for q in base)
        assert dev < 0.05, (k, flip, dev)
        assert res.number.value == 846


def test_robust_to_dust_and_recompression(crp):
    # single bright and dark pixels (FINDINGS §6 found a few specks) and a JPEG at quality 90
    rng = np.random.default_rng(5)
    dusty = crp.copy()
    where = rng.choice(dusty.size, 400, replace=False)
    dusty.flat[where[:200]] = 255
    dusty.flat[where[200:]] = 0
    ok, buf = cv2.imencode(".jpg", crp, [cv2.IMWRITE_JPEG_QUALITY, 90])
    for img in (dusty, cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)):
        res = find_marks(img)
        assert res.number.value == 846
        assert len(res.wedge.steps) >= 8
        sq = _one(res, "tooth-corner-square", 1)
        assert np.hypot(sq.x_px - 203.3, sq.y_px - 242.1) <= 2.0
        assert abs(res.rectangles.pitch_mm / 0.2825 - 1) <= 0.04
        assert abs(res.dash_spacing_px[0] - 366.3) <= 1.5


def test_a_damaged_number_is_flagged_not_read(crp):
    # half of the "6" painted over with the dark strip's level and noise: the glyph is no longer a
    # digit, but its ink is there — the number must not be accepted as "84"
    rng = np.random.default_rng(3)
    img = crp.copy()
    img[112:138, 149:163] = rng.normal(12, 4, (26, 14)).clip(0, 255)
    res = find_marks(img)
    assert not res.number.ok and res.number.value == -1 and "?" in res.number.text
    m = _one(res, "number")
    assert m.number == -1 and "FLAGGED" in m.detail


def test_a_given_pixel_size_is_used(crp):
    res = find_marks(crp, pixel_um=50 / 7.2)
    assert res.pixel_source == "given" and res.pixel_um == pytest.approx(50 / 7.2)
    assert abs(res.dash_pixel_um / 6.935 - 1) < 0.003


# ---------------------------------------------------------------------------------- nothing to find
def _smooth_field(seed, sigma_px, shape=(400, 485)):
    f = cv2.GaussianBlur(np.random.default_rng(seed).normal(0, 1, shape), (0, 0), sigma_px)
    return (f - f.min()) / (f.max() - f.min()) * 255


@pytest.mark.parametrize("case", ["trimmed", "uniform", "noise", "smooth", "scene"])
def test_nothing_where_nothing_is(case, crp):
    img = {"trimmed": lambda: cv2.imread(str(TRM), cv2.IMREAD_GRAYSCALE),   # edge data set to 0 by ISIS trim
           "uniform": lambda: np.full((400, 485), 128, np.uint8),
           "noise": lambda: np.random.default_rng(1).normal(128, 40, (400, 485)).clip(0, 255),
           "smooth": lambda: _smooth_field(2, 10) + np.random.default_rng(3).normal(0, 4, (400, 485)),
           "scene": lambda: crp[250:, 53:437]}[case]()                    # real scene, no edge data
    res = find_marks(img)
    assert res.marks == [] and res.edge is None and res.number is None
    assert res.notes and "no format edge" in res.notes[0]


# ---------------------------------------------------------------------------------- the command
def _run(argv):
    from pipeline.commands import marks
    p = argparse.ArgumentParser(prog="lunarshape")
    marks.register(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(argv)
    a.func(a)


def test_marks_command_writes_csv_and_picture(tmp_path, capsys):
    out = tmp_path / "m"
    _run(["marks", str(CRP), "--out", str(out), "--camera", "lo-high-610mm"])
    with open(out / "marks.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == MARK_COLUMNS == ("kind", "number", "x_px", "y_px", "sigma_px", "detail")
    kinds = {r[0] for r in rows[1:]}
    assert {"format-edge", "wedge-step", "wedge-step-edge", "digit", "number", "tooth-corner-square",
            "tooth-corner-slant", "tooth-apex", "rectangle", "dashed-line"} <= kinds
    assert ["number", "846"] == [r[:2] for r in rows if r[0] == "number"][0]
    pic = cv2.imread(str(out / "marks.png"))
    assert pic is not None and pic.shape[0] >= 400
    run = json.loads((out / "marks.json").read_text())
    assert run["camera"] == "lo-high-610mm" and run["number"] == {"text": "846", "accepted": True}
    said = capsys.readouterr().out
    assert "846" in said and "mrad" in said and "µm" in said


def test_marks_command_scan_um(tmp_path):
    out = tmp_path / "m"
    _run(["marks", str(CRP), "--out", str(out), "--scan-um", "50"])
    assert json.loads((out / "marks.json").read_text())["pixel_source"] == "given"
    with pytest.raises(SystemExit):                                      # a usage error, exit 2
        _run(["marks", str(CRP), "--out", str(out), "--scan-um", "-5"])


def test_marks_command_refuses_what_is_not_film(tmp_path, monkeypatch, capsys):
    with pytest.raises(InputError, match="not film"):
        _run(["marks", str(TRM), "--out", str(tmp_path / "t")])
    assert not (tmp_path / "t").exists()                                 # nothing published
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    with pytest.raises(InputError, match="cannot be read"):
        _run(["marks", str(bad), "--out", str(tmp_path / "b")])
    # through lunarshape's own main: InputError → exit 2 with the reason
    from pipeline import cli
    if "marks" not in cli.COMMANDS:
        monkeypatch.setattr(cli, "COMMANDS", cli.COMMANDS + ("marks",))
    with pytest.raises(SystemExit) as e:
        cli.main(["marks", str(TRM), "--out", str(tmp_path / "t")])
    assert e.value.code == 2 and "not film" in capsys.readouterr().err


def test_marks_help_imports_no_numerical_library():
    probe = ("import argparse, sys\nfrom pipeline.commands import marks\n"
             "p = argparse.ArgumentParser(prog='lunarshape'); marks.register(p.add_subparsers())\n"
             "try:\n    p.parse_args(['marks', '--help'])\nexcept SystemExit:\n    pass\n"
             "print('MODULES', sorted({m.partition('.')[0] for m in sys.modules}))")
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    mods = set(eval(p.stdout.rpartition("MODULES ")[2]))
    assert "usage: lunarshape marks" in p.stdout
    assert not mods & {"numpy", "scipy", "cv2", "skimage", "PIL", "numba", "matplotlib"}, mods


# ---------------------------------------------------------------------------------- the labels
def test_fiducial_affine_of_the_labels():
    """The 6-parameter affine (sample, line) → (x, y) mm over every fiducial of a frame: what ISIS's
    ``LoCameraFiducialMap`` computes (``Affine::Solve`` over all of them, equal weights, IDs not used;
    LoCameraFiducialMap.cpp lines 86–99, FINDINGS §7). Its rms is 28.5 / 32.3 / 34.0 µm for 3083M /
    3133H / 4164H (FINDINGS §7: 28–35 µm), the pixel √|det| 6.945–6.950 µm, and the medium camera's
    x runs the other way (det > 0 against det < 0 for the high camera)."""
    frames = {}
    with open(FIDUCIALS, newline="") as fh:
        for r in csv.DictReader(fh):
            frames.setdefault(r["frame"] + ("M" if "MM" in r["instrument"] else "H"), []).append(
                [float(r[k]) for k in ("sample", "line", "x_mm", "y_mm")])
    assert {k: len(v) for k, v in frames.items()} == {"3083M": 6, "3133H": 30, "4164H": 30}
    for name, rms_ref in (("3083M", 28.5), ("3133H", 32.3), ("4164H", 34.0)):
        s, l, x, y = np.array(frames[name]).T
        A = np.c_[s, l, np.ones_like(s)]
        cx, *_ = np.linalg.lstsq(A, x, rcond=None)
        cy, *_ = np.linalg.lstsq(A, y, rcond=None)
        rms_um = 1000 * np.sqrt(np.mean((x - A @ cx) ** 2 + (y - A @ cy) ** 2))
        assert 28 <= rms_um <= 35 and abs(rms_um - rms_ref) < 0.1, (name, rms_um)
        det = cx[0] * cy[1] - cx[1] * cy[0]
        assert 6.944 <= 1000 * np.sqrt(abs(det)) <= 6.951, name
        assert (det > 0) == name.endswith("M")


def test_the_film_reductions_detectors_read_the_real_crop():
    """The film reduction's own detectors (framelets.detect, written for whole framelets), given a
    first map from the crop's format edge, find on lo.crp.jpg what was measured by hand (FINDINGS):
    the white block — the previous unit's wedge end — with its outer corner at (126.55, 133) px (§2:
    block end x 126.55, band top y 133; its levels 205 and 216 DN on the two steps wholly scanned),
    the number after it, 846, as that wedge's unit's successor (so 845), and the notch's square
    corner at (203.3, 242.1) px (§5). Hand measurements are 50 % crossings good to about half a
    pixel; the fitted lines are the detector's: one pixel allowed."""
    import importlib.util
    from framelets.detect import find_gray_scales, find_teeth
    from framelets.film import FilmFormat
    from pipeline.io.cameras import load_camera
    from pipeline.io.samples import SAMPLES
    spec = importlib.util.spec_from_file_location("pipeline_on_crop", DATA.parents[2] / "bench" / "real_film" / "pipeline_on_crop.py")
    pc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pc)
    film = FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))
    canon, valid, approx, edge, to_crop = pc.read_crop(CRP, film)
    wedges = find_gray_scales(canon, film, pc.SCALE, approx, valid=valid)
    assert len(wedges) == 1
    g = wedges[0]
    assert np.hypot(*(np.array(to_crop(*g.reference_px)) - (126.55, 133.0))) < 1.0
    assert g.number_ok and g.number == 845
    assert np.allclose(g.step_levels[-2:] * 255, (205, 216), atol=6)      # the block's noise 9.5 DN
    found = []
    for off in np.arange(0.0, 1.524, 0.15):
        found += find_teeth(canon, film, pc.SCALE, lambda a, b, off=off: approx(a, b - off), (edge, edge),
                            edge_width_px=edge.width_px, valid=valid)
    square = [np.array(to_crop(*t.corners_px[film.square_corner - 2])) for t in found]
    assert square and all(np.hypot(*(c - (203.3, 242.1))) < 1.0 for c in square)
