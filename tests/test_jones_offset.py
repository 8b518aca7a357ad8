"""The study of Jones' 0.3 km (bench/jones_offset.py): its changes of the reduction's inputs move the
site-mean radius as first-order theory says, and its small solvers are exact.

Theory (stations at height H over the features, radius R_s, Jones' reduction): a focal length
used δf too long puts every feature deeper by (δf/f)·H, linear in H, so the site mean by
(δf/f)·H̄; an orbit δr higher scales the rays' geometry about the Moon's centre, lifting the
features by (1 − H/R_s)·δr; a clock δt late moves every station along the orbit by v·δt, which
lifts it by its radial velocity ṙ·δt (+ ½ r̈ δt², 0.3 m at 1 s); a tilt drifting at ω turns
photographs a base B apart by ωB/v, a parallax error f·ωB/v against the parallax f·B/H: the
feature H²ω/v deeper. Tolerances: 1 % where the theory is exact to first order (the second order
is δf/f = 0.1 %, δr/R = 6·10⁻⁵), 5 % for the clock (ṙ varies along the sequence), 10 % for the
drift (the features are intersected from many bases, the first-order theory from one: 3 % found).
"""
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate

spec = importlib.util.spec_from_file_location("jones_offset", Path(__file__).parents[1] / "bench" / "jones_offset.py")
jo = importlib.util.module_from_spec(spec)
spec.loader.exec_module(jo)


def _mean_error_m(d):
    truth = json.loads((d / "truth.json").read_text())
    red = reduce_site(d, ReduceOptions(charts=False, progress=False))
    rt = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
    return float((red.radii.radius_km - rt).mean() * 1e3), red, truth


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = simulate("IP-5", tmp_path_factory.mktemp("jo") / "base", SimOptions(seed=1, pointing_m=0.0, truncate_times=False))
    return d, _mean_error_m(d)


def _edited(base, tmp_path, edit, magnitude):
    d = tmp_path / "edited"
    shutil.copytree(base[0], d)
    edit(d, magnitude)
    return _mean_error_m(d)[0] - base[1][0]


def _heights_km(truth):
    r_s = np.mean([np.linalg.norm(p["state_true"][:3]) for p in truth["photos"].values()])
    return r_s - truth["mean_radius_km"], r_s


def test_a_focal_length_used_too_long_lowers_the_site_by_df_over_f_times_h(base, tmp_path):
    red, truth = base[1][1], base[1][2]
    h_km, _ = _heights_km(truth)
    change = _edited(base, tmp_path, jo.focal_off, 0.1)
    expected = -0.1 / red.site.camera.focal_mm * h_km * 1e3
    assert abs(change - expected) < 0.01 * abs(expected), (change, expected)


def test_an_orbit_too_high_raises_the_site_by_one_less_h_over_r(base, tmp_path):
    h_km, r_s = _heights_km(base[1][2])
    change = _edited(base, tmp_path, jo.orbit_radius_off, 0.1)
    expected = (1 - h_km / r_s) * 100.0
    assert abs(change - expected) < 0.01 * expected, (change, expected)


def test_a_late_clock_lifts_the_site_by_the_radial_velocity(base, tmp_path):
    """ṙ runs from −53 to −21 m/s along IP-5's sequence: the prediction is its mean over the
    readings; which stations make each feature's height moves the site's by a few per cent (5 %)."""
    truth = base[1][2]
    n = {}
    for r in jo._rows(base[0] / "measurements.csv", jo.MEASUREMENT_COLUMNS):
        n[r["photo_id"]] = n.get(r["photo_id"], 0) + 1
    st = np.array([truth["photos"][p]["state_true"] for p in n])
    rdot = np.einsum("ij,ij->i", st[:, :3], st[:, 3:]) / np.linalg.norm(st[:, :3], axis=1) * 1e3
    expected = np.average(rdot, weights=list(n.values()))
    change = _edited(base, tmp_path, jo.clock_off, 1.0)
    assert abs(change - expected) < 0.05 * abs(expected), (change, expected)


