"""Jones' condition equations: analytic partials, closure at the truth, and the estimator's σ."""
import numpy as np
import pytest

from pipeline.jones.attitude import (Geometry, Observations, attitude_jacobian, build_combinations,
                               condition_terms, normal_coordinates, reading_jacobian, solve_attitude,
                               time_jacobian)


def _truth_angles(red, truth):
    return np.array([[truth["attitude"][s][f"{a}_rad"] for a in ("swing", "tilt", "roll")]
                     for s in red.sequences])


def _true_geometry(red, truth):
    """Stations at the true exposure times (moon-stabilized), for closure tests."""
    st = np.array([truth["photos"][p]["state_true"] for p in red.photo_ids])
    M, r0 = red.M, red.site.datum_position_km
    g = red.geometry
    return Geometry((st[:, :3] - r0) @ M.T, st[:, 3:] @ M.T, g.sequence, g.focal_mm, g.time_s)


def _residuals(obs, geom, comb, angles):
    q, _, _ = normal_coordinates(obs, angles, geom, derivatives=False)
    return condition_terms(q, comb, obs, geom.position_km).e.ravel()


@pytest.fixture(scope="module")
def ip92(sites):
    return sites.reduction("IP-9.2", exact=True), sites.truth("IP-9.2", exact=True)


def _subset(obs, n_features=40):
    keep = obs.feature < n_features
    return Observations(obs.feature[keep], obs.photo[keep], obs.a_mm[keep], obs.b_mm[keep], obs.sigma_mm[keep])


def test_noise_free_residuals_vanish_at_truth(sites):
    red = sites.reduction("IP-9.2", exact=True, pointing_m=0.0)
    truth = sites.truth("IP-9.2", exact=True, pointing_m=0.0)
    geom = _true_geometry(red, truth)
    comb = build_combinations(red.observations, geom)
    e = _residuals(red.observations, geom, comb, _truth_angles(red, truth))
    # distortion removed exactly, no noise: only rounding remains (km)
    assert np.max(np.abs(e)) < 1e-7
    e_off = _residuals(red.observations, geom, comb, _truth_angles(red, truth) + 1e-4)
    assert np.max(np.abs(e_off)) > 1e-3


