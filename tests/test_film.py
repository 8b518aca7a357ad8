"""The film format (defined once), the renderer's truth, and the film reduction on a rendered photograph."""
import json
import shutil

import cv2
import numpy as np
import pytest

from framelets.film import FilmFormat
from framelets.photo import FrameletSolution, reduce_photo
from framelets.render import RenderOptions, halfplane_coverage
from pipeline.synthetic.render import render_site
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES

SCALE = 0.25      # small fixtures: 100 µm per pixel at 35 mm scale, 13.9 µm at spacecraft scale


@pytest.fixture(scope="module")
def film():
    return FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))


def test_readout_covers_the_format_with_overlap(film):
    frs = film.framelets()
    assert len(frs) == 26
    lo, hi = frs[0].b_start_mm, frs[-1].b_start_mm + film.scan_length_mm
    assert lo <= -film.format_mm[1] / 2 and hi >= film.format_mm[1] / 2
    assert film.scan_length_mm - film.framelet_pitch_mm == pytest.approx(0.137)
    assert [f.direction for f in frs[:4]] == [1, -1, 1, -1]


def test_full_resolution_framelet_is_like_the_usgs_strips(film):
    rows, cols = film.framelet_shape_px(1.0)
    assert 900 < rows < 1050 and 16000 < cols < 17500     # about 970 × 16 550 at 25 µm


def test_sawteeth(film):
    """The notches as the USGS measured them on LO III's medium camera (frame 3083M): 84, 42 along
    each edge, even on the edge-data side, 1.524 mm apart (0.060 in), corner "a" 0.216 mm before "b",
    the square side 0.128 mm high over corner "b"."""
    t = film.sawteeth
    assert len(t) == 84 and t.shape[1] == 4
    centre = (t[:, 2] + t[:, 3]) / 2
    # the principal point lies between the 21st and 22nd positions along b (3083M: 0.69 and 0.83 mm
    # from their centres), so notches 41–44 are the nearest: Jones' "43rd" is one of the two
    near = t[np.argsort(np.abs(centre))[:4], 0]
    assert set(near) == {41, 42, 43, 44} and np.abs(centre[near.astype(int) - 1]).max() < 1.0
    assert np.all(np.sign(t[t[:, 0] % 2 == 0, 1]) == film.edge_side)   # even on the edge-data side
    assert np.allclose(np.abs(t[:, 1]), film.format_edge_a_mm)
    for side in (1, 0):
        b = t[t[:, 0] % 2 == side, 3]
        assert np.allclose(np.diff(b), 1.52405, atol=0.0011)             # rounded to the µm
    assert np.allclose(t[:, 3] - t[:, 2], 0.216, atol=0.0011)
    tri = film.tooth_polygon(42)                                         # notch 43: a, apex, b
    assert tri[1, 1] == tri[2, 1]                                        # square over corner "b"
    assert np.isclose(abs(tri[1, 0]) - abs(tri[2, 0]), 0.128)            # apex outward
    assert [c for _, c, _, _ in film.corner_table()[:2]] == ["a", "b"]


def test_sawtooth_tables_are_the_fit_to_the_labels():
    """The camera files' tables are what bench/real_film/sawtooth_tables.py fits to the USGS labels
    (to the table's µm rounding), and they reproduce each borrowed frame's fiducials to the scatter
    of that frame about its own line (16 µm for 3083M, 15 µm for 3133H): the layout is the labels'."""
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "sawtooth_tables", Path(__file__).parents[1] / "bench" / "real_film" / "sawtooth_tables.py")
    st = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(st)
    rows = st.read_fiducials()
    for name, (frame, count) in st.SOURCES.items():
        f = FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / f"{name}.toml"))
        assert f.sawteeth.shape == (count, 4)
        assert np.abs(f.sawteeth - st.table_for(name, rows)).max() <= 0.0005 + 1e-9
        by_n = {int(r[0]): r for r in f.sawteeth}
        d = np.array([(-y - by_n[n][1], x - by_n[n][2 if c == "a" else 3]) for fr, n, c, x, y in rows if fr == frame])
        fit = st.fit_frame(rows, frame)
        assert np.sqrt(np.mean(d[:, 1] ** 2)) <= fit["rms_um"] / 1e3 + 0.001
        # across the film: the labels' edges less the half of their asymmetry we chose to centre
        assert np.abs(d[:, 0]).max() <= abs(sum(fit["edges_y_mm"])) / 2 + 0.02