def test_an_image_scale_raises_the_site_as_a_focal_length_too_short(base, tmp_path):
    """Scaling the readings by 1 + ε about the principal point is, to the rays, the focal length
    divided by 1 + ε (the same rays to the second order of ε = 10⁻³)."""
    up = _edited(base, tmp_path, jo.image_scale_off, 1e-3)
    shutil.rmtree(tmp_path / "edited")
    f = base[1][1].site.camera.focal_mm
    short = _edited(base, tmp_path, jo.focal_off, f / (1 + 1e-3) - f)
    assert abs(up - short) < 0.01 * abs(short), (up, short)


def test_jones_magnification_scales_only_what_the_comparator_measured(base, tmp_path):
    """As Jones applied it, the factor scales a from the 44th sawtooth (a nearly uniform shift
    across the track, which moves no height) and b only within its 2.06 mm edge-data unit: the
    parallax it changes is a few per cent of the image scale's, so the site mean moves by less
    than a tenth as much."""
    jones = _edited(base, tmp_path, jo.magnification_off, 1e-3)
    shutil.rmtree(tmp_path / "edited")
    iso = _edited(base, tmp_path, jo.image_scale_off, 1e-3)
    assert abs(jones) < 0.1 * abs(iso), (jones, iso)
    d = tmp_path / "m"
    shutil.copytree(base[0], d)
    jo.magnification_off(d, 1e-3)
    def ab(site_dir):
        rows = jo._rows(site_dir / "measurements.csv", jo.MEASUREMENT_COLUMNS)
        return np.array([[float(r["a_mm"]), float(r["b_mm"])] for r in rows]).T
    (a0, b0), (a1, b1) = ab(base[0]), ab(d)
    assert np.allclose(a1 - a0, 1e-3 * (a0 - 27.519), atol=1e-12)      # the 44th sawtooth's a
    assert np.all((b1 - b0 >= -1e-12) & (b1 - b0 <= 1e-3 * 2.06 + 1e-12))


def test_distortion_left_in_scales_the_reductions_correction(base, tmp_path):
    full = base[1][1].summary["max_distortion_correction_um"]
    for fraction, left in ((1.0, 0.0), (0.5, 0.5)):
        d = tmp_path / f"d{fraction}"
        shutil.copytree(base[0], d)
        jo.distortion_left(d, fraction)
        red = reduce_site(d, ReduceOptions(charts=False, progress=False, max_chi2=np.inf))
        assert red.summary["max_distortion_correction_um"] == pytest.approx(left * full, rel=1e-6, abs=1e-9)


def test_a_drifting_tilt_lowers_the_site_by_h_squared_omega_over_v(base, tmp_path):
    truth = base[1][2]
    h_km, _ = _heights_km(truth)
    v_km_s = np.mean([np.linalg.norm(p["state_true"][3:]) for p in truth["photos"].values()])   # B = v·Δt
    omega = jo.DEG_PER_H * 10
    d = simulate("IP-5", tmp_path / "drift", SimOptions(seed=1, pointing_m=0.0, truncate_times=False,
                                                        attitude_rate_rad_s=(0.0, omega, 0.0)))
    change = _mean_error_m(d)[0] - base[1][0]
    expected = -(h_km ** 2) * omega / v_km_s * 1e3
    assert abs(change - expected) < 0.1 * abs(expected), (change, expected)


@pytest.mark.parametrize("slope, curvature, target, expected", [
    (-66.0, 0.0, -309.0, 309.0 / 66.0),       # linear
    (10.0, 1.0, 0.0, 0.0),                    # target 0: the root at zero, not at −10
    (0.0, -2.0, -8.0, 2.0),                   # quadratic alone: ±2, the first root nearest zero
    (0.0, 2.0, -8.0, np.nan),                 # no real root
    (0.0, 0.0, -8.0, np.nan),                 # no effect at all
])
def test_the_needed_magnitude_is_the_root_nearest_zero(slope, curvature, target, expected):
    got = jo.needed_magnitude(slope, curvature, target)
    if np.isnan(expected):
        assert np.isnan(got)
    else:
        assert abs(abs(got) - expected) < 1e-9 and slope * got + curvature * got ** 2 == pytest.approx(target)


def test_table_ii_against_lola_is_jones_offset():
    """The 14 points of Table II against LDEM_4: the −309 m the study explains (issue 31)."""
    t2 = jo.table_ii()
    d = np.array([r[2] for r in t2])
    v = np.array([r[3] for r in t2])
    assert len(t2) == 14 and round(d.mean()) == -309 and round(v.mean()) == 45
