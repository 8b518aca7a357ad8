"""Bad input: a clear error naming file and line, a non-zero exit, nothing written or overwritten."""
import csv
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import assert_untouched
from helpers import reduce_fails, rows_of, write_rows
from pipeline.cli import main


def _reduce(site, out, capsys):
    with pytest.raises(SystemExit) as e:
        main(["-q", "reduce", str(site), "--out", str(out), "--no-charts"])
    err = capsys.readouterr().err
    return e.value.code, err


_untouched = assert_untouched


def _edit_measurements(site, fn):
    p = site / "measurements.csv"
    rows = list(csv.reader(p.open()))
    rows = fn(rows)
    with p.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def test_unknown_photograph(site, out, capsys):
    _edit_measurements(site, lambda r: r[:5] + [[r[5][0], "Z99", *r[5][2:]]] + r[6:])
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "measurements.csv:6" in err and "'Z99'" in err and "not a photograph" in err
    _untouched(out)


@pytest.mark.parametrize("value,what", [("nan", "finite"), ("inf", "finite"), ("abc", "not a number"),
                                        ("40.0", "outside the 55.0 × 65.0 mm format"),
                                        # Python's float takes these; a CSV field must not
                                        ("１２", "ASCII decimal"), ("1_0", "ASCII decimal"),
                                        ("0x1", "ASCII decimal")])
def test_bad_coordinate(site, out, capsys, value, what):
    _edit_measurements(site, lambda r: r[:3] + [[*r[3][:2], value, *r[3][3:]]] + r[4:])
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "measurements.csv:4" in err and what in err
    _untouched(out)


def test_conflicting_duplicate(site, out, capsys):
    def dup(r):
        row = list(r[2])
        row[2] = str(float(row[2]) + 0.01)
        return r + [row]
    _edit_measurements(site, dup)
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "read twice with different coordinates" in err and "first on line 3" in err
    _untouched(out)


def test_identical_duplicate_is_screened_and_reported(site, tmp_path, capsys):
    _edit_measurements(site, lambda r: r + [r[2]])
    o = tmp_path / "o2"
    main(["-q", "reduce", str(site), "--out", str(o), "--no-charts"])
    rows = list(csv.DictReader((o / "screening.csv").open()))
    assert len(rows) == 1 and "duplicated reading" in rows[0]["reason"] and "line 3" in rows[0]["reason"]


def test_feature_on_one_photograph_is_screened_and_reported(site, tmp_path):
    _edit_measurements(site, lambda r: r + [["LONELY", r[1][1], "1.0", "2.0", r[1][4]]])
    o = tmp_path / "o3"
    main(["-q", "reduce", str(site), "--out", str(o), "--no-charts"])
    rows = list(csv.DictReader((o / "screening.csv").open()))
    assert [(x["feature_id"], x["reason"]) for x in rows] == [("LONELY", "feature on one photograph only")]
    ids = [r["feature_id"] for r in csv.DictReader((o / "features.csv").open())]
    assert "LONELY" not in ids


def test_sequence_of_one_photograph(site, out, capsys):
    import tomllib, tomli_w
    d = tomllib.loads((site / "site.toml").read_text())
    d["sequence"][0]["photos"] = d["sequence"][0]["photos"][:1]
    d["datum"]["photo"] = d["sequence"][0]["photos"][0]
    (site / "site.toml").write_text(tomli_w.dumps(d))
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "site.toml" in err and "1 photograph(s)" in err
    _untouched(out)


@pytest.mark.parametrize("key", ["site", "camera", "datum"])
def test_site_file_missing_key(site, out, capsys, key):
    import tomllib, tomli_w
    d = tomllib.loads((site / "site.toml").read_text())
    del d[key]
    (site / "site.toml").write_text(tomli_w.dumps(d))
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "site.toml" in err and f"missing key '{key}'" in err
    _untouched(out)


def test_datum_missing_subkey(site, out, capsys):
    import tomllib, tomli_w
    d = tomllib.loads((site / "site.toml").read_text())
    del d["datum"]["velocity_km_s"]
    (site / "site.toml").write_text(tomli_w.dumps(d))
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "missing key 'datum.velocity_km_s'" in err


def test_missing_state(site, out, capsys):
    p = site / "states.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-1]) + "\n")
    code, err = _reduce(site, out, capsys)
    assert code == 2 and "states.csv" in err and "no state for photograph" in err
    _untouched(out)


