"""The study of Jones' 0.3 km (bench/jones_offset.py): its changes of the reduction's inputs move the
site-mean radius as first-order theory says, and its small solvers are exact.

Theory (a site at height H over the ground, Jones' reduction): a focal length used δf too long
puts every feature deeper by (δf/f)·H; an orbit δr higher lifts every feature by δr (to the base's
small change); a clock δt late moves every station along the orbit by v·δt, which lifts it by the
radial velocity ṙ·δt. Tolerances: 10 % (the features' heights spread about H by ±3 km and the
second-order terms), 15 % for the clock (the sequence's stations do not share one ṙ).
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


def test_a_focal_length_used_too_long_lowers_the_site_by_df_over_f_times_h(base, tmp_path):
    red, truth = base[1][1], base[1][2]
    h_km = np.mean([np.linalg.norm(p["state_true"][:3]) for p in truth["photos"].values()]) - truth["mean_radius_km"]
    change = _edited(base, tmp_path, jo.focal_off, 0.1)
    expected = -0.1 / red.site.camera.focal_mm * h_km * 1e3
    assert abs(change - expected) < 0.1 * abs(expected), (change, expected)


def test_an_orbit_too_high_raises_the_site_as_much(base, tmp_path):
    change = _edited(base, tmp_path, jo.orbit_radius_off, 0.1)
    assert abs(change - 100.0) < 10.0, change


def test_a_late_clock_lifts_the_site_by_the_radial_velocity(base, tmp_path):
    red = base[1][1]
    r, v = np.asarray(red.site.datum_position_km), np.asarray(red.site.datum_velocity_km_s)
    rdot_m_s = r @ v / np.linalg.norm(r) * 1e3
    change = _edited(base, tmp_path, jo.clock_off, 1.0)
    assert abs(change - rdot_m_s) < 0.15 * abs(rdot_m_s), (change, rdot_m_s)


def test_readings_scaled_up_raise_the_site_as_a_focal_length_too_short(base, tmp_path):
    """Scaling the readings by 1 + ε is, to the rays, the focal length divided by 1 + ε."""
    up = _edited(base, tmp_path, jo.magnification_off, 1e-3)
    shutil.rmtree(tmp_path / "edited")
    f = base[1][1].site.camera.focal_mm
    short = _edited(base, tmp_path, jo.focal_off, f / (1 + 1e-3) - f)
    assert abs(up - short) < 0.02 * abs(short), (up, short)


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
