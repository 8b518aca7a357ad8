"""Film failures are loud and carried: every fault of a hostile photograph directory is named in
problems.csv / transforms.json, an undetermined framelet is flagged unusable with an honest σ, and
no reading is taken from a framelet that was not reduced.

One photograph (A10 of IP-5, at the ¼ fixture scale of tests/test_film.py) is rendered once, with
one framelet of another photograph; a copy of its directory is then given every fault at once
(:func:`faulty`) and reduced once. Measured on it (largest error at the corners and centre):
the undetermined framelets are unusable — rotated 180° and flipped along b σ 2064 µm (the t_b
prior) against a true 3430–3490 µm, drowned in noise σ 2064 against 237 µm, blurred σ 66 against
98 µm (its two sawteeth disagree by 20 µm: which is right, three overlap ties cannot say; kept
on the wrong one it had claimed 2.3 µm against 18 µm) — where before they claimed 0.01 µm; the
usable ones σ 0.4–0.9 µm against true errors of 0.5–2.1 µm (≤ 4 σ).
"""
import csv
import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from framelets.film import FilmFormat
from framelets.output import write_photo_reduction
from framelets.photo import MAX_CORNER_SIGMA_UM, UnusableFramelet, reduce_photo
from framelets.render import RenderOptions
from pipeline.synthetic.render import render_photo
from pipeline.io.cameras import load_camera
from pipeline.errors import InputError
from pipeline.geometry.frames import moon_stabilized_matrix
from pipeline.io.samples import SAMPLES
from pipeline.io.site import read_site
from pipeline.synthetic.terrain import CraterField

SCALE = 0.25
FOREIGN = 10          # framelet_10.png is replaced by framelet 10 of photograph A12


@pytest.fixture(scope="module")
def film():
    return FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))


class _OneFramelet(FilmFormat):
    """The film format, rendering only framelet FOREIGN (the foreign file costs one framelet)."""

    def framelets(self):
        return [super().framelets()[FOREIGN - 1]]


@pytest.fixture(scope="module")
def site(sites, tmp_path_factory, film):
    """IP-5 with A10 rendered, and framelet 10 of A12 (another edge-data place, other ground)."""
    d = sites.scans("IP-5", ["A10"], tmp_path_factory.mktemp("faults") / "IP-5", SCALE)
    s = read_site(d)
    truth = json.loads((d / "truth.json").read_text())
    one = _OneFramelet(**{f.name: getattr(film, f.name) for f in dataclasses.fields(film)})
    xyz = np.array([[v["x_km"], v["y_km"], v["z_km"]] for v in truth["features"].values()])
    # a coarse ground is enough: only its scene and its edge data need be another photograph's
    render_photo(s, truth, one, moon_stabilized_matrix(s.datum_position_km, s.datum_velocity_km_s),
                 CraterField.generate(**truth["craters"]), "A12", list(truth["features"]), xyz,
                 RenderOptions(scale=SCALE, progress=False, ground_step_m=60.0), scans="foreign")
    return d


# file → (the framelet whose content it holds, what was done to its pixels)
CONTENT = {"framelet_02.png": (2, "rot180"), "framelet_05.png": (5, "flip_b"), "framelet_12.png": (12, "flip_a"),
           "framelet_14.png": (15, ""), "framelet_15.png": (14, "")}
UNDETERMINED = {"framelet_02.png": "rotated 180°", "framelet_05.png": "flipped along b",
                "framelet_08.png": "noise", "framelet_23.png": "blurred"}