def test_exit_code_from_the_command_line(site, out):
    _edit_measurements(site, lambda r: r[:3] + [[*r[3][:2], "nan", *r[3][3:]]] + r[4:])
    p = subprocess.run([sys.executable, "-m", "pipeline.cli", "reduce", str(site), "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "measurements.csv:4" in p.stderr
    _untouched(out)


def test_gross_error_is_screened_and_attitude_unharmed(sites, tmp_path):
    src = sites.site_dir("IP-5", exact=True)
    d = tmp_path / "ip5"
    shutil.copytree(src, d)
    p = d / "measurements.csv"
    rows = list(csv.reader(p.open()))
    bad = [10, 200, 900]
    for i in bad:
        rows[i][3] = str(float(rows[i][3]) + 0.15)   # 150 µm ≈ 100 m on the ground
    with p.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    from pipeline.jones.procedure import reduce_site
    red = reduce_site(d)
    got = {(s["feature_id"], s["photo_id"]) for s in red.screened}
    assert got == {(rows[i][0], rows[i][1]) for i in bad}
    assert all("inconsistent reading" in s["reason"] for s in red.screened)
    truth = sites.truth("IP-5", exact=True)
    err = red.attitude.angles_rad[0, 1] - truth["attitude"]["A"]["tilt_rad"]
    assert abs(err) < 3 * red.attitude.sigma_rad()[0, 1]


def test_bad_film_covariance_file_is_named(tmp_path):
    import numpy as np
    from pipeline.errors import InputError
    from pipeline.io.filmcov import read_film_covariance
    np.savez(tmp_path / "film_covariance.npz", feature_id=np.array(["f1"]), photo_id=np.array(["A01"]))
    with pytest.raises(InputError, match="film_covariance.npz.*missing array"):
        read_film_covariance(tmp_path)
    np.savez(tmp_path / "film_covariance.npz", feature_id=np.array(["f1"]), photo_id=np.array(["A01"]),
             column=np.array([0]), jacobian_mm=np.zeros((1, 2, 5)), sigma_independent_mm=np.array([1e-3]))
    with pytest.raises(InputError, match="no cov_A01"):
        read_film_covariance(tmp_path)
    (tmp_path / "film_covariance.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read"):
        read_film_covariance(tmp_path)
    assert read_film_covariance(tmp_path / "nothing") is None


# ------------------------------------------------------------- CSV shape, values out of range
def test_field_too_long(site, out, capsys):
    p = site / "measurements.csv"
    r = rows_of(p)
    r[3][0] = "F" * 140_000
    write_rows(p, r)
    reduce_fails(site, out, capsys, "measurements.csv:4", "not valid CSV")


@pytest.mark.parametrize("name,value", [("measurements.csv", "F9999"), ("states.csv", "A15")])
def test_row_with_one_field(site, out, capsys, name, value):
    p = site / name
    p.write_text(p.read_text() + value + "\n")
    n = len(p.read_text().splitlines())
    reduce_fails(site, out, capsys, f"{name}:{n}", "1 field(s); expected")


def test_empty_file_and_header_only(site, out, capsys):
    (site / "measurements.csv").write_text("")
    reduce_fails(site, out, capsys, "measurements.csv:1", "empty file")
    (site / "measurements.csv").write_text("feature_id,photo_id,a_mm,b_mm,sigma_mm\n")
    reduce_fails(site, out, capsys, "measurements.csv", "no measurements")


def test_measurements_is_a_directory(site, out, capsys):
    (site / "measurements.csv").unlink()
    (site / "measurements.csv").mkdir()
    reduce_fails(site, out, capsys, "measurements.csv", "is a directory")


@pytest.mark.parametrize("col,value,needle", [
    ("sigma_mm", "1e300", "sigma_mm = 1e+300: expected a number in [1e-06, 1]"),
    ("sigma_mm", "0", "sigma_mm = 0.0"),
])
def test_measurement_value(site, out, capsys, col, value, needle):
    p = site / "measurements.csv"
    r = rows_of(p)
    r[2][r[0].index(col)] = value
    write_rows(p, r)
    reduce_fails(site, out, capsys, "measurements.csv:3", needle)


def test_state_above_escape_speed(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    c = [r[0].index(k) for k in ("vx_km_s", "vy_km_s", "vz_km_s")]
    v = np.array([float(r[3][i]) for i in c])
    for i, x in zip(c, v * 2.45 / np.linalg.norm(v)):    # 2.45 km/s: above escape at ~1800 km, below 2.5
        r[3][i] = repr(float(x))
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:4", "above the escape speed")


@pytest.mark.parametrize("col,value,needle", [
    ("x_km", "1e300", "expected a lunar orbit"),
    ("time_s", "-1e308", "time_s = -1e+308: expected a number in [-1e+09, 1e+09] s"),
    ("vx_km_s", "3.5", "expected a lunar orbit, 0.05–2.5 km/s"),
])
def test_state_value(site, out, capsys, col, value, needle):
    p = site / "states.csv"
    r = rows_of(p)
    r[3][r[0].index(col)] = value
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:4", needle)
