import copy

from pipeline.commands.regression_sites import compare

ACCEPTED = {
    "seed": 1,
    "sites": {"IP-5": {"truth_mean_radius_km": 1736.61, "mean_radius_km": 1736.600, "sigma_m": 18.0,
                       "n_features": 269}},
    "all_sites": {"mean_radius_km": 1736.3, "sigma_mean_m": 20.0, "ellipse_a_km": 1736.9,
                  "sigma_ellipse_a_km": 0.05, "ellipse_b_km": 1734.0, "sigma_ellipse_b_km": 0.5},
}


def test_unchanged_passes():
    lines, failures = compare(copy.deepcopy(ACCEPTED), ACCEPTED)
    assert failures == [] and len(lines) == 4


def test_change_within_sigma_passes():
    cur = copy.deepcopy(ACCEPTED)
    cur["sites"]["IP-5"]["mean_radius_km"] += 0.0179
    assert compare(cur, ACCEPTED)[1] == []


def test_change_beyond_sigma_fails():
    cur = copy.deepcopy(ACCEPTED)
    cur["sites"]["IP-5"]["mean_radius_km"] += 0.0181
    failures = compare(cur, ACCEPTED)[1]
    assert len(failures) == 1 and "IP-5" in failures[0] and "+18.10 m" in failures[0]


def test_all_site_figure_change_fails():
    cur = copy.deepcopy(ACCEPTED)
    cur["all_sites"]["ellipse_a_km"] -= 0.06
    failures = compare(cur, ACCEPTED)[1]
    assert len(failures) == 1 and "ellipse_a_km" in failures[0]


def test_missing_site_fails():
    cur = copy.deepcopy(ACCEPTED)
    cur["sites"]["IP-7"] = dict(cur["sites"]["IP-5"])
    assert any("IP-7" in f for f in compare(cur, ACCEPTED)[1])
