"""``lunarshape figure`` on bad features.csv files: coordinates off the Moon or inconsistent, the
same file given twice, a site's features given twice under another name; exit 2, nothing written."""
import shutil

import pytest

from helpers import rows_of, run, write_rows


def _features(tmp_path, capsys, sites):
    d = tmp_path / "f"
    code, err = run(["reduce", str(sites.site_dir("IP-1")), "--out", str(d), "--no-charts"], capsys)
    assert code == 0, err
    return d / "features.csv"


@pytest.mark.parametrize("edit,needle", [
    (lambda r, h: [row.__setitem__(slice(h.index("x_km"), h.index("z_km") + 1), ["0", "0", "0"]) for row in r[1:]],
     "from the centre; expected a point on the Moon"),
    (lambda r, h: [row.__setitem__(h.index("x_km"), repr(float(row[h.index("x_km")]) * 1e150)) for row in r[1:]],
     "expected a number in [-1760, 1760] km"),
    (lambda r, h: r[5].__setitem__(h.index("y_km"), "1e28"), "features.csv:6"),
    (lambda r, h: r[7].__setitem__(h.index("radius_km"), "1736.9"), "radius_km = 1736.9 but"),
])
def test_figure_bad_coordinates(sites, tmp_path, capsys, edit, needle):
    f = _features(tmp_path, capsys, sites)
    r = rows_of(f)
    edit(r, r[0])
    write_rows(f, r)
    o = tmp_path / "fig"
    code, err = run(["figure", str(f), "--out", str(o)], capsys)
    assert code == 2 and needle in err and "features.csv" in err, err
    assert not o.exists()


def test_figure_same_file_twice(sites, tmp_path, capsys):
    f = _features(tmp_path, capsys, sites)
    code, err = run(["figure", str(f), str(f), "--out", str(tmp_path / "fig")], capsys)
    assert code == 2 and "given twice" in err


def test_figure_refuses_a_feature_twice(sites, tmp_path, capsys):
    f = _features(tmp_path, capsys, sites)
    g = tmp_path / "copy.csv"
    shutil.copyfile(f, g)                 # the same site under another name: its features collide
    code, err = run(["figure", str(f), str(g), "--out", str(tmp_path / "fig")], capsys)
    assert code == 2 and "copy.csv:2" in err and "of site 'IP-1' again (first in" in err
