"""Every key of the TOML files (camera.toml with its [distortion] and film tables, site.toml with
its [datum], [[sequence]], [timing] and [[comparison]]): a value of the wrong type, non-finite or
out of range is refused with exit 2, naming the file (and the key's line), before anything is
written."""
import pytest

from conftest import assert_untouched as untouched
from helpers import REPO, edit_toml, reduce_fails, run


@pytest.mark.parametrize("key,value,needle", [
    ("focal_mm", float("inf"), "key 'focal_mm'"),
    ("focal_mm", 9223372036854775807, "expected a number in [1, 5000] mm"),
    ("principal_point_mm", [float("-inf"), 0.0], "key 'principal_point_mm'"),
    ("principal_point_mm", [40.0, 0.0], "inside the"),
    ("format_mm", ["a", "b"], "expected 2 finite numbers"),
    ("name", 5, "expected a non-empty string"),
])
def test_camera_key(site, out, capsys, key, value, needle):
    edit_toml(site / "camera.toml", lambda d: d.__setitem__(key, value))
    err = reduce_fails(site, out, capsys, "camera.toml:", needle)
    assert "camera.toml:" in err          # the line of the key is named


@pytest.mark.parametrize("key,value,needle", [
    ("k1", float("nan"), "key 'distortion.k1'"),
    ("k1", "x", "key 'distortion.k1' = 'x': expected a finite number"),
    ("p2", 1e308, "[distortion] corrects"),
    ("k1", 1e-3, "[distortion] corrects"),
])
def test_distortion_key(site, out, capsys, key, value, needle):
    edit_toml(site / "camera.toml", lambda d: d["distortion"].__setitem__(key, value))
    reduce_fails(site, out, capsys, "camera.toml", needle)


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.__setitem__("sequence", [1, 2]), "key 'sequence' = [1, 2]: expected [[sequence]] blocks"),
    (lambda d: d.__setitem__("datum", False), "key 'datum' = False: expected a table"),
    (lambda d: d["sequence"][0].__setitem__("name", ["A"]), "key 'sequence[0].name'"),
    (lambda d: d["sequence"][0].__setitem__("photos", [1, 2, 3]), "expected a list of non-empty strings"),
    (lambda d: d["datum"].__setitem__("time_s", "noon"), "key 'datum.time_s' = 'noon'"),
    (lambda d: d["datum"].__setitem__("position_km", [1.0, 2.0]), "expected 3 finite numbers"),
    (lambda d: d["datum"].__setitem__("position_km", [1e3, 0.0, 0.0]), "expected a lunar orbit"),
    (lambda d: d.__setitem__("timing", {"truncation_s": -1.0}), "timing.truncation_s"),
    (lambda d: d.__setitem__("camera", "../../etc/passwd"), "expected the name of a camera file"),
    (lambda d: d.__setitem__("camera", "no-such-camera"), "camera 'no-such-camera' not found"),
])
def test_site_toml_types(site, out, capsys, edit, needle):
    (site / "camera.toml").unlink()           # the camera is then found by its name in samples/
    edit_toml(site / "site.toml", edit)
    reduce_fails(site, out, capsys, "site.toml", needle)


@pytest.mark.parametrize("value,needle", [
    (None, "missing key 'comparison[0].vh_radius_km'"),
    ([1735.0], "key 'comparison[0].vh_radius_km' = [1735.0]"),
    (1.0e9, "expected a number in [1720, 1760] km"),
])
def test_comparison_point(site, out, capsys, value, needle):
    def edit(d):
        c = {"point": 1, "lat_deg": 0.1, "lon_deg": 0.2}
        if value is not None:
            c["vh_radius_km"] = value
        d["comparison"] = [c]
    edit_toml(site / "site.toml", edit)
    # with charts: the error comes before anything (charts included) is written
    code, err = run(["reduce", str(site), "--out", str(out)], capsys)
    assert code == 2 and needle in err, err
    untouched(out)


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.pop("film"), "missing key 'film'"),
    (lambda d: d["film"].__setitem__("framelet_pitch_mm", -2.54), "key 'film.framelet_pitch_mm' = -2.54"),
    (lambda d: d["film"].__setitem__("first_sweep", "up"), "expected '+a' or '-a'"),
    (lambda d: d["sawteeth"].__setitem__("table", [[1, 2]]), "key 'sawteeth.table'"),
    (lambda d: d["edge_data"].__setitem__("gray_steps", [2.0, 0.5, 0.6, 0.7]), "levels in (0, 1]"),
    (lambda d: d["edge_data"].__setitem__("gray_steps", [0.9, 0.5, 0.6, 0.7]), "rising along the wedge"),
    (lambda d: d["edge_data"].__setitem__("digit_out_mm", [0.8, 0.5, 0.3]), "rising outward"),
    (lambda d: d["edge_data"].__setitem__("unit_pitch_mm", 1.27), "before the next unit's number"),
    (lambda d: d["sawteeth"]["table"][3].__setitem__(1, 28.0), "the corners lie on the frame edge"),
    (lambda d: d["sawteeth"]["table"][3].__setitem__(0, 1), "each notch's number once"),
    (lambda d: d["film"].__setitem__("dash_duty", 1.5), "key 'film.dash_duty'"),
])
def test_film_format_keys(tmp_path, capsys, edit, needle):
    cam = tmp_path / "cam.toml"
    cam.write_text((REPO / "samples" / "cameras" / "lo-moderate-80mm.toml").read_text())
    edit_toml(cam, edit)
    (tmp_path / "photo").mkdir()
    code, err = run(["framelets", str(tmp_path / "photo"), "--out", str(tmp_path / "o"), "--camera", str(cam)], capsys)
    assert code == 2 and "cam.toml" in err and needle in err, err
    assert not (tmp_path / "o").exists()
