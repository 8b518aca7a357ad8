"""``lunarshape calibrate MEASUREMENTS_DIR``: a simulated block written as files, calibrated, and the
calibrated camera.toml read back by the pipeline; bad files named with their line, exit 2, nothing written."""
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.synthetic.precision import Design, build_block
from pipeline.io.cameras import load_camera

TRUE = (0.020, -0.015, 50.0, -4e-6, 2e-9, 0.0, 3e-6, -2e-6)


def _write_dir(d, rng, blunders=0):
    design = Design(focal_mm=50.0, format_mm=(55.0, 55.0), balance_radius_mm=30.0, count=100, relief_km=2.0,
                    sigma_image_um=10.0, inner_truth=TRUE)
    b = build_block(design, rng)
    d.mkdir()
    (d / "camera.toml").write_text('name = "test-50mm"\nfocal_mm = 50.3\nprincipal_point_mm = [0.0, 0.0]\n'
                                   'format_mm = [55.0, 55.0]\n\n[distortion]\nmodel = "brown"\n'
                                   'k1 = 0.0\nk2 = 0.0\nk3 = 0.0\np1 = 0.0\np2 = 0.0\n')
    ext = b.exterior.copy()
    ext[:, :3] += rng.normal(0, 2e-3, ext[:, :3].shape)
    ext[:, 3:] += rng.normal(0, 0.3, ext[:, 3:].shape)
    rows = ["photo_id,phi_rad,omega_rad,kappa_rad,x_km,y_km,z_km"]
    rows += [f"{p}," + ",".join(repr(float(v)) for v in e) for p, e in zip(b.photo_ids, ext)]
    (d / "photos.csv").write_text("\n".join(rows) + "\n")
    xy = b.xy_mm + rng.normal(0, 10e-3, b.xy_mm.shape)
    bad = rng.choice(b.n_obs, blunders, replace=False) if blunders else np.array([], int)
    xy[bad] += 0.3
    xy = np.clip(xy, -27.5, 27.5)
    rows = ["feature_id,photo_id,a_mm,b_mm,sigma_mm"]
    rows += [f"{b.point_ids[i]},{b.photo_ids[j]},{float(x)!r},{float(y)!r},0.01" for i, j, (x, y) in zip(b.point, b.photo, xy)]
    (d / "measurements.csv").write_text("\n".join(rows) + "\n")
    return b, bad


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    from pipeline.cli import main
    root = tmp_path_factory.mktemp("cal")
    b, bad = _write_dir(root / "block", np.random.default_rng(21), blunders=4)
    main(["-q", "calibrate", str(root / "block"), "--out", str(root / "out"), "--robust", "huber"])
    return root, b, bad


def test_calibrated_camera_is_read_by_the_pipeline(calibrated):
    root, b, _ = calibrated
    cam = load_camera(root / "out" / "camera.toml")
    doc = json.loads((root / "out" / "calibration.json").read_text())
    est = np.array([cam.principal_point_mm[0], cam.principal_point_mm[1], cam.focal_mm, cam.distortion.k1,
                    cam.distortion.k2, cam.distortion.k3, cam.distortion.p1, cam.distortion.p2])
    cov = np.array(doc["inner_covariance"])
    free = [0, 1, 2, 3, 4, 6, 7]
    dlt = (est - np.array(TRUE))[free]
    assert dlt @ np.linalg.solve(cov[np.ix_(free, free)], dlt) < 26.1        # χ²₇ 99.99 %
    assert abs(doc["sigma0"] - 1) < 0.1
    assert doc["c_balanced_mm"]["sigma"] > 0 and "balancing" in doc["definitions"]
    assert cam.raw["calibration"]["balance_radius_mm"] == doc["balance_radius_mm"]
    for f in ("distortion.csv", "distortion.png", "exterior.csv", "points.csv", "residuals.csv"):
        assert (root / "out" / f).stat().st_size > 0