def test_edge_data_layout(film):
    """One unit as on real film (FINDINGS §§2–3): the number at its start, the wedge of eight
    0.2046 mm steps brightening along +b from 0.358 mm, its end 0.065 mm before the next number,
    the reference point at the end's outer corner; everything outside the format on the edge-data side."""
    steps = film.wedge_steps(10.0)
    assert len(steps) == 8 and [t for _, t in steps] == sorted(t for _, t in steps)
    assert np.isclose(steps[0][0][1], 10.358) and np.allclose([r[3] - r[1] for r, _ in steps], 0.2046)
    ref = film.reference_point(10.0)
    assert np.isclose(ref[1], steps[-1][0][3]) and np.isclose(ref[0], film.edge_side * steps[-1][0][2])
    assert np.isclose(10.0 + film.ed["unit_pitch_mm"] - ref[1], 0.065, atol=1e-3)
    glyphs = film.glyph_boxes(846, 10.0)
    assert [d for d, _, _ in glyphs] == [8, 4, 6]
    assert glyphs[0][1] < glyphs[1][1] < glyphs[2][1]                  # most significant nearest the format
    every = ([r for r, _ in steps] + [r for r, _ in film.bars(10.0)] + [r for r, _ in film.rectangles_in(9, 12)])
    assert min(r[0] for r in every) > film.format_edge_a_mm + film.tooth_height_mm     # beyond the notches
    assert max(r[2] for r in every) < film.sweep_a_mm[1] if film.edge_side > 0 else True


def test_halfplane_coverage_is_symmetric_about_the_edge():
    u = np.linspace(-3, 3, 61)
    for ang in (0.0, 0.3, np.pi / 4):
        d = np.array([np.cos(ang), np.sin(ang)])
        p0, p1 = np.zeros(2), d
        n = np.array([-d[1], d[0]])
        c_plus = halfplane_coverage(u * n[0], u * n[1], p0, p1)
        c_minus = halfplane_coverage(-u * n[0], -u * n[1], p0, p1)
        np.testing.assert_allclose(c_plus + c_minus, 1.0, atol=1e-12)


@pytest.fixture(scope="module")
def rendered(sites, tmp_path_factory, film):
    d = sites.scans("IP-5", ["A10"], tmp_path_factory.mktemp("scan") / "IP-5", SCALE)
    return d / "scans" / "A10"


@pytest.fixture(scope="module")
def reduced(rendered, film):
    return reduce_photo(rendered, film, SCALE, progress=False), json.loads((rendered / "scan_truth.json").read_text())


def test_directions_and_numbers(reduced):
    red, truth = reduced
    n_true = n_read = 0
    for f in red.framelets:
        t = truth["framelets"][f.index]
        assert f.direction == t["direction"]
        for g in f.marks.gray_scales:
            px = f.marks.to_file_px(g.reference_px)
            match = [r for r in t["reference_points"] if np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]) < 5]
            assert len(match) == 1
            n_true += 1
            if g.number_ok:
                assert g.number == match[0]["number"]          # never silently wrong
                n_read += 1
            else:
                assert g.note                                   # every unread number is reported
    assert n_read / n_true > 0.85, (n_read, n_true)


def test_mark_positions_against_truth(reduced):
    red, truth = reduced
    ref, teeth = [], []
    for f in red.framelets:
        t = truth["framelets"][f.index]
        for g in f.marks.gray_scales:
            px = f.marks.to_file_px(g.reference_px)
            r = min(t["reference_points"], key=lambda r: np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]))
            ref.append(px - [r["u_px"], r["v_px"]])
        true_corners = {(s["number"], s["corner"]): (s["u_px"], s["v_px"]) for s in t["sawteeth"]}
        for tooth in f.marks.teeth:
            teeth += list(f.marks.to_file_px(tooth.corners_px) - [true_corners[(tooth.number, c)] for c in "ab"])
    ref, teeth = np.array(ref), np.array(teeth)
    teeth = teeth[np.isfinite(teeth).all(1)]                 # a slanted corner not found is NaN
    # at this ¼ scale the blur is 4× shorter in pixels with the same noise: references measured over
    # three photographs 0.07–0.1 px; the notches' corners (sides of 9 and 18 px: the real notch,
    # 0.128 × 0.216 mm) 0.03 px across the edge, 0.11 px along it on IP-5 A01; asserted with room
    # for a photograph's scatter
    assert np.sqrt(np.mean(ref ** 2)) < 0.15
    assert np.sqrt(np.mean(teeth[:, 0] ** 2)) < 0.08
    assert np.sqrt(np.mean(teeth[:, 1] ** 2)) < 0.25


