"""``lunarshape adjust --simulate``: a simulated Apollo 15-like strip adjusted with Light's constraints
(orbit, altimeter, stellar camera). Every case's errors against the truth within their stated σ,
σ₀ ≈ 1, and the constraints together determining the orbit's radius better than tracking alone."""
import json

import pytest

from pipeline import cli
from pipeline.io import SAMPLES

SAMPLE = SAMPLES / "adjust" / "apollo15-strip.toml"


def _run(argv, capsys):
    try:
        cli.main(["-q"] + [str(a) for a in argv])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr()


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("adjust")
    cfg = root / "strip.toml"
    cfg.write_text(SAMPLE.read_text().replace("frames = 60", "frames = 40"))
    cli.main(["-q", "adjust", "--simulate", str(cfg), "--out", str(root / "out")])
    return json.loads((root / "out" / "adjust.json").read_text())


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
])
def test_bad_config_is_named_and_nothing_written(tmp_path, capsys, edit, key):
    text = SAMPLE.read_text()
    assert edit[0] in text
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text.replace(edit[0], edit[1]))
    code, out = _run(["adjust", "--simulate", cfg, "--out", tmp_path / "o"], capsys)
    assert code == 2 and str(cfg) in out.err and key in out.err and "Traceback" not in out.err
    assert not (tmp_path / "o").exists()
