import json
import re
import subprocess
import sys

import pytest

from pipeline.cli import COMMANDS, main

from conftest import SHARED

CONTRACT = SHARED / "checks" / "contract.py"

#: what ``--help`` must not pull in: it answers at once, on a machine without the numerical stack
HEAVY = ("numpy", "scipy", "numba", "matplotlib", "dask", "distributed", "pyvista", "cv2", "skimage")


def test_help_lists_every_command():
    p = subprocess.run([sys.executable, "-m", "pipeline.cli", "--help"], capture_output=True, text=True)
    assert p.returncode == 0
    assert re.findall(r"^    (\S+)\s", p.stdout, re.M) == list(COMMANDS), p.stdout   # the listing, in order


@pytest.mark.parametrize("cmd", COMMANDS)
def test_every_command_answers_help(cmd):
    p = subprocess.run([sys.executable, "-m", "pipeline.cli", cmd, "--help"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith(f"usage: lunarshape {cmd} "), p.stdout.splitlines()[:1]


_PROBE = """\
import json, runpy, sys
{before}
sys.argv = {argv!r}
try:
    runpy.run_module("pipeline.cli", run_name="__main__", alter_sys=True)
    code = "returned"
except SystemExit as e:
    code = e.code
print("PROBE", json.dumps([code, sorted({{m.partition(".")[0] for m in sys.modules}})]))
"""


def _imported_by(argv, before=""):
    """(exit code, the top-level modules in sys.modules) after ``lunarshape *argv`` in a fresh interpreter."""
    p = subprocess.run([sys.executable, "-c", _PROBE.format(argv=["lunarshape", *argv], before=before)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    code, modules = json.loads(p.stdout.rpartition("PROBE ")[2])
    return code, set(modules)


@pytest.mark.parametrize("cmd", [None, *COMMANDS])
def test_help_imports_no_numerical_library(cmd):
    code, modules = _imported_by(["--help"] if cmd is None else [cmd, "--help"])
    assert code == 0
    assert "pipeline" in modules and not modules & set(HEAVY), sorted(modules & set(HEAVY))


def test_the_import_probe_sees_an_import():
    code, modules = _imported_by(["--help"], before="import numpy")
    assert code == 0 and "numpy" in modules


@pytest.fixture(scope="module")
def reduced(sites, tmp_path_factory):
    out = tmp_path_factory.mktemp("reduced")
    main(["-q", "reduce", str(sites.site_dir("IP-9.2", exact=False)), "--out", str(out)])
    return out


def test_reduce_writes_every_output(reduced):
    for f in ("attitude.json", "features.csv", "screening.csv", "summary.json", "contour.png",
              "contour.svg", "depth.tif", "convergence.png", "sigma_mean.png", "residuals.png", "report.html",
              "view3d.png"):
        assert (reduced / f).stat().st_size > 0, f
    doc = json.loads((reduced / "attitude.json").read_text())
    assert set(doc["sequences"]) == {"A", "B"}
    assert doc["sequences"]["A"]["roll_rad"] is not None


def test_report_loads_in_a_browser_with_every_image(reduced):
    """Headless Chromium: the page loads, no console error, every image it names exists and decodes."""
    from browser import open_page
    n, bad, console = open_page(reduced / "report.html")
    assert n >= 5 and bad == [] and console == [], (n, bad, console)   # chart, 3 plots, 3-D view
    # and the probe can fail: a page naming a missing image is caught
    (reduced / "broken.html").write_text('<html><body><img src="nowhere.png"></body></html>')
    n, bad, _ = open_page(reduced / "broken.html")
    assert n == 1 and bad == ["nowhere.png"]
    (reduced / "broken.html").unlink()


def test_report_states_the_map_accuracy_class(reduced):
    import csv
    import numpy as np
    from contour.accuracy import class_a_interval_m
    text = (reduced / "report.html").read_text()
    sig = [float(r["sigma_mean_m"]) for r in csv.DictReader((reduced / "features.csv").open())]
    need = float(class_a_interval_m(np.median(sig)))
    assert f"class-A interval here {np.ceil(need):.0f} m" in text
    assert ("is class A" in text) == (need <= 100.0)


@pytest.mark.skipif(not CONTRACT.exists(), reason="../shared is absent")
def test_contract_of_reduce_and_figure(reduced, tmp_path):
    fig = tmp_path / "fig"
    main(["figure", str(reduced / "features.csv"), "--out", str(fig)])
    p = subprocess.run([sys.executable, str(CONTRACT), str(reduced), str(fig)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count("follows the contract") == 3


def test_geotiff_has_lunar_crs(reduced):
    import rasterio
    with rasterio.open(reduced / "depth.tif") as ds:
        assert "Moon" in ds.crs.to_wkt()
        z = ds.read(1)
    assert (z[z == z] > -3000).all() and (z[z == z] < 5000).all()


def test_run_command(tmp_path, capsys):
    main(["-q", "run", "IP-1", "--out", str(tmp_path / "IP-1"), "--no-charts"])
    out = capsys.readouterr().out
    assert "IP-1:" in out and "mean radius" in out
    assert (tmp_path / "IP-1" / "input" / "truth.json").exists()
    # the provenance names the input where it is, not where the set was staged
    prov = json.loads((tmp_path / "IP-1" / "summary.json").read_text())["provenance"]
    assert prov["site_dir"] == str((tmp_path / "IP-1" / "input").resolve())


def test_run_shows_how_right_it_was(tmp_path, capsys):
    """``run`` on a simulated site compares with the truth once the reduction is done: its last line,
    truth_comparison.json and the report's section. Checked against features.csv and truth.json
    directly; the error model's own tolerances: the mean within 4 σ_site, χ²/n against the full
    covariance within 1 ± 5 √(2/n), every attitude z within 4."""
    import csv
    import numpy as np
    o = tmp_path / "IP-1"
    main(["-q", "run", "IP-1", "--out", str(o)])
    out = capsys.readouterr().out
    assert "against the truth: mean radius" in out, out
    t = json.loads((o / "truth_comparison.json").read_text())
    truth = json.loads((o / "input" / "truth.json").read_text())
    rows = list(csv.DictReader((o / "features.csv").open()))
    est = np.array([float(r["radius_km"]) for r in rows])
    tru = np.array([truth["features"][r["feature_id"]]["radius_km"] for r in rows])
    assert t["mean_radius"]["error_m"] == pytest.approx((est.mean() - tru.mean()) * 1e3, abs=1e-6)
    assert t["features"]["radius_error_rms_m"] == pytest.approx(np.sqrt(np.mean(((est - tru) * 1e3) ** 2)), rel=1e-6)
    assert t["features"]["n"] == len(rows)
    assert abs(t["mean_radius"]["error_over_sigma"]) < 4
    assert abs(t["features"]["chi2_full_covariance"] - 1) < 5 * np.sqrt(2 / len(rows))
    for key, a in t["attitude"].items():
        seq, ang = key.rsplit(".", 1)
        assert a["truth_rad"] == truth["attitude"][seq][f"{ang}_rad"] and abs(a["z"]) < 4
    html = (o / "report.html").read_text()
    assert "Against the truth" in html and f"{t['mean_radius']['error_m']:+.1f} m" in html


def test_figure_command_rejects_bad_csv(tmp_path, capsys):
    f = tmp_path / "f.csv"
    f.write_text("feature_id,n_photos,lat_deg,lon_deg,radius_km,sigma_mean_m,x_km,y_km\n")
    with pytest.raises(SystemExit) as e:
        main(["figure", str(f), "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "missing columns ['z_km']" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_unknown_sample_site(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "IP-4", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "IP-4: no sample site" in err and "site-packages" not in err


def test_a_closed_pipe_is_not_a_traceback(tmp_path):
    """``lunarshape … | head -0``: the reader goes away before the summary is printed; the command
    stops quietly (exit 141, as a Unix tool killed by SIGPIPE), its outputs published."""
    p = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "simulate", "IP-5", "--out", str(tmp_path / "s")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait() in (0, 141) and "Traceback" not in err, err
    assert (tmp_path / "s" / "truth.json").is_file()
