"""Calibration report (Kenefick 1971 eqs. 14–16), the precision simulator and ``lunarshape calibrate``."""
import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.bundle.calibration import balanced, decentering, report
from pipeline.synthetic.config import read_design
from pipeline.synthetic.precision import precision, weak_parameters, weak_quantities
from pipeline.errors import InputError

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "samples" / "calibrate"


class _Done:
    def __init__(self, code, out, err):
        self.returncode, self.stdout, self.stderr = code, out, err


def _run(*args, capsys=None):
    """``lunarshape ARGS`` in this process (the CLI's exit code and its output)."""
    from pipeline.cli import main
    code = 0
    try:
        main(["-q", *map(str, args)])
    except SystemExit as e:
        code = e.code
    cap = capsys.readouterr()
    return _Done(code, cap.out, cap.err)


def test_balanced_distortion_reproduces_kenefick_table_2():
    """Table 1's k₀′, k₁′ in our definitions give Table 2's δ′(r) to its 1 µm rounding."""
    k0b, k1b = -0.14065e-1, 0.15614e-4
    K0 = k0b / (1 - k0b)                    # k₀′ = K(r₀)/(1 + K(r₀))
    k1 = -k1b * (1 + K0)                    # k₁′ = −k₁/(1 + K(r₀))
    assert abs(k0b * 30 + k1b * 30 ** 3) < 0.5e-3   # the rounded constants balance at r₀ = 30 mm
    inner = np.array([0, 0, 500.0, k1, 0, 0, 0, 0])
    r = np.array([0, 5, 10, 15, 20, 25, 30, 35, 39.0])
    _, _, delta, _ = balanced(inner, 30.0, r)
    np.testing.assert_allclose(delta * 1e3, [0, -68, -125, -158, -156, -108, 0, 177, 378], atol=1.0)


def test_balanced_gradients_fd():
    inner = np.array([0.01, -0.02, 80.0, -3e-6, 2e-9, -1e-12, 2e-6, 1e-6])
    c, gc, d, gd = balanced(inner, 30.0, [10.0, 38.9])
    steps = np.array([1e-6, 1e-6, 1e-5, 1e-10, 1e-13, 1e-16, 1e-9, 1e-9])
    for k in range(8):
        ip, im = inner.copy(), inner.copy()
        ip[k] += steps[k]
        im[k] -= steps[k]
        cp, _, dp, _ = balanced(ip, 30.0, [10.0, 38.9])
        cm, _, dm, _ = balanced(im, 30.0, [10.0, 38.9])
        assert gc[k] == pytest.approx((cp - cm) / (2 * steps[k]), rel=1e-5, abs=1e-9)
        np.testing.assert_allclose(gd[:, k], (dp - dm) / (2 * steps[k]), rtol=1e-5, atol=1e-9)
    _, _, d0, _ = balanced(inner, 30.0, [30.0])
    assert abs(d0[0]) < 1e-15


def test_decentering_profile_phase_and_sigma_by_sampling():
    p = np.array([3e-6, -4e-6])
    C = np.zeros((8, 8))
    C[6:, 6:] = [[0.25e-12, 0.05e-12], [0.05e-12, 0.16e-12]]
    P, sP, phi0, sphi = decentering(np.r_[np.zeros(6), p], C, [30.0])
    assert P[0] == pytest.approx(5e-6 * 900)
    assert phi0 == pytest.approx(np.arctan2(-3e-6, -4e-6))
    rng = np.random.default_rng(0)
    s = rng.multivariate_normal(p, C[6:, 6:], 200_000)
    mags = np.hypot(s[:, 0], s[:, 1]) * 900
    ph = np.arctan2(-s[:, 0], s[:, 1])
    assert sP[0] == pytest.approx(np.std(mags), rel=0.03)          # linear propagation, |p| ≫ σ
    assert sphi == pytest.approx(np.std(np.angle(np.exp(1j * (ph - phi0)))), rel=0.05)


def test_report_tables_and_definitions():
    inner = np.array([0, 0, 500.0, -1.56e-5, 0, 0, 3.6e-7, 3.0e-6])
    cov = np.diag([0, 0, 2.0, 1.7e-13, 0, 0, 1.3e-11, 9e-12])
    rep = report(inner, cov, 30.0, np.arange(0, 40, 5.0), 38.9)
    assert [row["r_mm"] for row in rep["table"]] == list(np.arange(0, 40, 5.0))
    assert rep["table"][6]["delta_um"] == pytest.approx(0, abs=1e-9)
    assert rep["c_balanced_mm"]["value"] == pytest.approx(500.0 / (1 - 1.56e-5 * 900))
    assert "balancing" in rep["definitions"] and "calibrated_focal_length" in rep["definitions"]


def test_apollo14_geometry_reports_principal_point_weak():
    d = read_design(SAMPLES / "apollo14-hasselblad-500mm.toml")
    sig, res, _ = precision(d)
    assert {"xp", "yp"} <= set(res.weak)
    # weak, yet measured: their σ is the cofactor's, large, never a silent null (issue 31)
    sd = np.sqrt(np.diag(res.inner_cofactor)) * 1e3
    assert sig["xp"] == pytest.approx(sd[0], rel=1e-9) and sig["yp"] == pytest.approx(sd[1], rel=1e-9)
    assert sig["xp"] > 100 and sig["yp"] > 100
    assert weak_quantities(res) == {"xp": ["xp"], "yp": ["yp"]}
    wp = weak_parameters(res)
    assert wp["xp"]["R"] > 0.99999 and wp["xp"]["sigma_um"] == pytest.approx(sig["xp"])
    assert sig["P_corner"] is not None
    assert any("different κ" in d["advice"] for d in res.weak_details)