@pytest.fixture(scope="module")
def faulty(site, film, tmp_path_factory):
    """A site directory whose A10 has every fault at once, reduced once and written out."""
    d = tmp_path_factory.mktemp("faulty") / "IP-5"
    d.mkdir()
    for f in ("site.toml", "states.csv", "camera.toml", "truth.json"):
        shutil.copyfile(site / f, d / f)
    p = d / "scans" / "A10"
    shutil.copytree(site / "scans" / "A10", p)
    rd = lambda n: cv2.imread(str(p / f"framelet_{n:02d}.png"), cv2.IMREAD_GRAYSCALE)
    wr = lambda n, img: cv2.imwrite(str(p / f"framelet_{n:02d}.png"), img)
    wr(2, rd(2)[::-1, ::-1])                                    # rotated 180°
    wr(5, rd(5)[::-1])                                          # flipped along b
    rng = np.random.default_rng(5)
    wr(8, np.clip(rd(8) + rng.normal(0, 90, rd(8).shape), 0, 255).astype(np.uint8))     # drowned in noise
    shutil.copyfile(site / "foreign" / "A12" / f"framelet_{FOREIGN}.png", p / f"framelet_{FOREIGN}.png")
    wr(12, rd(12)[:, ::-1])                                     # swept the other way (handled before)
    (p / "framelet_14.png").rename(p / "x.png")                 # 14 and 15 swapped
    (p / "framelet_15.png").rename(p / "framelet_14.png")
    (p / "x.png").rename(p / "framelet_15.png")
    T = np.array(json.loads((p / "scan_truth.json").read_text())["framelets"][17]["pixel_to_photo"])
    img = rd(18)                                                # the wedges and numbers wiped out (dark as the gap)
    a0, a1 = film.out_abs_a([0.2, 0.9])
    u0, u1 = sorted([(a0 - T[0, 2]) / T[0, 0], (a1 - T[0, 2]) / T[0, 0]])
    img[:, int(u0):int(np.ceil(u1))] = 8
    wr(18, img)
    wr(23, cv2.GaussianBlur(rd(23), (0, 0), 6))                 # blurred
    shutil.copyfile(p / "framelet_21.png", p / "framelet_6.png")     # a second "framelet 6"
    shutil.copyfile(p / "framelet_26.png", p / "framelet_27.png")    # beyond the 26 of the format
    (p / "framelet_26.png").unlink()
    (p / "framelet_26.png").mkdir()                             # unreadable: a directory
    red = reduce_photo(p, film, SCALE, progress=False)
    out = write_photo_reduction(red, film, d / "film")
    truth = json.loads((p / "scan_truth.json").read_text())
    return red, out, truth, d


def _problems(out):
    rows = list(csv.DictReader((out / "problems.csv").open()))
    by = {}
    for r in rows:
        by.setdefault(r["file"], []).append(r["problem"])
    return by


def _true_photo(truth, file, P):
    """True photo (a, b) mm of file pixels P (n, 2) of a file of the faulty directory."""
    n, op = CONTENT.get(file, (int(file[9:11]), ""))
    t = truth["framelets"][n - 1]
    rows, cols = truth["shape_px"]
    Q = np.array(P, float)
    if op in ("rot180", "flip_a"):
        Q[:, 0] = cols - 1 - Q[:, 0]
    if op in ("rot180", "flip_b"):
        Q[:, 1] = rows - 1 - Q[:, 1]
    T = np.array(t["pixel_to_photo"])
    return Q @ T[:, :2].T + T[:, 2]


def test_every_fault_is_named_in_problems(faulty):
    red, out, truth, _ = faulty
    pr = _problems(out)

    def named(file, words):
        assert any(words in p for p in pr.get(file, [])), (file, words, pr.get(file))

    named("framelet_27.png", "outside 1–26")
    named("framelet_6.png", "duplicate name")
    named("framelet_6.png", "not used")
    named("framelet_06.png", "duplicate name")
    named("framelet_06.png", "used as framelet 6")
    named(f"framelet_{FOREIGN}.png", "foreign")
    named(f"framelet_{FOREIGN}", "missing")
    named("framelet_14.png", "place it at framelet 15")
    named("framelet_15.png", "place it at framelet 14")
    named("framelet_18.png", "no gray scales found")
    named("framelet_26.png", "cannot read")
    named("framelet_26", "missing")
    named("framelet_12.png", "swept toward")                   # direction: still recognised
    for f in UNDETERMINED:
        named(f, "unusable")
    # what is not reduced is listed in transforms.json too
    doc = json.loads((out / "transforms.json").read_text())
    refused = {r["file"] for r in doc["refused"]}
    assert {"framelet_27.png", "framelet_6.png", f"framelet_{FOREIGN}.png", "framelet_26.png"} <= refused


