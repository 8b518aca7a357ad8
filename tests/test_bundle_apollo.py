"""``lunarshape adjust --simulate``: a simulated Apollo 15-like strip adjusted with Light's constraints
(orbit, altimeter, stellar camera). Every case's errors against the truth within their stated σ,
σ₀ ≈ 1, and the constraints together determining the orbit's radius better than tracking alone."""
import csv
import json

import pytest

from pipeline import cli
from pipeline.io.samples import SAMPLES

SAMPLE = SAMPLES / "adjust" / "apollo15-strip.toml"


def _run(argv, capsys):
    try:
        cli.main(["-q"] + [str(a) for a in argv])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr()


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """The 40-frame strip through adjust --simulate: OUT holds adjust.json and the strip as files."""
    root = tmp_path_factory.mktemp("adjust")
    cfg = root / "strip.toml"
    cfg.write_text(SAMPLE.read_text().replace("frames = 60", "frames = 40"))
    cli.main(["-q", "adjust", "--simulate", str(cfg), "--out", str(root / "out")])
    return root / "out"


@pytest.fixture(scope="module")
def study(simulated):
    return json.loads((simulated / "adjust.json").read_text())


def test_every_case_is_honest(study):
    cases = [k for k, v in study.items() if isinstance(v, dict)]
    assert cases == ["photographs", "orbit", "orbit+altimeter", "orbit+stellar", "orbit+altimeter+stellar"]
    for c in cases:
        r = study[c]
        assert r["converged"]
        # σ₀ from ~2·6000 readings: ±0.01 (1σ)
        assert r["sigma0"] == pytest.approx(1.0, abs=0.05), c
        if c == "photographs":
            continue             # the stations weighted as independent: its σ are not claimed honest
        assert abs(r["orbit_radial_error_m"]) < 3.5 * r["orbit_radial_sigma_m"], c
        assert abs(r["orbit_in_track_error_m"]) < 3.5 * r["orbit_in_track_sigma_m"], c
        assert abs(r["point_radius_error_mean_m"]) < 3.5 * r["point_radius_sigma_m_median"], c
    cal = study["orbit+altimeter+stellar"]
    assert all(abs(e) < 3.5 * s for e, s in zip(cal["calibration_error_arcsec"], cal["calibration_sigma_arcsec"]))


def test_constraints_determine_the_orbit(study):
    # measured on the 60-frame sample: radial σ 89.7 m with tracking alone, 34.4 m with all
    assert study["orbit+altimeter+stellar"]["orbit_radial_sigma_m"] < 0.8 * study["orbit"]["orbit_radial_sigma_m"]


@pytest.mark.parametrize("edit, key", [
    (("frames = 60", "frames = 2"), "orbit.frames"),
    (("sigma_m = 2.0", "sigma_m = -2.0"), "altimeter.sigma_m"),
    (("calibration_deg = [2.0, 88.0, -1.0]", "calibration_deg = [89.0, 0.0, 0.0]"), "stellar.calibration_deg"),
    (("[stellar]", "[stellar_camera]"), "stellar"),
    # a misspelt optional key would fall back to its default unsaid (the hostile pass)
    (("frames = 60", "frames = 60\nframez = 3"), "orbit.framez"),
    (("seed = 1", "sead = 1"), "simulation.sead"),
])
def test_bad_config_is_named_and_nothing_written(tmp_path, capsys, edit, key):
    text = SAMPLE.read_text()
    assert edit[0] in text
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text.replace(edit[0], edit[1]))
    code, out = _run(["adjust", "--simulate", cfg, "--out", tmp_path / "o"], capsys)
    assert code == 2 and str(cfg) in out.err and key in out.err and "Traceback" not in out.err
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def strip_block(simulated, study):
    """The 40-frame strip as BLOCK_DIR files (written by adjust --simulate) and its study."""
    return simulated / "block", study