def test_blunders_rejected_and_reported_with_their_line(calibrated):
    root, b, bad = calibrated
    doc = json.loads((root / "out" / "calibration.json").read_text())
    lines = {r["line"] for r in doc["rejected"]}
    assert {int(i) + 2 for i in bad} <= lines                 # header is line 1
    res = (root / "out" / "residuals.csv").read_text().splitlines()
    assert len(res) == b.n_obs + 1


@pytest.mark.parametrize("target, old, new, what", [
    ("measurements.csv", None, "Q1,P1E1,abc,1.0,0.01", "a_mm"),
    ("measurements.csv", None, "Q1,NOPE,1.0,1.0,0.01", "NOPE"),
    ("photos.csv", None, "P9E9,0.1,0.1", "field"),
    ("camera.toml", "focal_mm = 50.3", "focal_mm = 0.0", "focal_mm"),
])
def test_bad_files_named_exit_2_nothing_written(tmp_path, capsys, target, old, new, what):
    from pipeline.cli import main
    _write_dir(tmp_path / "block", np.random.default_rng(22))
    p = tmp_path / "block" / target
    text = p.read_text()
    text = text.replace(old, new) if old else text + new + "\n"
    p.write_text(text)
    with pytest.raises(SystemExit) as e:
        main(["-q", "calibrate", str(tmp_path / "block"), "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert str(p) in err and what in err
    if old is None:
        assert f":{len(text.splitlines())}:" in err                   # the line of the bad row
    assert not (tmp_path / "out").exists()


def test_unconstrained_datum_exit_2(tmp_path, capsys):
    from pipeline.cli import main
    _write_dir(tmp_path / "block", np.random.default_rng(23))
    with pytest.raises(SystemExit) as e:
        main(["-q", "calibrate", str(tmp_path / "block"), "--out", str(tmp_path / "out"), "--datum", "none"])
    assert e.value.code == 2
    assert "datum is undefined" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_calibrate_with_focal_length_alone_and_rejections_named(calibrated, tmp_path):
    """``--free c``: no decentering carried, so φ₀ is undetermined — said in the plot's title, not a
    traceback (the hostile pass); with ``--robust`` the four 0.3 mm blunders are rejected by their
    w-test, each naming measurements.csv and its line, and residuals.csv carries every reading's
    redundancy number and w."""
    import csv
    from pipeline.cli import main
    root, b, bad = calibrated
    # the block holds four blunders: without --robust it is refused (σ₀ 2.5, the blunders named)
    with pytest.raises(SystemExit) as e:
        main(["-q", "calibrate", str(root / "block"), "--out", str(tmp_path / "c"), "--free", "c"])
    assert e.value.code == 2 and not (tmp_path / "c").exists()
    main(["-q", "calibrate", str(root / "block"), "--out", str(tmp_path / "c"), "--free", "c", "--robust", "huber"])
    assert (tmp_path / "c" / "distortion.png").stat().st_size > 0
    doc = json.loads((root / "out" / "calibration.json").read_text())
    lines = {r["line"] for r in doc["rejected"]}
    assert {int(i) + 2 for i in bad} <= lines                               # header is line 1
    assert all(r["file"] == "measurements.csv" and r["w"] > 3.29 for r in doc["rejected"])
    with open(root / "out" / "residuals.csv") as fh:
        rows = list(csv.DictReader(fh))
    used = [r for r in rows if r["used"] == "1"]
    assert all(0.0 <= float(r["redundancy"]) <= 2.0 for r in used)
    assert sum(float(r["redundancy"]) for r in used) == pytest.approx(doc["redundancy"], rel=1e-3)


# ---------------------------------------------------------------- issue 28: refused, not absorbed
@pytest.fixture(scope="module")
def clean_block(tmp_path_factory):
    """A block without blunders, its points as calibrated (for control points)."""
    from pipeline.cli import main
    root = tmp_path_factory.mktemp("clean")
    _write_dir(root / "block", np.random.default_rng(5))
    main(["-q", "calibrate", str(root / "block"), "--out", str(root / "out")])
    return root


def _copy(clean_block, tmp_path):
    import shutil
    d = tmp_path / "blk"
    shutil.copytree(clean_block / "block", d)
    return d


def _calibrate(d, out, capsys, *extra):
    from pipeline.cli import main
    try:
        main(["-q", "calibrate", str(d), "--out", str(out), *extra])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def _edit_column(path, col, fn):
    import csv
    rows = list(csv.DictReader(path.open()))
    for r in rows:
        r[col] = repr(fn(float(r[col])))
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def test_sigma_a_thousand_times_too_small_is_refused(clean_block, tmp_path, capsys):
    """Every sigma_mm ÷ 1000 (10 nm: inside the accepted range) published σ₀ ≈ 1000 with exit 0; now
    refused as adjust refuses it, the largest normalised residuals named with their lines."""
    d = _copy(clean_block, tmp_path)
    _edit_column(d / "measurements.csv", "sigma_mm", lambda s: s / 1000)
    code, err = _calibrate(d, tmp_path / "o", capsys)
    assert code == 2 and "σ₀ = " in err and "σ far too small" in err and str(d) in err, err
    import re
    s0 = float(re.search(r"σ₀ = ([\d.e+]+)", err).group(1))
    assert 500 < s0 < 2000 and re.search(r"measurements\.csv:\d+ \(", err), err
    assert not (tmp_path / "o").exists()


def test_every_b_negated_is_named_not_a_zero_division(clean_block, tmp_path, capsys):
    """b_mm negated at full precision (a ZeroDivisionError inside the compiled elimination before, as
    ``SystemError``): the readings whose points fall behind their camera are named."""
    d = _copy(clean_block, tmp_path)
    _edit_column(d / "measurements.csv", "b_mm", lambda b: -b)
    code, err = _calibrate(d, tmp_path / "o", capsys)
    assert code == 2 and f"{d}/measurements.csv:" in err and "behind the camera" in err, err
    assert "Traceback" not in err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("off_km, sigma_km, why", [(170.0, 1e-6, "σ₀ = "), (1.0, 0.01, "a blunder")])
def test_a_control_point_off_is_refused_and_rejected_by_snooping(clean_block, tmp_path, capsys, off_km, sigma_km,
                                                                 why):
    """A control point (points.csv) 170 km off trusted to 1 mm published σ₀ 604 and c′ = 1.36 mm
    (truth 50); 1 km off at ±10 m barely moves σ₀. Both refused without --robust, the control point
    among those named; with --robust snooping its a-priori coordinates are rejected by their w-test
    and c′ is the clean block's."""
    import csv
    d = _copy(clean_block, tmp_path)
    pts = list(csv.DictReader((clean_block / "out" / "points.csv").open()))[:6]
    lines = ["feature_id,x_km,y_km,z_km,sigma_km"]
    for k, r in enumerate(pts):
        x = float(r["x_km"]) + (off_km if k == 2 else 0.0)
        lines.append(f"{r['feature_id']},{x!r},{r['y_km']},{r['z_km']},{sigma_km if k == 2 else 0.05!r}")
    (d / "points.csv").write_text("\n".join(lines) + "\n")
    code, err = _calibrate(d, tmp_path / "o", capsys)
    assert code == 2 and why in err and "--robust snooping" in err and not (tmp_path / "o").exists(), err
    if off_km < 10:
        assert f"points.csv (control point {pts[2]['feature_id']})" in err, err
    code, err = _calibrate(d, tmp_path / "s", capsys, "--robust", "snooping")
    doc = json.loads((tmp_path / "s" / "calibration.json").read_text())
    clean = json.loads((clean_block / "out" / "calibration.json").read_text())
    assert code == 0 and [r["point_id"] for r in doc["rejected"] if r["kind"] == "control"] == [pts[2]["feature_id"]]
    c, c0 = doc["c_balanced_mm"], clean["c_balanced_mm"]
    assert abs(c["value"] - c0["value"]) < 3 * c0["sigma"], (c, c0)
