"""Solutions refused rather than published: readings too degenerate to determine the geometry,
features off the lunar surface (a focal length 10× too long), residuals far beyond their stated
sigma_mm (sigma_mm 300× too small)."""
import pytest

from helpers import edit_toml, reduce_fails, rows_of, write_rows


@pytest.mark.parametrize("fn,needle", [
    (lambda a, b: (0.0 * a, 0.0 * b), "the readings span only 0 × 0 mm"),
    (lambda a, b: (a, -0.0 * b), "the readings span only"),
    (lambda a, b: (0.001 * a, 0.001 * b), "the readings span only"),
])
def test_degenerate_readings(site, out, capsys, fn, needle):
    p = site / "measurements.csv"
    r = rows_of(p)
    ia, ib = r[0].index("a_mm"), r[0].index("b_mm")
    for row in r[1:]:
        a, b = fn(float(row[ia]), float(row[ib]))
        row[ia], row[ib] = repr(a), repr(b)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "measurements.csv", needle)


def test_wrong_focal_length_gives_no_result(site, out, capsys):
    # a plausible-looking focal length 10× too long puts every feature off the Moon
    edit_toml(site / "camera.toml", lambda d: d.__setitem__("focal_mm", 800.0))
    reduce_fails(site, out, capsys, "lie off the lunar surface")


def test_understated_sigma_is_refused(site, out, capsys):
    p = site / "measurements.csv"
    r = rows_of(p)
    c = r[0].index("sigma_mm")
    for row in r[1:]:
        row[c] = repr(float(row[c]) / 300.0)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "measurements.csv", "their stated sigma_mm")
