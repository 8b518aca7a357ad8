"""Every sample site of Jones' Table I, reduced from its simulation with known truth.

Tolerances come from the issue and the error model: angles within 3 of their reported σ and within
2·10⁻⁴ rad; with exact times the site mean radius within 20 m and the per-feature errors consistent
with sigma_mean_m (χ²/n within 3 standard errors of 1); with times truncated to 0.1 s the site mean
within 3 σ of the site mean from the error model (SPEC "Error budget"), and Jones' time correction
must make both the site mean and the per-feature RMS better than without it.
"""
import numpy as np
import pytest

from pipeline.io.samples import sample_sites

from conftest import truth_radii

SITES = sample_sites()


def _angle_errors(red, truth):
    sig = red.attitude.sigma_rad()
    out = []
    for i, s in enumerate(red.sequences):
        for k, a in enumerate(("swing", "tilt", "roll")):
            if red.attitude.solved[i, k]:
                out.append((f"{s}.{a}", red.attitude.angles_rad[i, k] - truth["attitude"][s][f"{a}_rad"], sig[i, k]))
    return out


def _check_angles(red, truth):
    for name, err, sig in _angle_errors(red, truth):
        if name.endswith("roll"):
            assert abs(err) <= 3 * sig, (name, err, sig)
        else:
            assert abs(err) <= 3 * sig and abs(err) <= 2e-4, (name, err, sig)
    assert red.attitude.converged and len(red.attitude.history) <= 20


@pytest.mark.parametrize("site", SITES)
def test_exact_times(sites, site):
    red, truth = sites.reduction(site, exact=True), sites.truth(site, exact=True)
    _check_angles(red, truth)
    rt = truth_radii(red, truth)
    err_m = (red.radii.radius_km - rt) * 1e3
    assert abs(red.radii.radius_km.mean() - rt.mean()) * 1e3 <= 20.0
    n = err_m.size
    chi2 = np.mean((err_m / red.radii.sigma_mean_m) ** 2)
    assert abs(chi2 - 1.0) <= 3 * np.sqrt(2.0 / n), chi2
    full = red.radii.chi2(err_m) / n                           # with the correlations between features
    assert abs(full - 1.0) <= 3 * np.sqrt(2.0 / n), full
    assert np.mean(red.radii.sigma_mean_m < 45.0) > 0.5        # "most", as Jones found
    assert len(red.screened) == 0                              # clean data: nothing rejected


@pytest.mark.parametrize("site", SITES)
def test_truncated_times_with_time_correction(sites, site):
    red, truth = sites.reduction(site, exact=False), sites.truth(site, exact=False)
    assert red.summary["time_correction"]                      # on by default for truncated times
    _check_angles(red, truth)
    rt = truth_radii(red, truth)
    mean_err = (red.radii.radius_km.mean() - rt.mean()) * 1e3
    assert abs(mean_err) <= 3 * red.radii.sigma_site_mean_m, (mean_err, red.radii.sigma_site_mean_m)
    # per feature: most of sigma_mean_m is common to the site (the times the correction cannot
    # see, the attitude), realised once — Σ(err/σ)²/n ranges 0.12–1.33 over the sites; against
    # the full covariance the errors follow the model (measured 0.80–1.16)
    err_m = (red.radii.radius_km - rt) * 1e3
    full = red.radii.chi2(err_m) / err_m.size
    assert abs(full - 1.0) <= 3 * np.sqrt(2.0 / err_m.size), full
    # the exposure times themselves come closer to the truth
    t_true = np.array([truth["photos"][p]["time_true_s"] for p in red.photo_ids])
    before = red.geometry.time_s - t_true
    after = before + red.attitude.dt_s
    held = np.polyfit(red.geometry.position_km[:, 1], after, 1)   # the unobservable shift and scale
    resid = after - np.polyval(held, red.geometry.position_km[:, 1])
    assert np.std(resid) < 0.35 * np.std(before)


@pytest.mark.slow       # 12 more reductions (each site without the correction): make test-slow
def test_time_correction_improves_every_site(sites):
    tot_tc, tot_no = 0.0, 0.0
    for site in SITES:
        truth = sites.truth(site, exact=False)
        tc = sites.reduction(site, exact=False)
        no = sites.reduction(site, exact=False, time_correction=False)
        rt = truth_radii(tc, truth)
        rms_tc = np.sqrt(np.mean((tc.radii.radius_km - rt) ** 2))
        rt_no = truth_radii(no, truth)
        rms_no = np.sqrt(np.mean((no.radii.radius_km - rt_no) ** 2))
        assert rms_tc < 0.5 * rms_no, (site, rms_tc, rms_no)
        tot_tc += abs(tc.radii.radius_km.mean() - rt.mean())
        tot_no += abs(no.radii.radius_km.mean() - rt_no.mean())
    assert tot_tc < 0.6 * tot_no