def test_the_strip_from_files_is_the_strip(strip_block, tmp_path, capsys):
    """Read back from files (orbit.toml, ranges.csv, stellar.csv, the pass columns of photos.csv), the
    strip adjusts to what the simulation's own block gave with every constraint."""
    block, study = strip_block
    code, _ = _run(["adjust", block, "--out", tmp_path / "o"], capsys)
    assert code == 0
    doc = json.loads((tmp_path / "o" / "adjust.json").read_text())
    want = study["orbit+altimeter+stellar"]
    assert doc["sigma0"] == pytest.approx(want["sigma0"], rel=1e-6)
    import numpy as np
    from pipeline.bundle.orbitbound import orbit_axes
    p = json.loads((tmp_path / "o" / "passes.json").read_text())["passes"][0]
    est = np.array([p["x"], p["y"], p["z"]])
    # the orbit's radial error at the epoch, as the study states it: the same estimate within a mm
    from pipeline.synthetic.config import read_strip
    from pipeline.synthetic.apollo import simulated
    d = read_strip(block.parent.parent / "strip.toml")
    state = simulated(d)[4]["state"]
    R = orbit_axes(state[:3], state[3:])
    assert (est - state[:3]) @ R[2] * 1e3 == pytest.approx(want["orbit_radial_error_m"], abs=1e-3)
    for f in ("exterior.csv", "points.csv", "termini.csv", "residuals.csv"):
        assert (tmp_path / "o" / f).is_file()


def _edit(block, tmp_path, name, fn):
    import shutil
    d = tmp_path / "blk"
    shutil.copytree(block, d)
    lines = (d / name).read_text().splitlines()
    fn(lines)
    (d / name).write_text("\n".join(lines) + "\n")
    return d


def _swap_times(lines):
    a, b = lines[3].split(","), lines[4].split(",")
    a[-1], b[-1] = b[-1], a[-1]
    lines[3], lines[4] = ",".join(a), ",".join(b)


def _skew_stellar(lines):
    c = lines[2].split(",")
    c[1] = repr(float(c[1]) * 1.01)
    lines[2] = ",".join(c)


def _far_range(lines):
    c = lines[5].split(",")
    c[2] = "300.0"
    lines[5] = ",".join(c)


def _unknown_pass(lines):
    c = lines[6].split(",")
    c[-2] = "other"
    lines[6] = ",".join(c)


@pytest.mark.parametrize("name, fn, line, words", [
    ("photos.csv", _swap_times, 5, "not after the previous exposure"),
    ("stellar.csv", _skew_stellar, 3, "not a rotation matrix"),
    ("ranges.csv", _far_range, 6, "misses the terrain"),
    ("photos.csv", _unknown_pass, 7, "not in orbit.toml"),
])
def test_bad_block_files_are_named_and_nothing_written(strip_block, tmp_path, capsys, name, fn, line, words):
    d = _edit(strip_block[0], tmp_path, name, fn)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2, out.err
    assert f"{d / name}:{line}:" in out.err and words in out.err, out.err
    assert "Traceback" not in out.err
    assert not (tmp_path / "o").exists()


def test_the_altimeter_bias_from_files(strip_block, tmp_path, capsys):
    """orbit.toml's altimeter_bias_sigma_m asks for one bias per pass: adjusted and reported (the
    simulated strip has none: it comes back within 3.5σ of 0)."""
    import shutil
    d = tmp_path / "blk"
    shutil.copytree(strip_block[0], d)
    text = (d / "orbit.toml").read_text()
    (d / "orbit.toml").write_text(text.replace('name = "strip"', 'name = "strip"\naltimeter_bias_sigma_m = 0.0'))
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 0, out.err
    doc = json.loads((tmp_path / "o" / "adjust.json").read_text())
    (b,) = doc["altimeter_biases"]
    assert b["name"] == "strip" and 0 < b["sigma_m"] < 20 and abs(b["bias_m"]) < 3.5 * b["sigma_m"]


