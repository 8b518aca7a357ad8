"""Measuring on the scans (pipeline/measuring/measure.py) on a rendered IP-5 subset, the hard way.

One rendering is shared by every test here: four photographs of IP-5 (A09–A12) at scale 0.25,
plus two bad photographs — A13 holds A10's scans at another size (scans of another camera or
resolution), A14 unreadable files. ``truth.json`` and every ``scan_truth.json`` are moved out of
the tree while the site is measured and reduced, then put back to evaluate the result.
"""
import csv
import shutil

import cv2
import numpy as np
import pytest

from helpers import bench_module
from pipeline.synthetic.render import RenderOptions, render_site
from pipeline.io.site import read_measurements, read_site

# rendering six photographs takes minutes: run by `make test-full`, not by `make test`
pytestmark = pytest.mark.slow

_bench = bench_module("measure_accuracy")
blunder_stats, lookalike_stats, reading_stats, reduction_stats, true_readings = (
    _bench.blunder_stats, _bench.lookalike_stats, _bench.reading_stats, _bench.reduction_stats, _bench.true_readings)

SCALE = 0.25
PHOTOS = ["A09", "A10", "A11", "A12"]


@pytest.fixture(scope="module")
def measured(sites, tmp_path_factory):
    from pipeline.measuring.options import MeasureOptions
    from pipeline.measuring.measure import measure_site
    root = tmp_path_factory.mktemp("measure")
    d = sites.scans("IP-5", PHOTOS, root / "IP-5", SCALE)
    for f in (d / "scans" / "A10").glob("framelet_*.png"):          # another camera's size
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        (d / "scans" / "A13").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(d / "scans" / "A13" / f.name), cv2.resize(img, None, fx=0.8, fy=0.8))
    (d / "scans" / "A14").mkdir()
    for i in range(1, 27):
        (d / "scans" / "A14" / f"framelet_{i:02d}.png").write_bytes(b"not a png")
    # the hard way: no truth anywhere in the tree while measuring and reducing
    away = root / "away"
    away.mkdir()
    moved = [d / "truth.json"] + sorted((d / "scans").glob("*/scan_truth.json"))
    for k, p in enumerate(moved):
        shutil.move(p, away / f"{k}.json")
    try:
        from contour.measure_plots import write_pictures          # drawn by the charts, as the command does
        out, problems, summary = measure_site(d, root / "out", SCALE, MeasureOptions(progress=False, chips=6,
                                                                                     pictures=write_pictures))
        from pipeline.jones.procedure import ReduceOptions, reduce_site
        red = reduce_site(out, ReduceOptions(charts=False, progress=False))
    finally:
        for k, p in enumerate(moved):
            shutil.move(away / f"{k}.json", p)
    return d, out, problems, summary, red