def test_attitude_jacobian_vs_finite_differences(ip92):
    red, truth = ip92
    obs = _subset(red.observations)
    geom, n_seq = red.geometry, len(red.sequences)
    comb = build_combinations(obs, geom)
    x = _truth_angles(red, truth) + np.array([[1e-3, -2e-3, 5e-4], [-1e-3, 1e-3, -5e-4]])
    q, dq, _ = normal_coordinates(obs, x, geom)
    J = attitude_jacobian(condition_terms(q, comb, obs, geom.position_km), dq, comb, obs, geom,
                          n_seq).reshape(2 * len(comb), -1)
    h = 1e-7
    for p in range(3 * n_seq):
        xp, xm = x.copy().ravel(), x.copy().ravel()
        xp[p] += h
        xm[p] -= h
        fd = (_residuals(obs, geom, comb, xp.reshape(n_seq, 3)) - _residuals(obs, geom, comb, xm.reshape(n_seq, 3))) / (2 * h)
        np.testing.assert_allclose(J[:, p], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_reading_and_time_jacobians_vs_finite_differences(ip92):
    red, truth = ip92
    obs = _subset(red.observations, 15)
    geom = red.geometry
    comb = build_combinations(obs, geom)
    x = _truth_angles(red, truth)
    q, _, dq_dab = normal_coordinates(obs, x, geom)
    terms = condition_terms(q, comb, obs, geom.position_km)
    Eo = reading_jacobian(terms, dq_dab, comb, obs).toarray()
    Et = time_jacobian(terms, comb, obs, geom).toarray()
    h = 1e-6
    for i in (0, 7, obs.a_mm.size - 1):
        for c, arr in enumerate(("a_mm", "b_mm")):
            o_p = Observations(obs.feature, obs.photo, obs.a_mm.copy(), obs.b_mm.copy(), obs.sigma_mm)
            o_m = Observations(obs.feature, obs.photo, obs.a_mm.copy(), obs.b_mm.copy(), obs.sigma_mm)
            getattr(o_p, arr)[i] += h
            getattr(o_m, arr)[i] -= h
            fd = (_residuals(o_p, geom, comb, x) - _residuals(o_m, geom, comb, x)) / (2 * h)
            np.testing.assert_allclose(Eo[:, 2 * i + c], fd, rtol=1e-5, atol=1e-6 * max(np.abs(fd).max(), 1e-9))
    for ph in np.unique(obs.photo)[:4]:
        gp = Geometry(geom.position_km.copy(), geom.velocity_km_s, geom.sequence, geom.focal_mm, geom.time_s)
        gm = Geometry(geom.position_km.copy(), geom.velocity_km_s, geom.sequence, geom.focal_mm, geom.time_s)
        gp.position_km[ph] += geom.velocity_km_s[ph] * 1e-4
        gm.position_km[ph] -= geom.velocity_km_s[ph] * 1e-4
        fd = (_residuals(obs, gp, comb, x) - _residuals(obs, gm, comb, x)) / 2e-4
        np.testing.assert_allclose(Et[:, ph], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_covariance_matches_monte_carlo(sites):
    """The sandwich σ of swing and tilt against the scatter of 40 noise realisations."""
    red = sites.reduction("IP-1", exact=True, pointing_m=0.0)
    truth = sites.truth("IP-1", exact=True, pointing_m=0.0)
    geom = _true_geometry(red, truth)
    obs0 = red.observations
    sigma = 5.6e-3 * np.ones(obs0.a_mm.size)
    rng = np.random.default_rng(7)
    est, sig = [], None
    for _ in range(40):
        o = Observations(obs0.feature, obs0.photo, obs0.a_mm + rng.normal(0, sigma),
                         obs0.b_mm + rng.normal(0, sigma), sigma)
        res = solve_attitude(o, geom, 1, initial=_truth_angles(red, truth), max_iter=6)
        est.append(res.angles_rad[0, :2])
        sig = res.sigma_rad()[0, :2]
    est = np.array(est)
    ratio = est.std(axis=0, ddof=1) / sig
    # with 40 samples the sample std / true std is within ±0.35 at about 3 standard errors
    assert np.all((ratio > 0.65) & (ratio < 1.35)), ratio
    bias = (est.mean(axis=0) - _truth_angles(red, truth)[0, :2]) / (sig / np.sqrt(40))
    assert np.all(np.abs(bias) < 3.5), bias


def test_converges_from_zero_attitude(ip92):
    red, truth = ip92
    res = red.attitude
    assert res.converged and len(res.history) <= 20
    first = np.abs(np.array(res.history[0]["corrections_rad"])).max()
    last = np.abs(np.array(res.history[-1]["corrections_rad"])).max()
    assert first > 1e-3 and last < 1e-10


def test_no_condition_equations_is_an_error(ip92):
    red, _ = ip92
    o = red.observations
    one = np.r_[True, o.feature[1:] != o.feature[:-1]]     # one reading per feature
    obs = Observations(o.feature[one], o.photo[one], o.a_mm[one], o.b_mm[one], o.sigma_mm[one])
    with pytest.raises(ValueError, match="no condition equations"):
        solve_attitude(obs, red.geometry, 2)


def test_correlated_reading_covariance(ip92):
    """The film reduction's F C Fᵀ term: a diagonal one equals the same variance on the diagonal;
    a part shared by every reading of a photograph (a common shift in b) adds to the covariance."""
    red, truth = ip92
    obs = _subset(red.observations, 60)
    sig_film = 0.6 * obs.sigma_mm
    full = Observations(obs.feature, obs.photo, obs.a_mm, obs.b_mm, np.hypot(obs.sigma_mm, sig_film))
    kw = dict(initial=_truth_angles(red, truth), max_iter=3, solve_roll=True)
    ref = solve_attitude(full, red.geometry, 2, **kw)
    blocks = []
    for p in np.unique(obs.photo):
        idx = np.flatnonzero(obs.photo == p)
        F = np.eye(2 * idx.size)                       # one parameter per coordinate: diagonal
        blocks.append((idx, F, np.diag(np.repeat(sig_film[idx] ** 2, 2))))
    diag = solve_attitude(obs, red.geometry, 2, reading_cov=(obs.sigma_mm, blocks), **kw)
    np.testing.assert_allclose(diag.covariance, ref.covariance, rtol=1e-9, atol=1e-20)
    shared = []
    for p in np.unique(obs.photo):
        idx = np.flatnonzero(obs.photo == p)
        F = np.tile([[0.0], [1.0]], (idx.size, 1))     # every reading's b moves with one parameter
        shared.append((idx, F, np.array([[(2e-3) ** 2]])))
    corr = solve_attitude(obs, red.geometry, 2, reading_cov=(obs.sigma_mm, shared), **kw)
    base = solve_attitude(obs, red.geometry, 2, **kw)
    assert np.all(np.diag(corr.covariance) >= np.diag(base.covariance) - 1e-30)
    assert np.trace(corr.covariance) > 1.05 * np.trace(base.covariance)


def test_references_closer_than_the_shortest_base_along_the_track_are_not_used():
    """A reference n of photograph j must lie MIN_REF_BASE_KM or more from j along the track (y):
    eq. 12's H divides by their y-parallax. Photographs at y = 0, 2.9, 3.0 and 6 km (x, across the
    track, is no help: H does not use it), one feature on all four."""
    from pipeline.jones.attitude import MIN_REF_BASE_KM
    assert MIN_REF_BASE_KM == 3.0
    y = np.array([0.0, 2.9, 3.0, 6.0])
    geom = Geometry(np.c_[[0.0, 12.0, 0.0, 0.0], y, np.zeros(4)], np.zeros((4, 3)), np.zeros(4, int), 80.0)
    obs = Observations(np.zeros(4, int), np.arange(4), np.zeros(4), np.zeros(4), np.full(4, 1e-3))
    def triples(comb):
        return sorted(zip(comb.j.tolist(), comb.k.tolist(), comb.n.tolist()))

    got = triples(build_combinations(obs, geom))
    want = sorted((j, k, n) for j in range(4) for k in range(j + 1, 4) for n in range(4)
                  if n != j and abs(y[n] - y[j]) >= 3.0)
    assert got == want
    assert (0, 1, 1) not in got and (0, 1, 2) in got and (1, 2, 0) not in got   # 2.9 km: out; 3.0: in
    # a shorter minimum keeps the 2.9 km reference
    assert (0, 1, 1) in triples(build_combinations(obs, geom, 1.0))