@pytest.mark.slow
def test_strip_montecarlo_scatter_is_the_stated_sigma():
    """100 draws of a 24-frame strip's errors (one geometry), adjusted with every constraint: the
    scatter of the stations' and sampled ground points' errors, per component, within 15 % of the
    σ the adjustment states (a ratio's own sampling error is about 7 % at 100 trials)."""
    from dataclasses import replace
    from pipeline.synthetic.apollo import montecarlo
    from pipeline.synthetic.config import read_strip
    d = replace(read_strip(SAMPLE), frames=24, points_per_frame=20)
    r = montecarlo(d, 100, "orbit+altimeter+stellar")
    for c in ("station_in_track", "station_cross_track", "station_radial", "point_east", "point_north", "point_up"):
        assert 0.85 < r[c]["pooled_ratio"] < 1.15, (c, r[c])
    assert r["sigma0_mean"] == pytest.approx(1.0, abs=0.02)


def _orbit_edit(key, new):
    """Replace the whole ``key = …`` of orbit.toml (a multi-line array too) by ``new``."""
    import re

    def fn(lines):
        text = re.sub(rf"^{key} = (\[[^\]]*\]|[^\n]*)", new, "\n".join(lines), count=1, flags=re.M)
        lines[:] = text.split("\n")
    return fn


def _times_in_ms(lines):
    for k in range(1, len(lines)):
        c = lines[k].split(",")
        c[-1] = repr(float(c[-1]) * 1000)
        lines[k] = ",".join(c)


def _repeat_range(lines):
    lines.insert(3, lines[1])


def _wrong_terminus(lines):
    c = lines[3].split(",")
    c[1] = "T010"
    lines[3] = ",".join(c)


@pytest.mark.parametrize("name, fn, where, words", [
    ("orbit.toml", _orbit_edit("sigma_velocity_km_s", "sigma_velocity_km_s = 0.0001\nalitmeter_bias_sigma_m = 0.0"),
     "orbit.toml:", "is not a key of a pass"),
    ("orbit.toml", _orbit_edit("station_sigma_m", "station_sigma_m = [1e-30, 0.1, 0.1]"), "orbit.toml:", "within 0.01"),
    ("photos.csv", _times_in_ms, "photos.csv:", "more than its orbital period"),
    ("ranges.csv", _repeat_range, "ranges.csv:4:", "appears again (first on line 2)"),
    ("ranges.csv", _wrong_terminus, "", "largest normalised residuals"),
])
def test_more_bad_block_files(strip_block, tmp_path, capsys, name, fn, where, words):
    """The hostile pass's cases: an unknown key, a station σ that would make the system singular, times
    in ms (a pass of many revolutions: the propagation would run for minutes), a repeated distance,
    and a distance to the wrong terminus (refused — σ₀ in the hundreds, or no convergence — with its
    largest normalised residuals named by file and line)."""
    d = _edit(strip_block[0], tmp_path, name, fn)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2, out.err
    assert (f"{d}/{where}" if where else f"{d}:") in out.err, out.err
    assert words in out.err and "Traceback" not in out.err, out.err
    assert not (tmp_path / "o").exists()
    if name == "ranges.csv" and fn is _wrong_terminus:
        assert "ranges.csv:4 (F003)" in out.err


def test_block_velocity_and_a_later_pass_are_checked(strip_block, tmp_path, capsys):
    """A velocity in m/s is refused naming its key; an error in a second [[pass]] names that pass's
    own line, not the first pass's."""
    import shutil
    d = tmp_path / "blk"
    shutil.copytree(strip_block[0], d)
    text = (d / "orbit.toml").read_text()
    head, tail = text.split("[stellar]")
    second = head[head.index("[[pass]]"):].replace('name = "strip"', 'name = "later"').replace(
        "sigma_position_km = 0.1", "sigma_position_km = -1.0")
    (d / "orbit.toml").write_text(head + second + "[stellar]" + tail)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    line = next(i for i, ln in enumerate((d / "orbit.toml").read_text().splitlines(), 1) if "-1.0" in ln)
    assert code == 2 and f"orbit.toml:{line}: key 'pass[1].sigma_position_km'" in out.err, out.err
    # a velocity in m/s: the speed named
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("velocity_km_s"))
    for k in range(i + 1, i + 4):
        lines[k] = f"    {float(lines[k].strip().rstrip(',')) * 1000},"
    (d / "orbit.toml").write_text("\n".join(lines) + "\n")
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "velocity_km_s' is a speed of" in out.err and "km/s" in out.err, out.err


