"""The film format (defined once), the renderer's truth, and the film reduction on a rendered photograph."""
import json
import shutil

import numpy as np
import pytest

from framelets.detect import SEGMENT_DIGITS
from framelets.film import DIGIT_SEGMENTS, FilmFormat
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
    t = film.sawteeth
    assert len(t) == 84
    near = t[np.argsort(np.hypot(t[:, 1], t[:, 2]))[:2], 0]
    assert set(near) == {43, 44}
    assert np.all(np.sign(t[t[:, 0] % 2 == 0, 1]) == film.edge_side)   # even on the edge-data side
    pitch = np.diff(np.unique(t[:, 2]))
    assert np.allclose(pitch, 1.53)
    tri = film.tooth_polygon(43)
    legs = np.diff(tri, axis=0)
    assert np.allclose(np.abs(legs[:, 0]), np.abs(legs[:, 1]))           # 45° legs


def test_seven_segment_table_is_a_bijection():
    assert len(SEGMENT_DIGITS) == 10
    assert all(SEGMENT_DIGITS[frozenset(s)] == d for d, s in DIGIT_SEGMENTS.items())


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
        for tooth in f.marks.teeth:
            s = [s for s in t["sawteeth"] if s["number"] == tooth.number][0]
            teeth.append(f.marks.to_file_px(tooth.apex_px) - [s["u_px"], s["v_px"]])
    ref, teeth = np.array(ref), np.array(teeth)
    # at this ¼ scale the blur and the notch legs are 4× shorter in pixels with the same noise:
    # measured over three photographs 0.07–0.1 px for both (0.06 px at full scale); asserted with
    # room for a photograph's scatter
    assert np.sqrt(np.mean(ref ** 2)) < 0.15
    assert np.sqrt(np.mean(teeth ** 2)) < 0.2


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
        true_teeth = {s["number"]: s for s in t["sawteeth"]}
        teeth += [f.marks.to_file_px(x.apex_px) - [true_teeth[x.number]["u_px"], true_teeth[x.number]["v_px"]]
                  for x in f.marks.teeth]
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