def test_photo_coordinates_and_magnification(reduced, film):
    red, truth = reduced
    errs, mag = [], []
    rng = np.random.default_rng(0)
    for f in red.framelets:
        t = truth["framelets"][f.index]
        T = np.array(t["pixel_to_photo"])
        rows, cols = f.shape
        P = np.stack([rng.uniform(0, cols - 1, 100), rng.uniform(0, rows - 1, 100)], 1)
        true = P @ T[:, :2].T + T[:, 2]
        inside = (np.abs(true) <= np.array(film.format_mm) / 2).all(1)     # points of the photograph
        errs.append(f.file_to_photo(P[inside]) - true[inside])
        mag.append(f.magnification(film, SCALE) / t["magnification"] - 1)
    errs = np.vstack(errs) * 1e3
    assert np.sqrt(np.mean(np.square(mag))) < 1e-4
    # the 1 µm at 25 µm scans, scaled by the pixel size (4× here), is 4 µm; asserted tighter
    assert np.sqrt(np.mean(errs ** 2)) < 3.0


def test_photo_jacobian_matches_finite_differences():
    for direction in (1, -1):
        f = FrameletSolution(0, "f", direction, (240, 4200), np.array([3.4e-3, 2e-6, 2e-4, 1.5, -7.0]),
                             np.array([2100.0, 120.0]))
        P = np.array([[10.0, 5.0], [4000.0, 230.0], [2100.0, 120.0]])
        J = f.photo_jacobian(P)
        x0 = f.params.copy()
        for i, h in enumerate((1e-6, 1e-6, 1e-4, 1e-3, 1e-3)):     # bilinear: central differences exact
            f.params = x0 + h * np.eye(5)[i]
            up = f.file_to_photo(P)
            f.params = x0 - h * np.eye(5)[i]
            dn = f.file_to_photo(P)
            f.params = x0
            np.testing.assert_allclose(J[:, :, i], (up - dn) / (2 * h), rtol=1e-6, atol=1e-9)


def test_adjustment_jacobian_matches_finite_differences(rendered, film):
    """Marks, format edges, tie points, the edge-data offset and the priors, all rows."""
    from framelets.photo import adjust, detect_framelet
    det = {i: detect_framelet(rendered / f"framelet_{i + 1:02d}.png", i, film, SCALE) for i in range(5)}
    seen = {}

    def check(resid, jac, x, kinds):
        J = jac(x)
        h = np.maximum(np.abs(x) * 1e-7, 1e-10)
        E = np.eye(x.size)
        Jn = np.stack([(resid(x + h[i] * E[i]) - resid(x - h[i] * E[i])) / (2 * h[i]) for i in range(x.size)], 1)
        seen.update(err=np.abs(J - Jn).max() / np.abs(J).max(), kinds=set(kinds))

    adjust(rendered, det, film, SCALE, _check_jacobian=check)
    assert seen["kinds"] == {"tooth", "ref", "edge", "tie"}
    assert seen["err"] < 1e-6


def test_film_covariance_predicts_the_errors(reduced, film):
    """The adjustment's covariance (variance components per kind of mark) against the true errors
    of test points: measured z RMS 1.3–1.5 at both scales (errors shared by a mark's kind are not in
    the model); asserted within a factor 2 either way."""
    red, truth = reduced
    z = []
    rng = np.random.default_rng(1)
    for f in red.framelets:
        T = np.array(truth["framelets"][f.index]["pixel_to_photo"])
        rows, cols = f.shape
        P = np.stack([rng.uniform(0, cols - 1, 40), rng.uniform(0, rows - 1, 40)], 1)
        true = P @ T[:, :2].T + T[:, 2]
        inside = (np.abs(true) <= np.array(film.format_mm) / 2).all(1)
        C = red.reading_covariance(f.index, P[inside, 0], P[inside, 1])
        e = f.file_to_photo(P[inside]) - true[inside]
        z.append(e / np.sqrt(np.stack([C[:, 0, 0], C[:, 1, 1]], 1)))
    z_rms = np.sqrt(np.mean(np.vstack(z) ** 2))
    assert 0.5 < z_rms < 2.0, z_rms
    assert 0.5 < red.sigma0 < 1.5


