"""The measuring's consistency check (pipeline.measuring.closure.closure / screen) on simulated readings.

Readings are the true projections of a simulated site's features (true stations and attitude,
lens distortion applied) plus Gaussian noise of known σ; the check runs with the geometry the
measuring has — the recorded states, and a start attitude of zero (IP-7's is 0.02 rad of swing and
0.03 of tilt) or the true one with truncated times."""
import csv

import numpy as np
import pytest

from pipeline.geometry.camera import rotation
from pipeline.io.site import read_site, read_states
from pipeline.measuring.measure import Feature, Reading
from pipeline.measuring.closure import chi2_2_bound, closure, screen
from pipeline.geometry.site_geometry import SiteGeometry, _exp_so3, photo_corrections, reading_jacobians

SIGMA_MM = 0.002          # 2 µm, the matching's σ at ¼ scale


def _site_readings(sites, name, exact, seed=3):
    d = sites.site_dir(name, exact=exact)
    site, truth = read_site(d), sites.truth(name, exact=exact)
    states = read_states(d / "states.csv", site)
    seq = {p: s for s, ps in site.sequences.items() for p in ps}
    att = {s: tuple(truth["attitude"][s][k] for k in ("swing_rad", "tilt_rad", "roll_rad")) for s in site.sequences}
    geom0 = SiteGeometry.of(site, states, att)
    true = SiteGeometry(geom0.M, {p: np.array(truth["photos"][p]["state_true"][:3]) for p in seq},
                        {p: rotation(*att[seq[p]]) for p in seq}, site.camera, geom0.velocities_km_s)
    on = {}
    with open(d / "measurements.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            on.setdefault(r["feature_id"], []).append(r["photo_id"])
    rng = np.random.default_rng(seed)
    feats = []
    for fid, photos in on.items():
        tf = truth["features"][fid]
        X = np.array([tf["x_km"], tf["y_km"], tf["z_km"]])
        f = Feature(fid, tf["picked_on"], 0, np.zeros(2), X * (1 + 1e-4))   # a start point 170 m off
        for p in photos:
            a, b, ahead = true.project(p, X[None])
            ref = p == f.ref_photo
            s = SIGMA_MM / 4 if ref else SIGMA_MM
            ab = np.array([a[0], b[0]]) + rng.normal(0, s, 2)
            f.readings[p] = Reading(0, np.zeros(2), ab, np.eye(2) * s * s, s, "reference" if ref else "accepted")
        feats.append(f)
    _site_readings.true_geometry = true
    return site, states, att, feats


def test_exp_so3_is_a_rotation_and_its_small_angle_limit():
    for w in ([0.0, 0.0, 0.0], [1e-9, -2e-9, 0.0], [0.03, -0.02, 0.01], [0.0, 0.0, np.pi / 2]):
        R = _exp_so3(w)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    # a turn about the optical axis by θ turns the photograph by θ: (a, b) → R_z(θ)·(a, b)
    assert np.allclose(_exp_so3([0, 0, np.pi / 2]) @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-15)
    w = np.array([2e-6, -1e-6, 3e-6])
    assert np.allclose(_exp_so3(w), np.eye(3) + np.cross(w, np.eye(3)).T, atol=1e-11)   # I + [w]×


def test_a_corrected_camera_moves_the_image_as_the_rotation_says(sites):
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    geom = SiteGeometry.of(site, states, att)
    p = site.sequences["A"][3]
    X = np.array([f.X_km for f in feats if p in f.readings])
    a0, b0, _ = geom.project(p, X)
    # a turn of the camera frame by +ε about its z axis turns the object's image by −ε
    a1, b1, _ = geom.corrected(rotvec_rad={p: np.array([0.0, 0.0, 1e-4])}).project(p, X)
    assert np.allclose(a1 - a0, 1e-4 * b0, atol=2e-6) and np.allclose(b1 - b0, -1e-4 * a0, atol=2e-6)
    # a time step moves the station along its velocity: dt·v
    g = geom.corrected(dt_s={p: 0.05})
    assert np.allclose(g.stations_km[p] - geom.stations_km[p], 0.05 * geom.velocities_km_s[p])
    assert g.rotations[p] is geom.rotations[p]


@pytest.mark.parametrize("name", ["IP-7", "IP-5"])
def test_screening_from_a_zero_start_attitude(sites, name):
    """The first pass: start attitude zero, recorded (truncated) times. Each photograph's
    rotation is solved with the ground points, so the attitude error is not taken for blunders."""
    site, states, att, feats = _site_readings(sites, name, exact=False)
    geom = SiteGeometry.of(site, states, {s: (0.0, 0.0, 0.0) for s in site.sequences})
    rng = np.random.default_rng(11)
    cand = [(f, p) for f in feats for p, r in f.readings.items() if r.status == "accepted" and len(f.readings) >= 4]
    bad = [cand[i] for i in rng.choice(len(cand), len(cand) // 20, replace=False)]
    for f, p in bad:                  # 5 % of the readings displaced by 10–50σ
        d = rng.normal(size=2)
        f.readings[p].ab_mm = f.readings[p].ab_mm + d / np.linalg.norm(d) * rng.uniform(10, 50) * SIGMA_MM
    screen(geom, feats, robust=True, pass_no=1)
    bad_set = {(f.fid, p) for f, p in bad}
    rejected = {(f.fid, p) for f in feats for p, r in f.readings.items() if r.status == "rejected"}
    clean = sum(1 for f, p in cand if (f.fid, p) not in bad_set)
    assert len(rejected & bad_set) >= 0.95 * len(bad_set)
    assert len(rejected - bad_set) <= 0.02 * clean


def test_closure_statistics_follow_chi2_with_the_attitude_known(sites):
    """After the first attitude (here the true one), truncated times: each photograph's time step
    and rotation solved, the clean readings' 2-D statistics have χ²₂'s mean (2) and tail."""
    site, states, att, feats = _site_readings(sites, "IP-5", exact=False)
    geom = SiteGeometry.of(site, states, att)
    res = closure(geom, feats)
    T = np.array([t for f, pids, ts, *_ in res for p, t in zip(pids, ts) if p != f.ref_photo])
    # the per-photograph corrections take a few degrees of freedom: the mean a little below 2
    assert 1.5 < T.mean() < 2.3, T.mean()
    assert np.mean(T > chi2_2_bound(0.001)) < 0.005
    assert np.mean(T > chi2_2_bound(0.01)) < 0.02


@pytest.mark.parametrize("alpha", [0.1, 0.01, 0.001, 1e-6])
def test_chi2_2_bound_is_scipys_quantile(alpha):
    from scipy.stats import chi2
    assert chi2_2_bound(alpha) == pytest.approx(chi2.isf(alpha, 2), rel=1e-12)


@pytest.mark.parametrize("alpha", [0.0, -0.0, 1.0, -0.01, 1.5, float("nan"), float("inf")])
def test_chi2_2_bound_refuses_what_is_no_significance_level(alpha):
    with pytest.raises(ValueError):
        chi2_2_bound(alpha)


def test_reading_jacobians_against_finite_differences(sites):
    site, states, att, feats = _site_readings(sites, "IP-7", exact=True)
    geom = SiteGeometry.of(site, states, att)
    pairs = [(p, f.X_km) for f in feats[:40] for p in f.readings]
    pids, X = [p for p, _ in pairs], np.array([x for _, x in pairs])
    ab, J_X, J_w, J_t = reading_jacobians(geom, pids, X)
    h = 1e-4                                       # km; rad 1e-7; s 1e-4
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        num = (reading_jacobians(geom, pids, X + e)[0] - reading_jacobians(geom, pids, X - e)[0]) / (2 * h)
        assert np.allclose(J_X[:, :, k], num, rtol=1e-6, atol=1e-9)
        e = np.zeros(3)
        e[k] = 1e-7
        plus = reading_jacobians(geom.corrected(rotvec_rad={p: e for p in set(pids)}), pids, X)[0]
        minus = reading_jacobians(geom.corrected(rotvec_rad={p: -e for p in set(pids)}), pids, X)[0]
        assert np.allclose(J_w[:, :, k], (plus - minus) / 2e-7, rtol=1e-5, atol=1e-6)
    plus = reading_jacobians(geom.corrected(dt_s={p: 1e-4 for p in set(pids)}), pids, X)[0]
    minus = reading_jacobians(geom.corrected(dt_s={p: -1e-4 for p in set(pids)}), pids, X)[0]
    assert np.allclose(J_t, (plus - minus) / 2e-4, rtol=1e-6, atol=1e-9)
    # and the ideal coordinates are the projection's, before distortion
    a, b, _ = geom.project(pids[0], X[:1])
    assert np.allclose(np.ravel(geom.camera.distortion.undistort(a, b)), ab[0], atol=1e-9)


def test_photo_corrections_recover_planted_rotations_and_time_steps(sites):
    """Readings made with each photograph turned by up to 0.01 rad and its station moved by up to
    0.05 s: the solution finds the turns and the time steps, and explains the readings."""
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    base = SiteGeometry.of(site, states, att)
    rng = np.random.default_rng(4)
    photos = [p for ps in site.sequences.values() for p in ps]
    rot = {p: rng.uniform(-0.01, 0.01, 3) for p in photos}
    dt = {p: rng.uniform(-0.05, 0.05) for p in photos}
    planted = base.corrected(dt, rot)
    pids, fidx, ab, cov, X0 = [], [], [], [], []
    for i, f in enumerate(feats):
        X0.append(f.X_km)
        for p, r in f.readings.items():
            a, b, _ = planted.project(p, (f.X_km / (1 + 1e-4))[None])
            pids.append(p)
            fidx.append(i)
            ab.append([a[0] + rng.normal(0, r.sigma_match_mm), b[0] + rng.normal(0, r.sigma_match_mm)])
            cov.append(r.cov_mm)
    dt_hat, rot_hat, X = photo_corrections(base, pids, fidx, np.array(ab), np.array(cov), np.array(X0))
    err_w = np.array([rot_hat[p] - rot[p] for p in photos])
    err_t = np.array([dt_hat[p] - dt[p] for p in photos])
    # 2 µm over ±30 mm of format at 80 mm focal length: each photograph's turn relative to the
    # others known to ~1e-5 rad. A turn common to all (with the ground points moved to suit) is
    # fixed by the base alone, weakly: it is free here to some 1e-3 rad — the reduction, not
    # this check, determines the attitude
    assert np.abs(err_w - err_w.mean(0)).max() < 2e-4, np.abs(err_w - err_w.mean(0)).max(0)
    assert np.abs(err_w.mean(0)).max() < 0.01
    assert np.abs(err_t - err_t.mean()).max() < 0.02, np.abs(err_t).max()
    # the readings are explained to their noise: the photographs' corrections absorb the plants
    g = base.corrected(dt_hat, rot_hat)
    pred, *_ = reading_jacobians(g, pids, X[np.array(fidx)])
    ai, bi = g.camera.distortion.undistort(np.array(ab)[:, 0], np.array(ab)[:, 1])
    z = (np.stack([ai, bi], 1) - pred) / np.sqrt(np.array(cov)[:, 0, 0])[:, None]
    assert np.sqrt(np.mean(z ** 2)) < 1.0          # below 1: the ground points take a share


def test_a_wrong_crater_on_many_photographs_is_rejected_whole(sites):
    """Features seen on 9 or more photographs (IP-9.2: two strips with sidelap), carried to a twin
    crater 300 m away on all but the reference and one other: the screening goes on, one reading
    per feature per round, until every twin reading is out (a fixed number of rounds left some)."""
    site, states, att, feats = _site_readings(sites, "IP-9.2", exact=True)
    true = _site_readings.true_geometry
    geom = SiteGeometry.of(site, states, att)
    rng = np.random.default_rng(8)
    many = [f for f in feats if len(f.readings) >= 9]
    assert len(many) >= 5
    planted = set()
    for f in many[:10]:
        up = f.X_km / np.linalg.norm(f.X_km)
        e = np.cross(up, rng.normal(size=3))
        twin = f.X_km / (1 + 1e-4) + e / np.linalg.norm(e) * 0.3
        others = [p for p in f.readings if p != f.ref_photo][1:]
        for p in others:
            a, b, _ = true.project(p, twin[None])
            f.readings[p].ab_mm = np.array([a[0], b[0]]) + rng.normal(0, SIGMA_MM, 2)
            planted.add((f.fid, p))
    screen(geom, feats, robust=False, pass_no=2)
    kept = {(f.fid, p) for f in feats if len(f.accepted()) >= 3 for p in f.accepted()}
    assert not (kept & planted), len(kept & planted)


def test_intersect_many_against_a_general_least_squares_solver(sites):
    """The vectorised forward intersection of all features against, feature by feature, scipy's
    least_squares on the whitened collinearity residuals (the ground point) and the dense
    Q_vv = C − J N⁻¹ Jᵀ of that point (residuals, tests, redundancy numbers) — a feature on two
    photographs included, with its one-direction test; a feature whose rays are all one ray is
    flagged, and intersect() raises for it. intersect_points gives the same points."""
    from scipy.optimize import least_squares
    from pipeline.geometry.site_geometry import intersect, intersect_many, intersect_points
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    geom = SiteGeometry.of(site, states, att)
    feats = feats[:40]
    two = feats[0]                                      # one feature read on two photographs only
    for p in list(two.readings)[2:]:
        del two.readings[p]
    pids, fidx, ab, cov = [], [], [], []
    for i, f in enumerate(feats):
        for p, r in f.readings.items():
            pids.append(p), fidx.append(i), ab.append(r.ab_mm), cov.append(r.cov_mm)
    ab, cov = np.array(ab), np.array(cov)
    X0 = np.array([f.X_km for f in feats])
    X, v, T, red, ok = intersect_many(geom, pids, fidx, ab, cov, X0)
    assert ok.all()
    fidx = np.array(fidx)
    obs = np.stack(geom.camera.distortion.undistort(ab[:, 0], ab[:, 1]), 1)
    for i in range(len(feats)):
        sel = np.flatnonzero(fidx == i)
        ps = [pids[k] for k in sel]
        L = np.linalg.cholesky(np.linalg.inv(cov[sel]))                  # Lᵀ whitens: W = L Lᵀ

        def resid(x):
            pred = reading_jacobians(geom, ps, np.broadcast_to(x, (sel.size, 3)))[0]
            return np.einsum("nab,na->nb", L, obs[sel] - pred).ravel()

        ref = least_squares(resid, X0[i], xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm").x
        assert np.allclose(X[i], ref, atol=1e-8, rtol=0)                  # 1 cm
        pred, J = reading_jacobians(geom, ps, np.broadcast_to(X[i], (sel.size, 3)))[:2]
        assert np.allclose(v[sel], obs[sel] - pred, atol=1e-12)
        W = np.linalg.inv(cov[sel])
        Nm = np.einsum("nia,nij,njb->ab", J, W, J)
        Qvv = cov[sel] - np.einsum("nia,ab,njb->nij", J, np.linalg.inv(Nm), J)
        assert np.allclose(red[sel], 0.5 * np.einsum("nij,nji->n", Qvv, W), atol=1e-9)
        for k, q in zip(sel, Qvv):
            lam, U = np.linalg.eigh(q)
            keep = lam > 1e-6 * lam.max()
            expect = np.sum((U[:, keep].T @ v[k]) ** 2 / lam[keep])
            assert T[k] == pytest.approx(expect, rel=1e-6)
    # every reading of one feature on one ray (one photograph repeated): singular, flagged
    sel = np.flatnonzero(fidx == 1)
    same = [pids[sel[0]]] * sel.size
    Xb, vb, Tb, rb, okb = intersect_many(geom, same, np.zeros(sel.size, int), np.repeat(ab[sel][:1], sel.size, 0),
                                         cov[sel], X0[1:2])
    assert not okb[0] and np.isnan(Xb).all() and np.isnan(Tb).all()
    with pytest.raises(np.linalg.LinAlgError):
        intersect(geom, same, np.repeat(ab[sel][:1], sel.size, 0), cov[sel], X0[1])
    # the points alone (the measuring's refine): the same points, the same singular feature
    Xp, okp = intersect_points(geom, pids, fidx, ab, cov, X0)
    assert okp.all() and np.array_equal(Xp, X)
    Xq, okq = intersect_points(geom, same, np.zeros(sel.size, int), np.repeat(ab[sel][:1], sel.size, 0), cov[sel],
                               X0[1:2])
    assert not okq[0] and np.isnan(Xq).all()


def test_noncentrality_is_the_statistic_of_a_displacement_alone(sites):
    """Baarda's non-centrality λ = dᵀ W Q_vv W d (``bench/measure_accuracy.noncentralities``, the
    detectability of a planted blunder) is the screen's statistic of a reading displaced by d
    when nothing else is wrong: readings at their true projections, one moved by 10σ along a or
    along b. A move along b (the along-track base: the parallax, which the feature's height
    takes) leaves less in the residuals than one along a, and never more than |d|²/σ²."""
    from helpers import bench_module
    noncentralities = bench_module("measure_accuracy").noncentralities
    from pipeline.geometry.site_geometry import intersect
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    true = _site_readings.true_geometry
    feats = [f for f in feats if len(f.readings) >= 3][:30]
    ratio = {0: [], 1: []}
    for f in feats:
        X = f.X_km / (1 + 1e-4)
        ps = list(f.readings)
        for p in ps:
            a, b, _ = true.project(p, X[None])
            f.readings[p].ab_mm = np.array([a[0], b[0]])
        p = next(q for q in ps if q != f.ref_photo)
        i = ps.index(p)
        s = f.readings[p].sigma_match_mm
        for axis in (0, 1):
            d = np.zeros(2)
            d[axis] = 10 * s
            lam = noncentralities(true, {f.fid: f}, {(f.fid, p): d}, {f.fid: X})[(f.fid, p)]
            ab = np.array([f.readings[q].ab_mm for q in ps])
            ab[i] += d
            T = intersect(true, ps, ab, np.array([f.readings[q].cov_mm for q in ps]), X)[2]
            # linear model: exact but for the 20 µm move's curvature in the collinearity
            assert T[i] == pytest.approx(lam, rel=2e-3, abs=1e-3)
            assert 0.0 <= lam <= 100.0 + 1e-9
            ratio[axis].append(lam / 100.0)
    assert np.median(ratio[1]) < np.median(ratio[0])


def test_may_see_holds_every_photograph_the_feature_falls_on(sites):
    """The carrying's pre-selection (SiteGeometry.may_see, ideal coordinates, all photographs at
    once) keeps every photograph where the projection with distortion falls in the format, drops
    those it falls far outside of, and never keeps a camera the point is behind."""
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    geom = SiteGeometry.of(site, states, att)
    photos = [p for ps in site.sequences.values() for p in ps]
    w, h = site.camera.format_mm
    n_in = n_out = 0
    for f in feats[:60]:
        kept = set(geom.may_see(f.X_km, photos, 10.0))
        for p in photos:
            a, b, ahead = geom.project(p, f.X_km[None])
            inside = bool(ahead[0]) and bool(site.camera.in_format(a[0], b[0], 0.0))
            far = not ahead[0] or abs(a[0]) > w / 2 + 11.0 or abs(b[0]) > h / 2 + 11.0
            if inside:
                assert p in kept
                n_in += 1
            if far:
                assert p not in kept
                n_out += 1
    assert n_in > 100 and n_out > 100
    # behind the camera: the point mirrored through the station
    p = photos[0]
    X = feats[0].X_km
    S = geom.stations_km[p]
    assert geom.may_see(2 * S - X, [p], 1e6) == [] and geom.may_see(X, [], 10.0) == []


def test_transfer_predicts_and_maps_small_moves_and_the_parallax_of_height(sites):
    """SiteGeometry.transfer: the prediction is the projection; J maps a small move of the
    reference reading to the move of its sphere point's image on the other photograph (to the
    central differences' O(step²) and the move's own curvature); e is a 10 m rise's move less
    what J makes of its move on the reference; and on the reference itself J is I, e is 0."""
    site, states, att, feats = _site_readings(sites, "IP-5", exact=True)
    geom = SiteGeometry.of(site, states, att)
    pj, pk = site.sequences["A"][2], site.sequences["A"][4]
    f = next(f for f in feats if pj in f.readings and pk in f.readings)
    X = f.X_km
    a, b, _ = geom.project(pj, X[None])
    ab_j = np.array([a[0], b[0]])
    ab_k, ahead, J, e = geom.transfer(pj, pk, ab_j, X, rise_km=0.01)
    ak, bk, _ = geom.project(pk, X[None])
    assert ahead and np.allclose(ab_k, [ak[0], bk[0]], rtol=0, atol=1e-12)
    r = np.linalg.norm(X)
    for d in ([0.05, 0.0], [0.0, 0.05], [-0.03, 0.04]):
        Xd = geom.on_sphere(pj, ab_j[0] + d[0], ab_j[1] + d[1], r)
        ad, bd, _ = geom.project(pk, Xd[None])
        X0s = geom.on_sphere(pj, ab_j[0], ab_j[1], r)
        a0, b0, _ = geom.project(pk, X0s[None])
        moved = np.array([ad[0] - a0[0], bd[0] - b0[0]])
        assert np.allclose(moved, J @ np.array(d), rtol=0, atol=1e-5 * np.linalg.norm(d))
    Xu = X + 0.01 * X / r
    au, bu, _ = geom.project(pk, Xu[None])
    aju, bju, _ = geom.project(pj, Xu[None])
    expect = np.array([au[0] - ak[0], bu[0] - bk[0]]) - J @ np.array([aju[0] - a[0], bju[0] - b[0]])
    assert np.allclose(e, expect, rtol=0, atol=1e-12)
    assert np.linalg.norm(e) > 1e-3           # 10 m of height moves a point by microns along the base
    _, _, Jjj, ejj = geom.transfer(pj, pj, ab_j, X, rise_km=0.01)
    assert np.allclose(Jjj, np.eye(2), atol=1e-6) and np.allclose(ejj, 0.0, atol=1e-9)
    assert geom.transfer(pj, pk, ab_j, X)[3] is None