def test_block_control_point_and_termini_with_bias(strip_block, tmp_path, capsys):
    """A control point (points.csv, σ > 0) adjusts (it crashed: a NaN start of a point not intersected
    entered its prior); with an altimeter bias the termini's residuals are the adjusted ones (≈ 0)."""
    import csv
    import shutil
    d = tmp_path / "blk"
    shutil.copytree(strip_block[0], d)
    # the first point controlled where a first adjustment puts it, ±100 m
    assert _run(["adjust", d, "--out", tmp_path / "first"], capsys)[0] == 0
    with open(tmp_path / "first" / "points.csv", newline="") as fh:
        q1 = next(csv.DictReader(fh))
    (d / "points.csv").write_text(f"feature_id,x_km,y_km,z_km,sigma_km\n{q1['feature_id']},{q1['x_km']},{q1['y_km']},"
                                  f"{q1['z_km']},0.1\n")
    rows = (d / "ranges.csv").read_text().splitlines()
    rows = [rows[0]] + [",".join(c[:2] + [repr(float(c[2]) + 0.03)] + c[3:]) for c in (r.split(",") for r in rows[1:])]
    (d / "ranges.csv").write_text("\n".join(rows) + "\n")
    text = (d / "orbit.toml").read_text()
    (d / "orbit.toml").write_text(text.replace('name = "strip"', 'name = "strip"\naltimeter_bias_sigma_m = 0.0'))
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 0, out.err
    with open(tmp_path / "o" / "termini.csv", newline="") as fh:
        res = [float(r["residual_m"]) for r in csv.DictReader(fh)]
    doc = json.loads((tmp_path / "o" / "adjust.json").read_text())
    (b,) = doc["altimeter_biases"]
    assert abs(b["bias_m"] - 30.0) < 3.5 * b["sigma_m"]
    assert max(abs(x) for x in res) < 10.0                 # 2 m distances: a few σ at most, not the 30 m bias


def _longer(row, km):
    """An edit of ranges.csv: the distance on ``row`` (0: the header) made ``km`` longer."""
    def fn(lines):
        c = lines[row].split(",")
        c[2] = repr(float(c[2]) + km)
        lines[row] = ",".join(c)
    return fn