def test_transforms_json_one_entry_per_place_each_usable_or_not(faulty, film):
    red, out, truth, _ = faulty
    doc = json.loads((out / "transforms.json").read_text())
    idx = [e["index"] for e in doc["framelets"]]
    assert len(idx) == len(set(idx))                                   # never two entries with one index
    by_file = {e["file"]: e for e in doc["framelets"]}
    assert by_file["framelet_15.png"]["index"] == 13 and by_file["framelet_14.png"]["index"] == 14   # swap resolved
    assert by_file["framelet_06.png"]["index"] == 5 and "framelet_6.png" not in by_file
    for e in doc["framelets"]:
        assert {"file", "index", "pixel_to_photo", "usable"} <= set(e)
        assert isinstance(e["usable"], bool) and (e["usable"] or e["reason"])
    for f in UNDETERMINED:
        assert by_file[f]["usable"] is False, by_file[f]
    # every place of the format is either an entry or reported missing
    pr = _problems(out)
    for i in range(film.n_framelets):
        assert i in idx or any("missing" in p for p in pr.get(f"framelet_{i + 1:02d}", [])), i + 1


def test_sigma_is_honest_and_usable_framelets_are_accurate(faulty):
    """At each framelet's image corners and centre, against the truth of its file's content: a
    usable framelet is within 4 σ of its corner σ (measured ≤ 3 σ) and under the bound; every
    framelet whose true error is beyond the bound is unusable; an undetermined one's σ is not
    0.01 µm but of its true error's order (measured 0.5–12 × it)."""
    red, out, truth, _ = faulty
    seen = []
    for f in red.framelets:
        rows, cols = f.shape
        P = np.array([[0, 0], [cols - 1, 0], [0, rows - 1], [cols - 1, rows - 1], [cols / 2, rows / 2]], float)
        err_um = np.abs(f.file_to_photo(P) - _true_photo(truth, f.file, P)).max() * 1e3
        seen.append((f.file, f.usable, err_um, f.sigma_corner_um))
        assert err_um <= 4 * f.sigma_corner_um + 0.5, (f.file, f.usable, err_um, f.sigma_corner_um)
        if f.usable:
            assert f.sigma_corner_um <= MAX_CORNER_SIGMA_UM
        if err_um > 2 * MAX_CORNER_SIGMA_UM:
            assert not f.usable, (f.file, err_um)
    sig = {f.file: f.sigma_corner_um for f in red.framelets}
    assert all(sig[f] > 50.0 for f in UNDETERMINED), sig                # µm, not 0.01
    assert sum(u for _, u, _, _ in seen) >= 15, seen


def test_readings_on_unusable_framelets_are_refused(faulty):
    red, out, truth, _ = faulty
    usable = red.usable
    assert 1 not in usable and 4 not in usable and FOREIGN - 1 not in usable    # places 2, 5, 10
    for place in (2, FOREIGN):
        with pytest.raises(UnusableFramelet):
            red.to_photo(place - 1, [100.0], [50.0])
        with pytest.raises(UnusableFramelet):
            red.reading_covariance(place - 1, [100.0], [50.0])
    # a usable framelet reads, and its reading is where the truth says
    i = min(usable - {0})
    f = red.framelet(i)
    ab = red.to_photo(i, [500.0], [60.0])
    assert np.abs(ab - _true_photo(truth, f.file, [[500.0, 60.0]])).max() * 1e3 < 4 * f.sigma_corner_um + 0.5
    assert red.reading_covariance(i, [500.0], [60.0]).shape == (1, 2, 2)


def test_composite_masks_unusable_and_missing_framelets(faulty, film):
    red, out, truth, _ = faulty
    img = cv2.imread(str(out / "composite.png"), cv2.IMREAD_GRAYSCALE)
    C = np.array(json.loads((out / "composite.json").read_text())["composite_px_to_photo_mm"])
    b = C[1, 2] + C[1, 1] * np.arange(img.shape[0])
    def own(i, pad_mm=0.0):
        """Composite rows of framelet i's scan line, shrunk by pad_mm at both ends (< 0: grown)."""
        b_i = film.first_framelet_b_mm + i * film.framelet_pitch_mm
        return (b >= b_i + pad_mm) & (b < b_i + film.scan_length_mm - pad_mm)

    def core(i):
        """Its scan line beyond the overlaps (and a composite pixel of resampling) its neighbours paint."""
        return own(i, 0.04) & ~own(i - 1, -0.04) & ~own(i + 1, -0.04)

    for f in red.framelets:
        if not f.usable:
            assert img[core(f.index)].max() == 0, f.file
        else:
            assert img[own(f.index)].mean() > 5, f.file
    assert img[core(FOREIGN - 1)].max() == 0                            # a missing place