def test_roll_recovered_on_side_lapping_sequences(sites):
    red = sites.reduction("IP-9.2", exact=False)      # roll vs truth (≤ 3σ) is checked in _check_angles
    assert red.attitude.solved[:, 2].all()
    sig = red.attitude.sigma_rad()[:, 2]
    assert np.all(sig < 3e-4)
    # sequence A's roll (2.9·10⁻³ rad) is found at many standard deviations
    assert red.attitude.angles_rad[0, 2] / sig[0] > 10


def test_side_lapping_sequence_is_the_next_revolution_as_table_two_places_it(sites):
    """IP-9.2 B: the datum orbit one revolution later, the Moon turned ω·P under it, centred
    0.66° west of A's datum (Table II). To first order the Moon's turn moves the track west by
    ω·P·ϱ (ϱ the distance from the polar axis), of which the part across A's track is about 12 km
    (57 km · sin 12°); B's track departs from parallel by 0.14 km over its length. Table II's B
    points are 0.27° south of its A points, which the recipe does not fit."""
    from pipeline.geometry.frames import latlon_radius
    from pipeline.moon import OMEGA_RAD_S
    from pipeline.geometry.orbit import period_s
    truth = sites.truth("IP-9.2", exact=True)
    st = {s: np.array([p["state_true"] for p in truth["photos"].values() if p["sequence"] == s]) for s in "AB"}
    a_mid, b_mid = st["A"][len(st["A"]) // 2], st["B"][len(st["B"]) // 2]
    up = a_mid[:3] / np.linalg.norm(a_mid[:3])
    along = a_mid[3:] - (a_mid[3:] @ up) * up
    across = np.cross(up, along / np.linalg.norm(along))
    east = np.cross([0.0, 0.0, 1.0], up)
    east /= np.linalg.norm(east)
    P, rho_km = period_s(a_mid), np.hypot(*a_mid[:2])
    west_shift_km = OMEGA_RAD_S * P * rho_km
    offset_km = (st["B"][:, :3] - a_mid[:3]) @ across
    assert np.all(np.abs(offset_km - (-west_shift_km * (east @ across))) < 0.3), offset_km
    assert np.all(np.abs(offset_km + 11.9) < 0.3)                   # 57 km · sin 12°
    (lat_a, lon_a, _), (lat_b, lon_b, _) = latlon_radius(a_mid[:3]), latlon_radius(b_mid[:3])
    assert lon_b - lon_a == pytest.approx(-0.66, abs=0.06)         # its middle photo, not the datum
    assert lat_b - lat_a == pytest.approx(-0.27, abs=0.05)
    # one period later, then back east by (ω·P − 0.66°) of ground at the eastward ground speed
    # (first order: the 20 s it adds is right to about 2 s)
    t = {s: [p["time_true_s"] for p in truth["photos"].values() if p["sequence"] == s] for s in "AB"}
    back_s = (OMEGA_RAD_S * P - np.radians(0.66)) * rho_km / (a_mid[3:] @ east)
    assert np.median(t["B"]) - np.median(t["A"]) == pytest.approx(P + back_s, abs=3.0)


def test_roll_not_solved_on_single_sequences(sites):
    red = sites.reduction("IP-5", exact=True)
    assert not red.attitude.solved[:, 2].any()
    from pipeline.commands.site_outputs import attitude_document
    doc = attitude_document(red)
    assert doc["sequences"]["A"]["roll_rad"] is None and doc["sequences"]["A"]["sigma_roll_rad"] is None


def test_radius_covariance_in_low_rank_form_is_the_dense_one(sites):
    """FeatureRadii keeps its covariance as D + U Q Uᵀ: its marginal σ, site σ and χ² (Woodbury)
    against the dense matrix built from the same parts."""
    r = sites.reduction("IP-5", exact=False).radii
    S = np.diag(r.sigma_independent_m ** 2) + r.common_m @ r.common_q @ r.common_m.T
    np.testing.assert_allclose(np.sqrt(np.diag(S)), r.sigma_mean_m, rtol=1e-9)
    np.testing.assert_allclose(np.sqrt(S.mean()), r.sigma_site_mean_m, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(S) > 0)
    e = np.random.default_rng(3).normal(0, 20, r.sigma_mean_m.size)
    assert r.chi2(e) == pytest.approx(float(e @ np.linalg.solve(S, e)), rel=1e-8)


def _readings(d):
    import csv
    with open(d / "measurements.csv", newline="") as f:
        return {(r["feature_id"], r["photo_id"]): (float(r["a_mm"]), float(r["b_mm"])) for r in csv.DictReader(f)}


def test_a_drifting_attitude_moves_the_readings_by_f_times_the_angle_turned(tmp_path):
    """SimOptions' attitude drift (for studies of Jones' fixed attitude, bench/jones_offset.py): a
    tilt rate turns the camera about its a axis by rate·Δt. A feature is picked at the same film
    point of its first photograph in both simulations (so on a different ground point); on every
    other photograph its reading moves along b by +f·rate·(t − t_picked) to first order (f = 80 mm;
    the second-order factor 1 + b²/f² is at most 1.17 at the format's ends, so the median ratio is
    tested to 5 %; the ground points differ, so their relief parallax spreads the ratio 0.8–1.3) and
    along a by nothing beyond the second order; a roll offset enters the truth."""
    import json
    from pipeline.synthetic.simulate import SimOptions, simulate
    rate = 2e-5   # rad/s
    base = simulate("IP-5", tmp_path / "fixed", SimOptions(seed=3, pointing_m=0.0, truncate_times=False))
    drift = simulate("IP-5", tmp_path / "drift", SimOptions(seed=3, pointing_m=0.0, truncate_times=False,
                                                            attitude_rate_rad_s=(0.0, rate, 0.0)))
    truth = json.loads((drift / "truth.json").read_text())
    assert truth["attitude_rate_rad_s"] == [0.0, rate, 0.0]
    assert "attitude_rate_rad_s" not in json.loads((base / "truth.json").read_text())
    t = {p: v["time_true_s"] for p, v in truth["photos"].items()}
    picked = {f: v["picked_on"] for f, v in truth["features"].items()}
    r0, r1 = _readings(base), _readings(drift)
    keys = [k for k in r0 if k in r1]
    dt = np.array([t[p] - t[picked[f]] for f, p in keys])
    da = np.array([r1[k][0] - r0[k][0] for k in keys])
    db = np.array([r1[k][1] - r0[k][1] for k in keys])
    on_own = dt == 0
    assert on_own.sum() > 100 and np.all(np.abs(db[on_own]) < 1e-9) and np.all(np.abs(da[on_own]) < 1e-9)
    ratio = db[~on_own] / (80.0 * rate * dt[~on_own])
    assert abs(np.median(ratio) - 1.0) < 0.05, np.median(ratio)
    assert np.median(np.abs(da[~on_own])) < 0.1 * np.median(np.abs(db[~on_own]))
    # an offset enters the truth's attitude and the geometry: a roll of δ turns every ray picking a
    # feature sideways, so the features lie H·δ (to first order; H ≈ 53 km over IP-5) across the track
    # from where the fixed camera picked them (the relief moves them by its slope times that: 10 %)
    off = simulate("IP-5", tmp_path / "off", SimOptions(seed=3, pointing_m=0.0, truncate_times=False,
                                                        attitude_offset_rad=(0.0, 0.0, 1e-3)))
    t_off = json.loads((off / "truth.json").read_text())
    t_base = json.loads((base / "truth.json").read_text())
    assert t_off["attitude"]["A"]["roll_rad"] == 1e-3
    xyz = lambda t: np.array([[v["x_km"], v["y_km"], v["z_km"]] for v in t["features"].values()])
    moved_m = np.linalg.norm(xyz(t_off) - xyz(t_base), axis=1) * 1e3
    h_km = np.mean([np.linalg.norm(p["state_true"][:3]) for p in t_base["photos"].values()]) - t_base["mean_radius_km"]
    assert abs(np.median(moved_m) - h_km * 1e-3 * 1e3) < 0.1 * h_km, (np.median(moved_m), h_km)
    from pipeline.errors import InputError
    from pipeline.synthetic.render import render_site
    with pytest.raises(InputError, match="attitude_rate_rad_s"):
        render_site(drift)
