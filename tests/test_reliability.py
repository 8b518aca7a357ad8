"""Hostile input, one case at a time: each a clear error (file, line or key, exit 2) or a plausible result.

Every case the reliability review found is here (issue "Reliability"): encodings, CSV shape, TOML
types, non-finite and out-of-range values, inconsistent states, degenerate geometry, absurd
results, output paths, locks and interrupts. A rejected run must leave the previous output set
exactly as it was; an accepted one must publish a complete set.
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from conftest import assert_untouched
from pipeline.cli import main

REPO = Path(__file__).resolve().parents[1]


def run(args, capsys):
    """Run the command in-process; returns (exit code, stderr). A traceback fails the test."""
    try:
        main(["-q", *args])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


untouched = assert_untouched


def reduce_fails(site, out, capsys, *needles):
    code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
    assert code == 2, err
    for n in needles:
        assert n in err, (n, err)
    assert "Traceback" not in err
    untouched(out)
    return err


def rows_of(p):
    return list(csv.reader(p.open(encoding="utf-8")))


def write_rows(p, rows):
    with p.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)


def edit_toml(p, fn):
    d = tomllib.loads(p.read_text())
    fn(d)
    p.write_text(tomli_w.dumps(d))


# ----------------------------------------------------------------------------------- encodings
def test_non_utf8_byte_names_file_and_line(site, out, capsys):
    p = site / "measurements.csv"
    lines = p.read_bytes().split(b"\n")
    lines[4] = lines[4].replace(b",", b"\xff,", 1)
    p.write_bytes(b"\n".join(lines))
    reduce_fails(site, out, capsys, "measurements.csv:5", "0xff is not UTF-8")


def test_utf16_file_is_named(site, out, capsys):
    p = site / "site.toml"
    p.write_bytes(p.read_text().encode("utf-16"))
    reduce_fails(site, out, capsys, "site.toml:1", "UTF-16")


def test_non_utf8_camera_file(site, out, capsys):
    p = site / "camera.toml"
    p.write_bytes(p.read_bytes() + b"\n# \xe9t\xe9\n")
    reduce_fails(site, out, capsys, "camera.toml:", "not UTF-8")


def test_site_camera_and_camera_file_must_agree(site, out, capsys):
    # site.toml names one camera, the site's camera.toml is another: refused, not silently used
    p = site / "site.toml"
    p.write_text(p.read_text().replace('camera = "lo-moderate-80mm"', 'camera = "lo-high-610mm"'))
    reduce_fails(site, out, capsys, "site.toml:", "camera.toml is 'lo-moderate-80mm'")


def test_utf8_bom_is_accepted(site, tmp_path, capsys):
    for f in ("measurements.csv", "states.csv", "site.toml"):
        p = site / f
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    code, err = run(["reduce", str(site), "--out", str(tmp_path / "o"), "--no-charts"], capsys)
    assert code == 0, err


def test_nul_character(site, out, capsys):
    p = site / "states.csv"
    p.write_bytes(p.read_bytes().replace(b"A", b"A\x00", 1))
    reduce_fails(site, out, capsys, "states.csv", "NUL")


# ------------------------------------------------------------------------------------ CSV shape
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


# -------------------------------------------------------------------- non-finite, out of range
@pytest.mark.parametrize("col,value,needle", [
    ("sigma_mm", "1e300", "sigma_mm = 1e+300: expected a number in [1e-06, 1]"),
    ("sigma_mm", "0", "sigma_mm = 0.0"),
    ("a_mm", "nan", "finite"),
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


# --------------------------------------------------------------------------- site consistency
def test_one_state_off_its_orbit(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    r[5][r[0].index("y_km")] = str(float(r[5][r[0].index("y_km")]) + 30.0)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:6", "lies 30.0", "from the orbit through")


def test_all_positions_scaled(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    for row in r[1:]:
        for c in ("x_km", "y_km", "z_km"):
            row[r[0].index(c)] = str(float(row[r[0].index(c)]) * 1000)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:2", "expected a lunar orbit")


def test_datum_disagrees_with_its_row(site, out, capsys):
    edit_toml(site / "site.toml", lambda d: d["datum"].__setitem__(
        "position_km", [x + (5.0 if i == 0 else 0.0) for i, x in enumerate(d["datum"]["position_km"])]))
    reduce_fails(site, out, capsys, "states.csv:", "from the orbit through site.toml [datum]")


def test_datum_time_disagrees_with_its_row(site, out, capsys):
    edit_toml(site / "site.toml", lambda d: d["datum"].__setitem__("time_s", d["datum"]["time_s"] + 2.0))
    reduce_fails(site, out, capsys, "states.csv:", "differs from site.toml [datum] time_s by -2.0000 s")


def test_times_out_of_order(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    c = r[0].index("time_s")
    r[3][c], r[4][c] = r[4][c], r[3][c]
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:5", "expected times increasing along sequence")


def test_all_stations_at_one_place(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    for row in r[2:]:
        row[2:] = [row[2]] + r[1][3:]
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:", "from the orbit through")


# ----------------------------------------------------------------------- degenerate or absurd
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


# --------------------------------------------------------------------------------- figure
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


# ------------------------------------------------------------------------------- output paths
def test_out_is_a_file(site, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    code, err = run(["reduce", str(site), "--out", str(f)], capsys)
    assert code == 2 and "exists and is not a directory" in err
    code, err = run(["reduce", str(site), "--out", str(f / "below")], capsys)
    assert code == 2 and "which is a file" in err
    assert f.read_text() == "x"


def test_out_name_too_long(site, tmp_path, capsys):
    code, err = run(["reduce", str(site), "--out", str(tmp_path / ("n" * 300))], capsys)
    assert code == 2 and "the filesystem allows 255" in err


def test_out_holds_foreign_files(site, tmp_path, capsys):
    o = tmp_path / "mine"
    o.mkdir()
    (o / "thesis.tex").write_text("precious")
    code, err = run(["reduce", str(site), "--out", str(o), "--no-charts"], capsys)
    assert code == 2 and "holds files lunarshape did not write (thesis.tex)" in err
    assert (o / "thesis.tex").read_text() == "precious"


def test_out_containing_the_input_is_refused(site, capsys):
    (site / ".lunarshape.json").write_text("{}")
    code, err = run(["reduce", str(site), "--out", str(site), "--no-charts"], capsys)
    assert code == 2 and "contains the input" in err
    assert (site / "measurements.csv").exists()


def test_out_not_writable(site, capsys):
    # as root permissions do not bite; a read-only filesystem does
    ro = Path("/proc/lunarshape-test-out")
    code, err = run(["reduce", str(site), "--out", str(ro / "o")], capsys)
    assert code == 2 and "lunarshape-test-out" in err and "Traceback" not in err


def test_out_in_use_by_another_run(site, out, capsys):
    from pipeline.io.publish import OutputSet
    holder = OutputSet(out, "reduce")            # this process holds the lock, as a live run would
    try:
        code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
        assert code == 2 and "is in use by another lunarshape run (reduce, pid" in err
    finally:
        holder.abort()
    untouched(out)


def test_stale_lock_of_a_dead_run_is_taken_over(site, out, capsys):
    from pipeline.io.publish import OutputSet
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    probe = OutputSet(out, "probe")
    lock = probe._lock_path()
    probe.abort()
    lock.write_text(json.dumps({"pid": int(dead), "host": os.uname().nodename, "command": "reduce"}))
    stage = out.parent / f".lunarshape-stage-{dead}-x"
    stage.mkdir()
    code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
    assert code == 0, err
    assert not stage.exists() and not lock.exists()
    assert (out / "features.csv").exists() and not (out / "attitude.json").read_text().startswith("previous")


def test_published_set_is_complete_and_readable(site, tmp_path, capsys):
    o = tmp_path / "o"
    code, err = run(["reduce", str(site), "--out", str(o)], capsys)
    assert code == 0, err
    man = json.loads((o / ".lunarshape.json").read_text())
    assert {"attitude.json", "features.csv", "report.html", "depth.tif", "contour.png"} <= set(man["files"])
    for f, size in man["files"].items():
        assert (o / f).stat().st_size == size
        assert (o / f).stat().st_mode & 0o044 == 0o044 & ~_umask()     # the user's umask, not 0600
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".lunarshape-")]


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


# ----------------------------------------------------------------------------------- interrupts
def _complete(o):
    """The set at ``o`` is whole: its manifest names every file at its size (or it is the old set)."""
    man = json.loads((o / ".lunarshape.json").read_text())
    files = {str(p.relative_to(o)) for p in o.rglob("*") if p.is_file()} - {".lunarshape.json"}
    assert files == set(man["files"]), files ^ set(man["files"])
    for f, size in man["files"].items():
        assert (o / f).stat().st_size == size
    return man


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_interrupt_leaves_old_or_new_set(site, tmp_path, sig):
    o = tmp_path / "o"
    cmd = [sys.executable, "-m", "pipeline.cli", "-q", "reduce", str(site), "--out", str(o), "--no-charts"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    whole_s = time.perf_counter() - t0
    first = _complete(o)
    seen = set()
    # before Python starts, then during the imports, the reduction, the writing, and after: fractions of
    # this machine's own run, since a fixed delay falls after the publication on a fast machine
    for delay in (0.0, 0.3 * whole_s, 0.6 * whole_s, 0.85 * whole_s, 2.0 * whole_s):
        # a shell's background job inherits SIGINT ignored; the child is given Python's usual Ctrl-C
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(delay)
        p.send_signal(sig)
        p.wait(timeout=120)
        man = _complete(o)
        seen.add("old" if man["written"] == first["written"] and p.returncode != 0 else "new")
        if sig != signal.SIGKILL and p.returncode == 130:        # cleaned up after itself
            assert not [x for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
        first = man
    # a later run recovers whatever a SIGKILL left (stale lock, staging) and publishes
    subprocess.run(cmd, check=True, capture_output=True)
    _complete(o)
    assert not [x for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
    assert "old" in seen     # at least one interrupt fell before the publication


def test_interrupt_before_the_with_takes_charge(site, tmp_path, capsys, monkeypatch):
    """A signal held over the staging's creation is acted on at the interpreter's next check,
    which can be ``__enter__`` itself, before the ``with`` can clean up (seen once in about 15
    SIGINT runs of the test above): the command line still removes the staging and the lock."""
    from pipeline.io import publish as io

    def interrupted(self):
        raise KeyboardInterrupt("signal 2")

    monkeypatch.setattr(io.OutputSet, "__enter__", interrupted)
    code, err = run(["reduce", str(site), "--out", str(tmp_path / "o")], capsys)
    assert code == 130 and "interrupted" in err, err
    assert not [x.name for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
    assert not (tmp_path / "o").exists() and not io._LIVE


# --------------------------------------------------------------------------- film-side inputs
@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.pop("film"), "missing key 'film'"),
    (lambda d: d["film"].__setitem__("framelet_pitch_mm", -2.54), "key 'film.framelet_pitch_mm' = -2.54"),
    (lambda d: d["film"].__setitem__("first_sweep", "up"), "expected '+a' or '-a'"),
    (lambda d: d["sawteeth"].__setitem__("table", [[1, 2]]), "key 'sawteeth.table'"),
    (lambda d: d["edge_data"].__setitem__("gray_steps", [2.0, 0.5]), "transmittances in (0, 1]"),
])
def test_film_format_keys(tmp_path, capsys, edit, needle):
    cam = tmp_path / "cam.toml"
    cam.write_text((REPO / "samples" / "cameras" / "lo-moderate-80mm.toml").read_text())
    edit_toml(cam, edit)
    (tmp_path / "photo").mkdir()
    code, err = run(["framelets", str(tmp_path / "photo"), "--out", str(tmp_path / "o"), "--camera", str(cam)], capsys)
    assert code == 2 and "cam.toml" in err and needle in err, err
    assert not (tmp_path / "o").exists()


def test_camera_by_name_or_path(tmp_path, capsys):
    code, err = run(["framelets", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"), "--camera", "lo-hig"],
                    capsys)
    assert code == 2 and "expected a .toml file or one of ['lo-high-610mm', 'lo-moderate-80mm']" in err


def test_render_needs_a_simulated_site(site, capsys):
    (site / "truth.json").unlink()
    code, err = run(["render", str(site), "--scale", "0.1"], capsys)
    assert code == 2 and "truth.json: not found" in err


def test_render_unknown_photograph(site, capsys):
    code, err = run(["render", str(site), "--photos", "Z9", "--scale", "0.1"], capsys)
    assert code == 2 and "['Z9'] are not of this site" in err


def test_figure_refuses_a_feature_twice(sites, tmp_path, capsys):
    f = _features(tmp_path, capsys, sites)
    g = tmp_path / "copy.csv"
    shutil.copyfile(f, g)                 # the same site under another name: its features collide
    code, err = run(["figure", str(f), str(g), "--out", str(tmp_path / "fig")], capsys)
    assert code == 2 and "copy.csv:2" in err and "of site 'IP-1' again (first in" in err


def test_signals_held_defers_a_signal_another_thread_receives():
    """The mask is a thread's: a SIGINT the kernel hands to another thread (one that does not block
    it, started before the region) must still wait for the end of the region, then act."""
    import threading
    from pipeline.io.publish import _signals_held
    go = threading.Event()

    def kill():
        go.wait(5)
        os.kill(os.getpid(), signal.SIGINT)

    t = threading.Thread(target=kill)
    t.start()
    done = []
    with pytest.raises(KeyboardInterrupt):
        with _signals_held():
            go.set()
            t.join()
            time.sleep(0.05)                 # the interpreter checks for signals many times here
            done.append("the region ran to its end")
    assert done == ["the region ran to its end"]