def _rows(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_writes_a_site_directory_for_reduce(measured):
    d, out, problems, summary, red = measured
    for f in ("measurements.csv", "matching.csv", "site.toml", "states.csv", "camera.toml", "chips.png",
              "film_covariance.npz", "problems.csv"):
        assert (out / f).is_file(), f
    assert not (out / "truth.json").exists()
    site = read_site(out)
    meas, _ = read_measurements(out / "measurements.csv", site.camera, [p for ps in site.sequences.values() for p in ps])
    assert set(meas.photo_id) <= set(PHOTOS)
    # every feature on three or more photographs, one reading per photograph
    fids, counts = np.unique(meas.feature_id, return_counts=True)
    assert counts.min() >= 3 and len(fids) >= 30
    assert len(set(zip(meas.feature_id, meas.photo_id))) == len(meas.feature_id)
    # every rejection with its reason; references are the features' own pixels
    rows = _rows(out / "matching.csv")
    assert all(r["reason"] for r in rows if r["status"] == "rejected")
    assert {r["status"] for r in rows} <= {"accepted", "rejected", "reference"}
    assert red.summary["converged"]


def test_pictures_for_a_person(measured):
    """Each measured photograph's composite with its readings marked, and the closure residuals."""
    d, out, problems, summary, red = measured
    for p in PHOTOS:
        img = cv2.imread(str(out / "composites" / f"{p}.jpg"))
        assert img is not None and img.shape[0] > 500
        # the marks are drawn in colour on the gray composite: some pixels far from gray
        assert np.mean(np.ptp(img.astype(int), axis=2) > 100) > 1e-4
    assert not (out / "composites" / "A13.jpg").exists()          # refused photographs: no composite
    assert cv2.imread(str(out / "matching_residuals.png")) is not None


def test_bad_photographs_are_reported_and_the_rest_measured(measured):
    d, out, problems, summary, red = measured
    by = {}
    for p in problems:
        by.setdefault(p["photo"], []).append(p["problem"])
    assert sum("no scans" in m for ms in by.values() for m in ms) == 20 - len(PHOTOS) - 2
    assert any("film reduction failed" in m and "3370" in m for m in by["A13"])   # another size: refused, named
    assert any("not measured" in m or "failed" in m for m in by["A14"])
    assert summary["n_photos_measured"] == len(PHOTOS)
    assert not {"A13", "A14"} & {r["photo_id"] for r in _rows(out / "measurements.csv")}


def test_readings_against_the_truth(measured):
    """The truth of an automatically chosen feature: its reference pixel's ray (true transform,
    state, attitude) on the true terrain, projected into the other photographs."""
    d, out, problems, summary, red = measured
    rows, X, truth = true_readings(d, out)
    s = reading_stats(rows, 80.0)["matched"]
    assert s["n"] >= 60
    assert s["within_3sigma_2d"] >= 0.95, s
    assert s["pointing_rms_m"] < 6.0, s       # 2.5 × the error model's median σ (2.4 m on the ground); 2.0 m measured on the whole site


def test_reduction_from_the_measured_site(measured):
    d, out, problems, summary, red = measured
    rows, X, truth = true_readings(d, out)
    _, r = reduction_stats(out, X, truth)
    for k, a in r["angles"].items():
        assert abs(a["error_rad"]) < max(2e-4, 3 * a["sigma_rad"]) and abs(a["z"]) < 3.5, (k, a)
    assert abs(r["mean_radius_error_m"]) < max(25.0, 3 * r["sigma_site_mean_m"]), r


def test_the_truth_comparison_of_a_run_from_scans(measured):
    """What ``run --from-scans`` shows (:func:`pipeline.synthetic.truth_check.compare_site`): the truth
    of the features measured on the scans, the mean radius within 4 σ_site of it, the readings' own
    truth within 3σ at the rate the RESULTS table measured (≥ 95 %), every attitude |z| < 4; the
    benchmark's reduction_stats gives the same numbers (one comparison, two callers)."""
    from pipeline.synthetic.truth_check import compare_site
    d, out, problems, summary, red = measured
    t = compare_site(red, d, out)
    assert t["features"]["n"] == len(red.feature_ids) and "measured features" in t["surface"]
    assert abs(t["mean_radius"]["error_over_sigma"]) < 4, t["mean_radius"]
    assert t["readings"]["matched"]["within_3sigma_2d"] >= 0.95, t["readings"]
    assert all(abs(a["z"]) < 4 for a in t["attitude"].values()), t["attitude"]
    rows, X, truth = true_readings(d, out)
    _, r = reduction_stats(out, X, truth)
    assert r["mean_radius_error_m"] == pytest.approx(t["mean_radius"]["error_m"], abs=1e-6)


def test_blunders_are_rejected(measured):
    """5 % of the readings displaced by 5–50σ: screened by forward intersection."""
    d, out, problems, summary, red = measured
    rows, X, truth = true_readings(d, out)
    runs = [blunder_stats(d, out, red, X, truth, seed=s) for s in (5, 6, 7, 8)]      # pooled: ≈ 40 blunders
    n = sum(b["n_planted"] for b in runs)
    caught = sum(b["rejected_planted"] * b["n_planted"] for b in runs) / n
    clean = np.mean([b["clean_rejected"] for b in runs])
    assert n >= 20
    # measured on the whole IP-5 site: 99 % caught (5σ displacements on features seen on three
    # photographs are the ones that slip), none of the clean readings rejected
    assert caught >= 0.9, runs
    assert clean < 0.05, runs
    for b in runs:                      # and what is left reduces as the clean site does
        assert abs(b["reduction"]["mean_radius_error_m"]) < max(25.0, 3 * b["reduction"]["sigma_site_mean_m"])


def test_lookalike_craters_are_rejected(measured):
    """Features carried to the wrong crater of a look-alike pair on every photograph of one side
    of the reference: a consistent wrong transfer, caught by the closure with the reference."""
    d, out, problems, summary, red = measured
    rows, X, truth = true_readings(d, out)
    runs = [lookalike_stats(d, out, red, X, truth, seed=s, fraction=0.1) for s in (6, 7)]
    n = sum(b["n_planted"] for b in runs)
    assert n >= 10
    assert sum(b["rejected_planted"] * b["n_planted"] for b in runs) / n >= 0.95, runs
    for b in runs:
        assert abs(b["reduction"]["mean_radius_error_m"]) < max(25.0, 3 * b["reduction"]["sigma_site_mean_m"])


def test_command_refuses_another_camera(measured, tmp_path):
    from pipeline.cli import main
    d = measured[0]
    with pytest.raises(SystemExit) as e:
        main(["-q", "measure", str(d), "--out", str(tmp_path / "m"), "--camera", "lo-high-610mm"])
    assert e.value.code == 2
    assert not (tmp_path / "m").exists()


def test_scans_of_another_focal_length_are_no_empty_success(measured, tmp_path, capsys):
    """The site's camera.toml says 610 mm, its scans are the 80 mm camera's: no feature can be found
    where the camera predicts it; "0 features, 0 readings" was published with exit 0 (issue 28), now
    exit 2 naming the site's scans and the likely cause, nothing written."""
    import re
    from pipeline.cli import main
    d = tmp_path / "IP-5"
    shutil.copytree(measured[0], d)
    cam = d / "camera.toml"
    cam.write_text(re.sub(r"(?m)^focal_mm = .*$", "focal_mm = 610.0", cam.read_text()))
    with pytest.raises(SystemExit) as e:
        main(["-q", "measure", str(d), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and not (tmp_path / "m").exists(), err
    assert err.startswith(f"lunarshape: error: {d}") and "lunarshape-measure-" not in err, err


def test_report_of_a_measured_site_in_a_browser(measured, tmp_path):
    """The site report after measuring: its measuring section names the composites, the residual
    plot and the chips; headless Chromium loads it with no console error and every image decodes."""
    from browser import open_page
    from pipeline.jones.procedure import ReduceOptions
    from pipeline.commands.site_outputs import write_outputs
    d, out, problems, summary, red = measured
    write_outputs(red, tmp_path / "report", ReduceOptions(progress=False))
    html = (tmp_path / "report" / "report.html").read_text()
    assert "Measuring on the scans" in html and "matching_residuals.png" in html
    assert all(f"composites/{p}.jpg" in html for p in PHOTOS)
    # the film reduction's table gives each photograph's usable framelets
    import re
    for p in PHOTOS:
        m = re.search(rf"<tr><td>{p}</td><td>[^<]*</td><td>[^<]*</td><td>[^<]*</td><td>(\d+)</td>", html)
        assert m and 20 <= int(m.group(1)) <= 26, p
    n, bad, console = open_page(tmp_path / "report" / "report.html")
    assert n >= 5 + 2 + len(PHOTOS) and bad == [] and console == [], (n, bad, console)


def test_a_scan_handed_over_by_the_film_reduction_equals_one_read(tmp_path):
    """The measuring's cache takes the film reduction's decoded scans (``_Scans.prime``): the level
    image it keeps is the very one it would make reading the file itself, at levels 0, 1 and 2,
    and it is float16 within its rounding of the float32 level image."""
    from types import SimpleNamespace
    from framelets.detect import load_scan
    from pipeline.measuring.measure import _Scans
    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (61, 203)).astype(np.float32), (0, 0), 2.0)
    path = tmp_path / "framelet_03.png"
    cv2.imwrite(str(path), np.clip(img * 3 - 250, 0, 255).astype(np.uint8))
    film = SimpleNamespace(framelet_shape_px=lambda s: (61, 203))
    img01 = load_scan(path, film, 1.0)
    red = {"A01": SimpleNamespace(photo_dir=tmp_path, framelet=lambda i: SimpleNamespace(file=path.name, index=i))}
    for level, blur in ((0, 1.2), (1, 1.5), (2, 0.0)):
        primed = _Scans(tmp_path, red, blur, level, file_shape=(61, 203))
        primed.prime("A01", path, img01)
        assert len(primed.cache) == 1
        read = _Scans(tmp_path, red, blur, level, file_shape=(61, 203))
        a, b = primed.image("A01", 2), read.image("A01", 2)
        assert len(primed.cache) == 1 and a.dtype == np.float16
        np.testing.assert_array_equal(a, b)
        lv = img01
        for _ in range(level):
            lv = cv2.pyrDown(lv)
        extra = np.sqrt(max(blur ** 2 - sum(4.0 ** -k for k in range(1, level + 1)), 0.0))
        lv = cv2.GaussianBlur(lv, (0, 0), extra) if extra > 0 else lv
        assert a.shape == primed.shape((61, 203)) == lv.shape
        np.testing.assert_allclose(a.astype(np.float32), lv, rtol=0, atol=2 ** -11)


def test_the_cross_sequence_pass_carries_each_feature_to_the_other_sequences_only():
    """After a first attitude that held roll at 0 on side-lapping sequences, every feature is
    carried — with the first transfer's wide search — to the photographs of the other sequences
    it is not read on (or was rejected on), never again to its own; it counts the features that
    gained an accepted reading there, and the offsets learnt per photograph start afresh."""
    from types import SimpleNamespace
    from pipeline.measuring.measure import Feature, Reading, _cross_sequence_pass, _search_px
    from pipeline.measuring.options import MeasureOptions

    def reading(status):
        return Reading(0, np.zeros(2), np.zeros(2), np.eye(2), 0.0, status)

    calls = []

    class FakeMeasurer:
        site = SimpleNamespace(sequence_of={"A1": "A", "A2": "A", "B1": "B", "B2": "B"})
        shifts = {"B1": [np.ones(2)]}
        s, lv = 0.25, 1

        def refine(self, f):
            calls.append(("refine", f.fid))

        def carry(self, f, pids, search_first, search_later, pass_no):
            calls.append(("carry", f.fid, tuple(sorted(pids)), search_first, search_later, pass_no))
            for p in pids:
                f.readings[p] = reading("accepted" if p == "B2" else "rejected")

    me = FakeMeasurer()
    opt = MeasureOptions()
    f1 = Feature("F1", "A1", 0, np.zeros(2), np.zeros(3), {"A1": reading("reference"), "A2": reading("accepted"),
                                                            "B1": reading("rejected")})
    f2 = Feature("F2", "B1", 0, np.zeros(2), np.zeros(3), {"B1": reading("reference"), "B2": reading("accepted"),
                                                            "A1": reading("accepted"), "A2": reading("accepted")})
    f3 = Feature("F3", "A2", 0, np.zeros(2), np.zeros(3), {"A2": reading("reference"), "A1": reading("rejected")})
    gained = _cross_sequence_pass(me, [f1, f2, f3], {"A1": 0, "A2": 0, "B1": 0, "B2": 0}, opt)
    wide = _search_px(me, opt)[0]
    carried = [c for c in calls if c[0] == "carry"]
    # F1: B1 (rejected) and B2 (missing) retried; F2: read on all of A already; F3: B1, B2, not A1
    assert carried == [("carry", "F1", ("B1", "B2"), wide, wide, 1), ("carry", "F3", ("B1", "B2"), wide, wide, 1)]
    assert ("refine", "F1") in calls and ("refine", "F2") not in calls
    assert gained == 2 and me.shifts == {}
    assert f3.readings["A1"].status == "rejected"        # its own sequence is left as it was