def test_bad_framelets_are_reported_and_the_rest_processed(rendered, film, tmp_path):
    d = tmp_path / "A10"
    shutil.copytree(rendered, d)
    (d / "framelet_05.png").unlink()                                          # missing
    data = (d / "framelet_07.png").read_bytes()
    (d / "framelet_07.png").write_bytes(data[: len(data) // 3])               # truncated
    import cv2
    cv2.imwrite(str(d / "framelet_09.png"), np.zeros((10, 10), np.uint8))    # wrong resolution
    rows, cols = film.framelet_shape_px(SCALE)
    cv2.imwrite(str(d / "framelet_11.png"), np.full((rows, cols), 40, np.uint8))   # blank
    red = reduce_photo(d, film, SCALE, progress=False)
    probs = {p["file"]: p["problem"] for p in red.problems}
    assert "missing" in probs["framelet_05"]
    assert "cannot decode" in probs["framelet_07.png"]
    assert "expected" in probs["framelet_09.png"] and "10 × 10" in probs["framelet_09.png"]
    assert "blank" in probs["framelet_11.png"]
    assert len(red.framelets) == 22


def test_framelet_out_of_order_is_flagged(rendered, film, tmp_path):
    d = tmp_path / "A10"
    shutil.copytree(rendered, d)
    a, b = d / "framelet_13.png", d / "framelet_15.png"
    tmp = d / "x.png"
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)
    red = reduce_photo(d, film, SCALE, progress=False)
    flagged = {p["file"] for p in red.problems if "out of order" in p["problem"]}
    assert {"framelet_13.png", "framelet_15.png"} <= flagged


def test_framelet_in_the_wrong_direction_is_recognised(rendered, film, tmp_path):
    import cv2
    d = tmp_path / "A10"
    shutil.copytree(rendered, d)
    img = cv2.imread(str(d / "framelet_03.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(d / "framelet_03.png"), img[:, ::-1])          # scanned the other way
    red = reduce_photo(d, film, SCALE, progress=False)
    assert any(p["file"] == "framelet_03.png" and "swept toward" in p["problem"] for p in red.problems)
    truth = json.loads((d / "scan_truth.json").read_text())["framelets"][2]
    sol = [f for f in red.framelets if f.file == "framelet_03.png"][0]
    assert sol.direction == -truth["direction"]
    T = np.array(truth["pixel_to_photo"])
    cols = sol.shape[1]
    P = np.array([[10.0, 50.0], [2000.0, 120.0], [4000.0, 200.0]])
    true = np.stack([cols - 1 - P[:, 0], P[:, 1]], 1) @ T[:, :2].T + T[:, 2]
    assert np.abs(sol.file_to_photo(P) - true).max() * 1e3 < 10.0    # µm, as the other framelets


def test_measurements_from_scans(sites, tmp_path):
    """scans → film reduction → measurements.csv, at the features' true pixels plus pointing noise
    (``readings_from_truth``: the film's error model tested alone): the readings scatter about the
    truth as the pointing noise and the film reduction's error together, √(σ_p² + σ_f²)."""
    import csv
    from pipeline.synthetic.truth_readings import readings_from_truth
    d = sites.scans("IP-5", ["A09", "A10", "A11"], tmp_path / "IP-5", SCALE)
    out, problems = readings_from_truth(d, tmp_path / "from-scans", SCALE, progress=False)
    assert sum("no scans" in p["problem"] for p in problems) == 17
    rows = list(csv.DictReader((out / "measurements.csv").open()))
    truth = {}
    for pid in ("A09", "A10", "A11"):
        st = json.loads((d / "scans" / pid / "scan_truth.json").read_text())
        for fr in st["framelets"]:
            for f in fr["features"]:
                truth.setdefault((f["feature_id"], pid), (f["a_mm"], f["b_mm"]))
    err = np.array([[float(r["a_mm"]) - truth[(r["feature_id"], r["photo_id"])][0],
                     float(r["b_mm"]) - truth[(r["feature_id"], r["photo_id"])][1]] for r in rows]) * 1e3
    # σ_mm is the marginal σ: pointing (≈ 5.9 µm, 4 m at lunar scale) with the film part added
    sigma = np.array([float(r["sigma_mm"]) for r in rows]) * 1e3
    assert len(rows) > 300
    rms = np.sqrt(np.mean(err ** 2))
    assert 0.85 * np.sqrt(np.mean(sigma ** 2)) < rms < 1.15 * np.sqrt(np.mean(sigma ** 2)), (rms, sigma.mean())
    # the film part in full beside it, one entry per reading
    from pipeline.io.filmcov import read_film_covariance
    fc = read_film_covariance(out)
    assert fc.feature_id.size == len(rows) and set(fc.cov) == {"A09", "A10", "A11"}
    assert np.all(fc.sigma_independent_mm * 1e3 <= sigma + 1e-9)
    sig_ind, blocks = fc.blocks(np.array([r["feature_id"] for r in rows]), np.array([r["photo_id"] for r in rows]))
    film_var = np.concatenate([np.einsum("ip,pq,iq->i", F, C, F).reshape(-1, 2).mean(1) for _, F, C in blocks])
    order = np.concatenate([idx for idx, _, _ in blocks])
    np.testing.assert_allclose(np.hypot(sig_ind[order], np.sqrt(film_var)) * 1e3, sigma[order], rtol=1e-6)


@pytest.fixture(scope="module")
def high_resolution(rendered):
    """The same exposure through the 610 mm camera: the second instance of the film format."""
    cam = load_camera(SAMPLES / "cameras" / "lo-high-610mm.toml")
    site_dir = rendered.parent.parent
    render_site(site_dir, RenderOptions(scale=SCALE, progress=False), photos=["A10"], camera=cam)
    d = site_dir / "scans-lo-high-610mm" / "A10"
    hr = FilmFormat.from_camera(cam)
    return hr, reduce_photo(d, hr, SCALE, progress=False), json.loads((d / "scan_truth.json").read_text())


@pytest.mark.slow       # 87 framelets rendered and reduced (30 s): make test-slow
def test_high_resolution_format(high_resolution):
    """87 framelets in 3 subframes, 286 sawteeth; measured at this ¼ scale on A10: 86 of 87 framelets
    (one has a format edge inside a long shadow: reported), numbers 169/172 with none wrong, sawteeth
    0.05 px, references 0.1 px, test points 0.75 µm, magnification 2e-5."""
    hr, red, truth = high_resolution
    assert hr.n_framelets == 87 and hr.subframes == 3 and len(hr.sawteeth) == 286
    assert [f["subframe"] for f in truth["framelets"]].count(2) == 87 - 2 * 29
    assert len(red.framelets) >= 84
    missing = {f["file"] for f in truth["framelets"]} - {f.file for f in red.framelets}
    assert missing <= {p["file"] for p in red.problems}            # every framelet not used is reported
    teeth, errs, n_read, n_ok = [], [], 0, 0
    rng = np.random.default_rng(0)
    for f in red.framelets:
        t = truth["framelets"][f.index]
        true_corners = {(s["number"], s["corner"]): (s["u_px"], s["v_px"]) for s in t["sawteeth"]}
        for x in f.marks.teeth:
            teeth += list(f.marks.to_file_px(x.corners_px) - [true_corners[(x.number, c)] for c in "ab"])
        for g in f.marks.gray_scales:
            px = f.marks.to_file_px(g.reference_px)
            r = min(t["reference_points"], key=lambda r: np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]))
            n_read += 1
            if g.number_ok:
                assert g.number == r["number"]                          # never silently wrong
                n_ok += 1
        T = np.array(t["pixel_to_photo"])
        rows, cols = f.shape
        P = np.stack([rng.uniform(0, cols - 1, 40), rng.uniform(0, rows - 1, 40)], 1)
        true = P @ T[:, :2].T + T[:, 2]
        inside = (np.abs(true) <= np.array(hr.format_mm) / 2).all(1)
        errs.append(f.file_to_photo(P[inside]) - true[inside])
    assert n_ok / n_read > 0.9
    teeth = np.array(teeth)
    teeth = teeth[np.isfinite(teeth).all(1)]
    assert np.sqrt(np.mean(np.square(teeth))) < 0.2                  # as the 80 mm format at this scale
    assert np.sqrt(np.mean(np.vstack(errs) ** 2)) * 1e3 < 3.0


def test_fit_tone_recovers_a_power_law_with_noise_and_an_outlier():
    from framelets.tone import fit_tone
    rng = np.random.default_rng(3)
    T = np.array([0.92, 0.78, 0.64, 0.50, 0.36, 0.22])
    levels = 0.87 * T[None, :] ** 1.13 * (1 + rng.normal(0, 0.003, (3, 6)))
    levels[1, 4] *= 0.8                                   # a speck on one step
    tone = fit_tone(levels, T)
    # 17 steps at 0.3 % level noise over a log-T spread of 1.4: σ(γ) ≈ 0.002
    assert tone.gamma == pytest.approx(1.13, abs=0.008) and tone.gain == pytest.approx(0.87, rel=0.01)
    assert tone.n_rejected == 1
    np.testing.assert_allclose(tone.linearise(0.87 * T ** 1.13), T, rtol=0.01)
    assert fit_tone(levels[:1, :3], T[:3]) is None         # fewer than four steps


def test_tone_from_the_gray_scales_against_truth(reduced, film):
    """γ of the re-recording's non-linearity, per framelet: measured 0.0026 RMS at this scale."""
    red, truth = reduced
    err = [f.marks.tone.gamma - truth["framelets"][f.index]["gamma"] for f in red.framelets if f.marks.tone]
    assert len(err) >= 24
    assert np.sqrt(np.mean(np.square(err))) < 0.01


def _as_the_crop_lies(path, film, px_mm, edge_row=140.0, start_col=10):
    """A rendered framelet's edge data laid as lo.crp.jpg lies (edge data above, the format below,
    2.66 mm of its scan line along the columns): ``bench/real_film/side_by_side.py``'s view, what the
    real-film detectors are given."""
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "side_by_side", Path(__file__).parents[1] / "bench" / "real_film" / "side_by_side.py")
    sbs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sbs)
    truth = json.loads((path.parent / "scan_truth.json").read_text())
    index = next(f["index"] for f in truth["framelets"] if f["file"] == path.name)
    n_cols = int(2.66 / px_mm)
    view, fr = sbs.rendered_view(path, film, (220, n_cols + 2 * start_col), px_mm,
                                 film.first_framelet_b_mm + index * film.framelet_pitch_mm, edge_row,
                                 (start_col, start_col + n_cols - 1))
    return view, fr, truth