def test_kenefick_500mm_design_gives_the_weak_principal_point_its_sigma():
    """Kenefick's convergent design with a 500 mm lens (one κ step of 90°): x_p and y_p are weak
    (R > 0.99999) and keep their σ — an independent reproduction of the design puts them at 1.05 and
    1.09 mm (issue 31); the block's random points move it by a few per cent: 10 % allowed."""
    d = read_design(SAMPLES / "kenefick-hasselblad-500mm.toml")
    sig, res, _ = precision(d)
    assert {"xp", "yp"} <= set(res.weak)
    assert sig["xp"] == pytest.approx(1050.0, rel=0.10) and sig["yp"] == pytest.approx(1090.0, rel=0.10)


def test_kenefick_80mm_design_recovers_principal_point():
    d = read_design(SAMPLES / "kenefick-hasselblad-80mm.toml")
    sig, res, _ = precision(d)
    assert res.weak == []
    assert all(v is not None and 0 < v < 100 for v in sig.values())
    # κ steps are what recover x_p: the same design at one κ is 4× worse or weak
    d.kappa_step_deg = 0.0
    sig0, res0, _ = precision(d)
    assert "xp" in res0.weak or sig0["xp"] > 4 * sig["xp"]


def test_calibrate_simulate_cli(tmp_path, capsys):
    out = tmp_path / "a14"
    # a sample design by name: works after pip install, where samples/ is package data
    r = _run("calibrate", "--simulate", "apollo14-hasselblad-500mm", "--out", out, capsys=capsys)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "precision.json").read_text())
    assert set(doc["sigma_um"]) == {"xp", "yp", "c_balanced", "delta_balanced_corner", "P_corner"}
    assert doc["sigma_um"]["xp"] > 100 and "xp" in doc["weak"] and doc["weak_quantities"]["xp"] == ["xp"]
    assert doc["weak_parameters"]["xp"]["R"] > 0.99999
    assert "xp weak (σ" in r.stdout
    assert doc["montecarlo"]["trials"] == 0
    assert (out / "precision_profile.csv").exists()
    # the design's block as files, which calibrate reads: a newcomer's first calibration
    r = _run("calibrate", str(out / "block"), "--out", tmp_path / "cal", capsys=capsys)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "cal" / "calibration.json").read_text())["n_readings"] > 100
    r = _run("calibrate", "--simulate", "apollo-99", "--out", tmp_path / "x", capsys=capsys)
    assert r.returncode == 2 and "apollo-99" in r.stderr and "kenefick-hasselblad-80mm" in r.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("edit, key", [
    (("focal_mm = 500.0", "focal_mm = -5.0"), "camera.focal_mm"),
    (('free = ["xp", "yp", "c", "k1", "p1", "p2"]', 'free = ["xp", "q9"]'), "camera.free"),
    (("passes = 3", "passes = 2.5"), "orbit.passes"),
    (('kind = "minimal"', 'kind = "loose"'), "datum.kind"),
    (("sigma_image_um = 15.0", "sigma_image_um = \"15\""), "errors.sigma_image_um"),
    (("[points]\ncount = 170\n", "[points]\n"), "points.count"),
    (("altitude_km = 108.5", "altitude_km = [108.5"), "not valid TOML"),
    (("passes = 3", "passes = 3\ncross_trak_km = 2.0"), "orbit.cross_trak_km"),   # misspelt: refused, not ignored
])
def test_bad_config_is_named_and_nothing_written(tmp_path, capsys, edit, key):
    text = (SAMPLES / "apollo14-hasselblad-500mm.toml").read_text()
    assert edit[0] in text
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text.replace(edit[0], edit[1]))
    out = tmp_path / "out"
    r = _run("calibrate", "--simulate", cfg, "--out", out, capsys=capsys)
    assert r.returncode == 2
    assert str(cfg) in r.stderr and key in r.stderr
    assert not out.exists()
    with pytest.raises(InputError):
        read_design(cfg)


def test_near_vertical_geometry_names_focal_length_and_principal_point():
    """Kenefick eqs. 10–11: near-vertical photographs (tilts of 1°) of flat ground cannot separate c from
    the flying height nor x_p, y_p from the stations; the diagnosis names them and says what to do."""
    from pipeline.bundle.block import Block, free_set
    from pipeline.synthetic.precision import project
    from pipeline.bundle.solver import Options, adjust
    rng = np.random.default_rng(3)
    X, Y = np.meshgrid(np.arange(6) * 9.0, np.arange(2) * 20.0)       # two strips, 60 % overlap, 50 km up
    m = X.size
    ext = np.c_[rng.normal(0, 0.02, (m, 2)), np.zeros(m), X.ravel(), Y.ravel(), np.full(m, 50.0)]
    pts = np.c_[rng.uniform(-10, 55, 400), rng.uniform(-10, 30, 400), np.zeros(400)]
    inner = np.array([0, 0, 80.0, 0, 0, 0, 0, 0])
    photo, point = np.repeat(np.arange(m), 400), np.tile(np.arange(400), m)
    xy, _ = project(inner, ext, pts, photo, point)
    ok = (np.abs(xy) < 27.5).all(1)
    b = Block(photo[ok], point[ok], xy[ok], 0.01, inner, ext, pts, inner_free=free_set(["xp", "yp", "c", "k1", "p1", "p2"]))
    res = adjust(b, Options(max_iterations=0))
    assert {"c", "xp", "yp"} <= set(res.weak)
    assert "k1" not in res.weak
    advice = " ".join(x["advice"] for x in res.weak_details)
    assert "converge" in advice and "Z^c" in advice