def test_no_reading_from_a_framelet_that_was_not_reduced(faulty, tmp_path):
    """The chain from scans (readings at the true pixels, the film reduction's transforms) takes readings only on usable framelets and reports each lost one."""
    from pipeline.synthetic.truth_readings import readings_from_truth
    red, out, truth, d = faulty
    fs, problems = readings_from_truth(d, tmp_path / "from-scans", SCALE, progress=False, reductions={"A10": red})
    rows = [r for r in csv.DictReader((fs / "measurements.csv").open()) if r["photo_id"] == "A10"]
    read = {r["feature_id"]: r for r in rows}
    usable = red.usable
    on_usable = {ft["feature_id"] for fr in truth["framelets"] if fr["index"] in usable for ft in fr["features"]}
    lost = {ft["feature_id"] for fr in truth["framelets"] if fr["index"] not in usable
            for ft in fr["features"]} - on_usable
    assert lost and set(read) <= on_usable and not lost & set(read)
    refused = {p["feature_id"] for p in problems if "refused" in p["problem"]}
    assert refused == lost
    fr_json = json.loads((fs / "film_reduction.json").read_text())
    assert {p["feature_id"] for p in fr_json["problems"] if "refused" in p["problem"]} == lost
    # the readings taken are as good as their σ says (unmutated usable framelets; the mirrored
    # framelet 12's truth is of the unmirrored file, so the renderer's pixels do not apply)
    clean = {ft["feature_id"]: (ft["a_mm"], ft["b_mm"]) for fr in truth["framelets"]
             if fr["index"] in usable and fr["index"] != 11 for ft in fr["features"]}
    z = [np.hypot(float(r["a_mm"]) - clean[f][0], float(r["b_mm"]) - clean[f][1]) / float(r["sigma_mm"])
         for f, r in read.items() if f in clean and not any(f == ft["feature_id"] for ft in truth["framelets"][11]["features"])]
    assert len(z) > 30 and np.percentile(z, 95) < 3.5


def test_missing_or_unusable_photo_directory_is_an_input_error(film, tmp_path):
    with pytest.raises(InputError) as e:
        reduce_photo(tmp_path / "nowhere", film, SCALE, progress=False)
    assert str(tmp_path / "nowhere") in str(e.value) and "not found" in str(e.value)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="not a directory"):
        reduce_photo(tmp_path / "afile", film, SCALE, progress=False)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "framelet_40.png").write_bytes(b"")
    with pytest.raises(InputError, match="no framelet_NN"):
        reduce_photo(tmp_path / "empty", film, SCALE, progress=False)


def test_film_accuracy_counts_only_the_marks_the_adjustment_used(faulty, film):
    """bench/film_accuracy.py: the marks' errors are of the marks used on usable framelets; the
    rejected ones are counted apart, and unusable framelets give no test points."""
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location("film_accuracy", Path(__file__).parents[1] / "bench" / "film_accuracy.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    red, out, truth, d = faulty
    r = bench.photo_accuracy(d / "scans" / "A10", film, SCALE, red=red)
    usable = {f.file for f in red.framelets if f.usable}
    used_teeth = [m for m in red.marks if m["kind"] == "sawtooth" and m["file"] in usable]
    assert len(r["teeth_px"]) == len(used_teeth)
    assert len(r["rejected_teeth_px"]) + len(r["rejected_refs_px"]) == len(red.rejected_marks)
    assert r["n_unusable"] == len(red.framelets) - len(usable) >= len(UNDETERMINED)
    assert r["n_marks_on_unusable"] == sum(1 for m in red.marks if m["file"] not in usable)
    assert len(r["framelet_rms_um"]) == len(usable)
    # marks.csv: the used ones and the rejected ones, told apart
    rows = list(csv.DictReader((out / "marks.csv").open()))
    assert sum(r_["used"] == "1" for r_ in rows) == len(red.marks)
    assert sum(r_["used"] == "0" for r_ in rows) == len(red.rejected_marks)


def test_scale_is_read_from_the_scans(site, film):
    """The resolution follows from the framelet size; a stated scale that contradicts it is refused."""
    from framelets.detect import scan_scale
    from pipeline.errors import InputError
    files = sorted((site / "scans" / "A10").glob("framelet_*.png"))
    assert scan_scale(files, film) == pytest.approx(SCALE)
    assert scan_scale(files, film, stated=SCALE) == pytest.approx(SCALE)
    with pytest.raises(InputError, match=r"--scale 1 contradicts the scans: .* are scale 0.25"):
        scan_scale(files, film, stated=1.0)