def test_real_film_detectors_read_the_rendered_edge_data(rendered, film):
    """The detectors written for real film (framelets.realmarks, checked on lo.crp.jpg) find on the
    renderer's film what they find on the real: the format edge, the wedge's steps, the notches'
    corners, the row of rectangles at its measured pitch — and never a wrong number. Measured at this
    ¼ scale (13.9 µm a pixel, twice the 50 µm product's) on IP-5 A10's first ten framelets: the
    edge and the rectangles on all, 4–8 wedge steps, the notch in every window that holds one,
    numbers mostly unread (the glyphs are 11 px tall) and none wrong."""
    from framelets.realmarks import find_marks
    px_mm = film.scan_pixel_mm / film.magnification / SCALE
    n_edge = n_wedge = n_rect = 0
    for i in range(1, 11):
        view, fr, truth = _as_the_crop_lies(rendered / f"framelet_{i:02d}.png", film, px_mm)
        res = find_marks(view, pixel_um=px_mm * 1e3)
        kinds = [m.kind for m in res.marks]
        n_edge += "format-edge" in kinds
        n_wedge += kinds.count("wedge-step") >= 4
        if res.rectangles is not None and len(res.rectangles.index) >= 5:
            n_rect += abs(res.rectangles.pitch_mm / film.ed["rectangle_pitch_mm"] - 1) <= 0.04
        b0 = film.first_framelet_b_mm + fr["index"] * film.framelet_pitch_mm
        true = {n for n, ub in film.units_in(b0, b0 + 2.66, truth["edge_data_offset_mm"],
                                             truth["edge_data_first_number"]) if b0 - 0.2 < ub < b0 + 2.66}
        for m in res.marks:
            if m.kind == "number" and m.number >= 0:
                assert m.number in true                         # read, it is right
    assert n_edge >= 9 and n_wedge >= 9 and n_rect >= 9, (n_edge, n_wedge, n_rect)