def test_an_altimeter_blunder_is_named(strip_block, tmp_path, capsys):
    """One distance 5 km long (at ±2 m): without ``--robust`` the block is refused (σ₀ ≈ 5 > 2), the
    message naming ranges.csv's line among the largest residuals and suggesting data snooping, and
    nothing is written; with data snooping the distance is rejected by its w-test."""
    d = _edit(strip_block[0], tmp_path, "ranges.csv", _longer(3, 5.0))
    code, out = _run(["adjust", d, "--out", tmp_path / "plain"], capsys)
    assert code == 2 and "σ₀ = " in out.err and "ranges.csv:4 (F003)" in out.err, out.err
    assert "--robust snooping" in out.err and not (tmp_path / "plain").exists()
    # with data snooping the distance is rejected by its w-test, named by file and line, and the
    # block's σ₀ is back to 1; the other files say it too (termini.csv used = 0, w over 3.29)
    code, out = _run(["adjust", d, "--out", tmp_path / "snoop", "--robust", "snooping"], capsys)
    doc = json.loads((tmp_path / "snoop" / "adjust.json").read_text())
    dist = [r for r in doc["rejected"] if r["kind"] == "distance"]
    assert code == 0 and len(dist) == 1 and dist[0]["file"] == "ranges.csv" and dist[0]["line"] == 4, doc["rejected"]
    assert dist[0]["w"] > 3.29 and abs(doc["sigma0"] - 1.0) < 0.2
    with open(tmp_path / "snoop" / "termini.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["used"] for r in rows].count("0") == 1 and float(rows[2]["w"]) > 3.29
    with open(tmp_path / "snoop" / "residuals.csv") as fh:
        r_num = [float(r["redundancy"]) for r in csv.DictReader(fh) if r["used"] == "1"]
    assert all(0.0 <= r <= 2.0 for r in r_num)


def _no_passes(lines):
    for k in range(1, len(lines)):
        c = lines[k].split(",")
        c[7], c[8] = "", ""
        lines[k] = ",".join(c)


def test_stellar_attitudes_without_an_orbit_file_name_what_is_missing(strip_block, tmp_path, capsys):
    """Without orbit.toml (and no passes), stellar.csv's calibration start is missing: the message
    names stellar.csv and the missing orbit.toml, not an orbit.toml that is not there."""
    d = _edit(strip_block[0], tmp_path, "photos.csv", _no_passes)
    (d / "orbit.toml").unlink()
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2, out.err
    assert f"{d}/stellar.csv" in out.err and "no orbit.toml" in out.err, out.err
    assert not (tmp_path / "o").exists()


def test_a_directory_of_neither_kind_is_named(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, out = _run(["adjust", tmp_path / "empty", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "neither site.toml" in out.err and "photos.csv" in out.err, out.err


def test_a_blunder_that_barely_moves_sigma0_is_refused(strip_block, tmp_path, capsys):
    """A distance 1.65 km long (at ±2 m) leaves σ₀ below 2 among the strip's thousands of readings
    (the hostile pass: 1.61) but a residual of tens of σ: without ``--robust`` the block is refused,
    the message naming it (ranges.csv, line 3) and suggesting data snooping, which rejects it; the
    unedited strip is published without a note of σ₀."""
    d = _edit(strip_block[0], tmp_path, "ranges.csv", _longer(2, 1.65))
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "a blunder" in out.err and "ranges.csv:3" in out.err, out.err
    assert "--robust snooping" in out.err and not (tmp_path / "o").exists()
    code, out = _run(["adjust", d, "--out", tmp_path / "snoop", "--robust", "snooping"], capsys)
    doc = json.loads((tmp_path / "snoop" / "adjust.json").read_text())
    assert code == 0 and [r["line"] for r in doc["rejected"] if r["kind"] == "distance"] == [3], doc["rejected"]
    code, out = _run(["adjust", strip_block[0], "--out", tmp_path / "clean"], capsys)
    doc = json.loads((tmp_path / "clean" / "adjust.json").read_text())
    assert code == 0 and not any("σ₀ = " in n for n in doc["notes"]), doc["notes"]


# ---------------------------------------------------------------- issue 28: refused, not absorbed
@pytest.mark.parametrize("key, value, floor", [("sigma_position_km", "1e-200", "1e-06 km"),
                                               ("sigma_velocity_km_s", "1e-300", "1e-09 km/s"),
                                               ("time_bias_sigma_s", "1e-300", "1e-06 s"),
                                               ("altimeter_bias_sigma_m", "1e-300", "0.001 m")])
def test_an_a_priori_sigma_double_precision_cannot_carry_is_refused_where_read(strip_block, tmp_path, capsys, key,
                                                                               value, floor):
    """A vanishing positive σ passed the range check and ended in ``LinAlgError: Singular matrix``
    (or "+nan·photo F043 phi"): now orbit.toml's key is named with its line and the floor."""
    def fn(lines):
        k = next((i for i, ln in enumerate(lines) if ln.startswith(key)), None)
        if k is None:
            k = next(i for i, ln in enumerate(lines) if ln.startswith("sigma_velocity_km_s"))
            lines.insert(k + 1, f"{key} = {value}")
        else:
            lines[k] = f"{key} = {value}"
    d = _edit(strip_block[0], tmp_path, "orbit.toml", fn)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"{d}/orbit.toml:" in out.err and f"pass[0].{key} = {value} " in out.err, out.err
    assert f"at least {floor}" in out.err and "Traceback" not in out.err and not (tmp_path / "o").exists()


def test_a_retrograde_velocity_is_named_not_a_zero_division(strip_block, tmp_path, capsys):
    """velocity_km_s negated: the orbit runs the other way, its stations ≈ 2,000 km from photos.csv's
    (a ZeroDivisionError in the compiled elimination before): named at orbit.toml's line."""
    import re

    def fn(lines):
        k = next(i for i, ln in enumerate(lines) if ln.startswith("velocity_km_s"))
        for j in range(k + 1, k + 4):
            lines[j] = re.sub(r"(-?)([0-9.]+(e-?\d+)?)", lambda m: ("" if m.group(1) else "-") + m.group(2), lines[j],
                              count=1)
    d = _edit(strip_block[0], tmp_path, "orbit.toml", fn)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"{d}/orbit.toml:" in out.err and "velocity_km_s" in out.err, out.err
    m = re.search(r"the station of F\d+ ([\d.]+) km from its position in photos.csv", out.err)
    assert m and float(m.group(1)) > 500, out.err


def test_two_distances_from_one_station_are_refused_or_rejected(strip_block, tmp_path, capsys):
    """Line 4's distance given to line 3's station (σ₀ 6.0 was published with a warning): refused,
    ranges.csv's line named; with --robust snooping that distance is rejected by its w-test."""
    def fn(lines):
        c3, c4 = lines[2].split(","), lines[3].split(",")
        c4[0] = c3[0]
        lines[3] = ",".join(c4)
    d = _edit(strip_block[0], tmp_path, "ranges.csv", fn)
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "σ₀ = " in out.err and "ranges.csv:4" in out.err, out.err
    assert not (tmp_path / "o").exists()
    code, out = _run(["adjust", d, "--out", tmp_path / "s", "--robust", "snooping"], capsys)
    doc = json.loads((tmp_path / "s" / "adjust.json").read_text())
    assert code == 0 and [r["line"] for r in doc["rejected"] if r["kind"] == "distance"] == [4], doc["rejected"]
    assert doc["sigma0"] < 1.2


def test_an_exposure_time_a_second_late_is_refused_naming_its_station(strip_block, tmp_path, capsys):
    """One exposure's time_s + 1 s (σ₀ 3.35 was published with a warning): the station 1.6 km along
    its orbit is refused, named as the station of that photograph off the pass's orbit."""
    def fn(lines):
        c = lines[20].split(",")
        c[-1] = repr(float(c[-1]) + 1.0)
        lines[20] = ",".join(c)
    d = _edit(strip_block[0], tmp_path, "photos.csv", fn)
    pid = (d / "photos.csv").read_text().splitlines()[20].split(",")[0]
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"the station of {pid} off pass" in out.err and "time_s" in out.err, out.err
    assert not (tmp_path / "o").exists()


def test_a_mirrored_strip_without_attitude_observations_is_noted(strip_block, tmp_path, capsys):
    """Every b_mm negated and no stellar attitudes or distances: nothing a priori observes the
    attitude, and the mirrored block adjusts to σ₀ ≈ 1 with its terrain mirrored across the track
    (the hostile review: points 80 km off). The adjustment cannot tell; the notes say that the
    photographs turned from photos.csv's attitudes; the block as simulated has no such note."""
    def negate_b(lines):
        h = lines[0].split(",")
        ib = h.index("b_mm")
        for k in range(1, len(lines)):
            c = lines[k].split(",")
            if len(c) > ib:
                c[ib] = repr(-float(c[ib]))
                lines[k] = ",".join(c)
    d = _edit(strip_block[0], tmp_path, "measurements.csv", negate_b)
    (d / "stellar.csv").unlink()
    (d / "ranges.csv").unlink()
    code, out = _run(["adjust", d, "--out", tmp_path / "o"], capsys)
    doc = json.loads((tmp_path / "o" / "adjust.json").read_text())
    assert code == 0 and any("turned more than 2°" in n and "mirrored" in n for n in doc["notes"]), doc["notes"]
    code, out = _run(["adjust", strip_block[0], "--out", tmp_path / "clean"], capsys)
    doc = json.loads((tmp_path / "clean" / "adjust.json").read_text())
    assert code == 0 and not any("turned more than" in n for n in doc["notes"]), doc["notes"]
