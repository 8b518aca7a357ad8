"""Baarda's data snooping in the bundle: redundancy numbers, w-tests, blunders found.

Truth for the hat blocks H_i = a_i N⁻¹ a_iᵀ: (1) the dense normal matrix built column by column
from the Jacobians, (2) the solver itself — a reading moved by δ moves its own residual by
(I − H_i) δ after re-adjustment, with orbit-bound passes, stellar attitudes and altimeter biases in
the block. Tolerances of the statistical tests come from the χ² and binomial laws stated at each.
"""
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from pipeline.synthetic.precision import Design, build_block
from pipeline.bundle.snooping import critical_w, snoop_round, w_tests
from pipeline.bundle.solver import Options, adjust

from bundle_dense import dense_jacobian

TRUE_INNER = (0.020, -0.015, 50.0, -4e-6, 2e-9, 0.0, 3e-6, -2e-6)


def _block(count=120, seed=11):
    d = Design(focal_mm=50.0, format_mm=(55.0, 55.0), balance_radius_mm=30.0, count=count, relief_km=2.0,
               sigma_image_um=15.0, inner_truth=TRUE_INNER, free=("xp", "yp", "c", "k1", "k2", "p1", "p2"))
    return build_block(d, np.random.default_rng(seed))


def _noisy(b, rng):
    return b.copy(xy_mm=b.xy_mm + rng.normal(0, 1, b.xy_mm.shape) * b.sigma_mm[:, None])


def test_hat_blocks_are_the_dense_normal_matrix():
    """Every reading's 2 × 2 block of A N⁻¹ Aᵀ through the reduced system equals the dense one."""
    from pipeline.bundle.cholesky import Factor
    from pipeline.bundle.collinearity import evaluate
    from pipeline.bundle.solver import _apply_datum, _Problem
    b = _noisy(_block(count=40), np.random.default_rng(3))
    _apply_datum(b, Options())
    pb = _Problem(b, Options())
    red, _ = pb.reduced(b.inner, b.exterior, b.points, 0.0)
    t = pb.tests((b.inner, b.exterior, b.points, np.zeros(0)), red, Factor(red.S).solve(np.eye(red.rhs.size)),
                 pb.linearise(b.inner, b.exterior, b.points))
    m, n = b.n_photos, b.n_points
    _, Ji, Je, Jp, _ = evaluate(b.inner, b.exterior, b.points, b.photo, b.point, b.xy_mm)
    J = dense_jacobian(Ji, Je, Jp, b.photo, b.point, 1.0 / b.sigma_mm, pb.fi, pb.fe, pb.fp, m, n)
    free = np.r_[pb.fi, pb.fe.ravel(), pb.fp.ravel()]
    N = J.T @ J + np.diag(1.0 - free)
    Hd = J @ np.linalg.solve(N, J.T)
    blocks = np.stack([Hd[0::2, 0::2].diagonal(), Hd[0::2, 1::2].diagonal(), Hd[1::2, 1::2].diagonal()], 1)
    got = np.stack([t.H[:, 0, 0], t.H[:, 0, 1], t.H[:, 1, 1]], 1)
    assert np.allclose(got, blocks, rtol=1e-7, atol=1e-10)
    # the redundancy numbers add up to the redundancy (no a-priori observations in this block)
    u = int(free.sum())
    assert np.sum(t.redundancy) == pytest.approx(2 * b.n_obs - u, rel=1e-9)
    assert np.all((t.redundancy > 0) & (t.redundancy < 2))


@pytest.fixture(scope="module")
def strip():
    """A 12-frame strip with every constraint: passes, stellar attitudes, altimeter with a bias."""
    from pipeline.synthetic import apollo
    from pipeline.synthetic.config import read_strip
    from pathlib import Path
    d = replace(read_strip(Path(__file__).parents[1] / "samples" / "adjust" / "apollo15-strip.toml"),
                frames=12, points_per_frame=12)
    b, ranges, stellar, passes, truth, start = apollo.simulated(d)
    ranges = replace(ranges, bias_of=np.zeros(ranges.photo.size, int), bias_km=np.zeros(1),
                     bias_sigma_km=np.zeros(1), bias_names=["dD"])
    s = apollo._case(start, passes, ranges, stellar, d, "orbit+altimeter+stellar")
    return s


def test_hat_blocks_are_what_the_solver_does(strip):
    """Move one image reading (x, then y) and one distance by a small δ and re-adjust: the change of
    their own whitened residuals is (I − H_i) δ (to the linearisation, 1e-3 relative)."""
    opts = Options(datum="none", tol_sigma0=1e-13, max_iterations=80)
    base = adjust(strip, replace(opts, robust="snooping", alpha=1e-12))     # tests computed, nothing rejected
    assert not base.rejected
    t = base.tests
    i = int(np.argmax(t.redundancy[:strip.n_obs] < 1.2))               # an image reading with r < 1.2
    plain = adjust(strip, opts)
    for axis in range(2):
        d = strip.copy(xy_mm=strip.xy_mm.copy())
        delta_mm = 3e-4
        d.xy_mm[i, axis] += delta_mm
        moved = adjust(d, opts)
        dv = (moved.residuals_mm[i] - plain.residuals_mm[i]) / strip.sigma_mm[i]
        expect = (np.eye(2) - t.H[i])[:, axis] * delta_mm / strip.sigma_mm[i]     # F = observed − predicted
        assert np.allclose(dv, expect, rtol=1e-3, atol=1e-4 * abs(expect).max())
    rg = strip.ranges
    k = 2
    delta_km = 1e-3
    moved_rg = replace(rg, distance_km=rg.distance_km + np.eye(rg.photo.size)[k] * delta_km)
    moved = adjust(strip.copy(ranges=moved_rg), opts)

    def range_resid(res, r):
        pts, ext = res.block.points, res.block.exterior
        dist = np.linalg.norm(pts[r.point[k]] - ext[r.photo[k], 3:])
        return (dist + res.block.ranges.bias_km[0] - r.distance_km[k]) / r.sigma_km[k]

    dv = range_resid(moved, moved_rg) - range_resid(plain, rg)
    h = t.H[strip.n_obs + k, 0, 0]
    assert dv == pytest.approx(-(1.0 - h) * delta_km / rg.sigma_km[k], rel=1e-3)   # F = predicted − observed
    assert 0.0 < 1.0 - h < 1.0


def test_w_is_normal_on_clean_readings():
    """Clean readings: T is χ²₂ (its mean 2 within 5 standard errors, readings taken as
    independent, σ(T̄) = 2/√n) and the fraction over the critical w is α₀ (binomial, 5σ)."""
    b = _noisy(_block(count=400, seed=5), np.random.default_rng(6))
    res = adjust(b, Options(robust="snooping", alpha=0.001))
    t = res.tests
    n = b.n_obs
    used = res.used
    T = t.T[:n][used]
    assert abs(T.mean() - 2.0) < 5 * 2 / np.sqrt(T.size)
    alpha = 0.001
    assert len(res.rejected) <= alpha * n + 5 * np.sqrt(alpha * n) + 1
    assert critical_w(alpha) == pytest.approx(3.2905, abs=1e-4)


def test_blunders_are_found_with_the_power_the_test_has():
    """5 % of the readings moved by 10–50 σ in random directions (Cauchy weights first, then
    snooping): each is found with the w-test's power at its own redundancy (non-central χ²₂,
    λ = r/2·|∇|²), so the count found is at least the expected count less 3 binomial σ, and ≥ 99 %;
    clean readings left out no more than α₀·n + 5 binomial σ, besides partners of a blunder."""
    rng = np.random.default_rng(21)
    b = _noisy(_block(count=400, seed=8), rng)
    n = b.n_obs
    clean = adjust(b, Options(robust="snooping"))
    k = int(0.05 * n)
    bad = rng.choice(np.flatnonzero(np.isfinite(clean.tests.redundancy[:n])), k, replace=False)
    size = rng.uniform(10, 50, k)
    ang = rng.uniform(0, 2 * np.pi, k)
    moved = b.copy(xy_mm=b.xy_mm.copy())
    moved.xy_mm[bad] += (size * b.sigma_mm[bad])[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    r = clean.tests.redundancy[bad] / 2.0                                  # per coordinate
    power = stats.ncx2.sf(stats.chi2.isf(0.001, 2), 2, r * size ** 2)
    res = adjust(moved, Options(robust="cauchy"))
    out = {x["reading"] for x in res.rejected}
    found = len(out & set(bad.tolist()))
    assert found >= power.sum() - 3 * np.sqrt(np.sum(power * (1 - power))) - 0.5
    assert found >= 0.99 * k
    # clean readings out: not counting the partners of a blunder on its point (on a point of two
    # photographs the test cannot tell which reading is wrong, and both go)
    partners = set(np.flatnonzero(np.isin(b.point, b.point[bad])).tolist())
    false = out - partners
    assert len(false) <= 0.001 * n + 5 * np.sqrt(0.001 * n) + 1
    # partners lost: on a point of two or three photographs a blunder may be inseparable from the
    # other readings (their tests alike) and take them with it; elsewhere few
    n_photos_of = np.array([np.unique(b.photo[b.point == p]).size for p in b.point[bad]])
    thin = n_photos_of <= 3
    assert len((out & partners) - set(bad.tolist())) <= np.sum(n_photos_of[thin] - 1) + 0.02 * k
    assert abs(res.sigma0 - 1.0) < 0.1
    # the calibration back where the clean block puts it, within its σ
    free = np.flatnonzero(res.block.inner_free)
    dz = (res.block.inner - clean.block.inner)[free] / np.sqrt(np.diag(res.inner_covariance)[free])
    assert np.max(np.abs(dz)) < 1.0


def test_a_distance_blunder_is_rejected(strip):
    """A distance 200 m long (100 σ) is rejected by snooping, named with its photograph and point,
    and the others kept. Its redundancy number is small (the terminus is fixed mostly by the
    distance itself): the smallest blunder the test finds with 80 % power is δ₀/√r σ (δ₀ = 4.13 at
    α₀ = 0.001), several times σ, and the w of the rejected distance is what that predicts."""
    rg = strip.ranges
    k = 4
    clean = adjust(strip, Options(datum="none", robust="snooping"))
    r = clean.tests.redundancy[strip.n_obs + k]
    assert 0.0 < r < 0.5
    big_sigma = 100.0
    d = strip.copy(ranges=replace(rg, distance_km=rg.distance_km + np.eye(rg.photo.size)[k] * big_sigma * rg.sigma_km[k]))
    res = adjust(d, Options(datum="none", robust="snooping"))
    dist = [x for x in res.rejected if x["kind"] == "distance"]
    assert [x["distance"] for x in dist] == [k], res.rejected
    assert dist[0]["photo_id"] == strip.photo_ids[rg.photo[k]] and "w-test" in dist[0]["reason"]
    # left out, its misclosure has the cofactor 1 + h' with h' = h/(1 − h) = (1 − r)/r: w = 100 √r
    # plus the misclosure's own noise, N(0, 1) in w: within 3.5 of it
    assert abs(dist[0]["w_final"] - big_sigma * np.sqrt(r)) < 3.5
    assert res.ranges_used.sum() == rg.photo.size - 1
    assert abs(res.sigma0 - 1.0) < 0.25


def test_snoop_round_rules():
    """One rejection per point and per photograph and round, the largest first; none under half the
    round's largest; a reading of the same point testing alike (within 1 %) rejected with it as
    inseparable; a left-out reading under the critical value taken back once; an untestable one
    (dof 0) neither rejected nor taken back."""
    from pipeline.bundle.snooping import Tests
    w = np.array([5.0, 4.0, 20.0, 3.0, 9.0, 2.0])
    t = Tests(np.zeros((6, 2, 2)), np.ones(6), w ** 2, np.full(6, 1), w, stats.norm.sf(w) * 2)
    used = np.array([True, True, True, True, True, False])
    group = np.array([0, 0, 1, 2, 3, 4])
    photo = np.arange(6)
    reject, alike, back = snoop_round(t, used, np.ones(6, bool), group, photo, 3.29, np.zeros(6, bool))
    assert reject.tolist() == [False, False, True, False, False, False] and not alike.any()   # 5, 9 < 20 / 2
    assert back.tolist() == [False] * 5 + [True]
    t2 = replace(t, w=np.array([5.0, 8.0, 9.0, 3.0, 9.0, 2.0]))
    reject, alike, back = snoop_round(t2, used, np.ones(6, bool), group, photo, 3.29, np.r_[np.zeros(5, bool), True])
    assert reject.tolist() == [False, True, True, False, True, False]        # one per point
    assert not back.any()
    # one per photograph: readings 2 and 4 on one photograph, 4 the larger
    t5 = replace(t, w=np.array([5.0, 8.0, 9.0, 3.0, 7.0, 2.0]))
    reject, alike, _ = snoop_round(t5, used, np.ones(6, bool), group, np.array([0, 1, 2, 3, 2, 5]), 3.29,
                                   np.zeros(6, bool))
    assert reject.tolist() == [False, True, True, False, False, False] and not alike.any()
    # equal tests on one thinly read photograph (different points): inseparable, both go; on a
    # photograph of many readings they are two blunders for two rounds
    on = np.array([0, 1, 2, 3, 2, 5])
    reject, alike, _ = snoop_round(t2, used, np.ones(6, bool), group, on, 3.29, np.zeros(6, bool),
                                   photo_readings=np.full(6, 5))
    assert reject.tolist() == [False, True, True, False, True, False] and alike[[2, 4]].all()
    reject, alike, _ = snoop_round(t2, used, np.ones(6, bool), group, on, 3.29, np.zeros(6, bool),
                                   photo_readings=np.full(6, 200))
    assert reject[[2, 4]].sum() == 1 and not alike.any()
    # a reading held back because its photograph had a worse one is not replaced by a lower reading
    # of its own point: its point waits for the next round
    t6 = replace(t, w=np.array([13.6, 10.9, 20.0, 3.0, 1.0, 2.0]))
    reject, _, _ = snoop_round(t6, used, np.ones(6, bool), np.array([0, 0, 1, 2, 3, 4]), np.array([7, 8, 7, 3, 4, 5]),
                               3.29, np.zeros(6, bool))
    assert reject.tolist() == [False, False, True, False, False, False]
    # two readings of one point testing alike: both go, as inseparable
    t4 = replace(t, w=np.array([12.0, 11.95, 2.0, 1.0, 1.0, 1.0]))
    reject, alike, _ = snoop_round(t4, used, np.ones(6, bool), group, photo, 3.29, np.zeros(6, bool))
    assert reject.tolist() == [True, True, False, False, False, False] and alike[:2].all()
    t3 = replace(t, dof=np.zeros(6, int))
    reject, alike, back = snoop_round(t3, used, np.ones(6, bool), group, photo, 3.29, np.zeros(6, bool))
    assert not reject.any() and not back.any()


def test_a_thinly_read_photograph_keeps_its_readings():
    """A photograph read on four points only, one of them 33 σ off: its four readings share its
    exterior unknowns and test exactly alike, so the blunder cannot be located. The photograph
    keeps its readings (rejecting them all would leave it undetermined — the hostile pass: they
    went in one round and the adjustment failed), and a note names them and says why; a photograph
    of six readings, where the test can tell, loses only the blunder."""
    base = _noisy(_block(count=120, seed=11), np.random.default_rng(12))
    j = 0
    for n_keep, locatable in ((4, False), (12, True)):
        on_j = np.flatnonzero(base.photo == j)
        keep = np.ones(base.n_obs, bool)
        keep[on_j[n_keep:]] = False
        b = base.copy(photo=base.photo[keep], point=base.point[keep], xy_mm=base.xy_mm[keep].copy(),
                      sigma_mm=base.sigma_mm[keep])
        k = int(np.flatnonzero(b.photo == j)[1])
        b.xy_mm[k] += 0.5
        res = adjust(b, Options(robust="snooping"))
        out = {r["reading"] for r in res.rejected}
        if locatable:
            assert k in out and not (out & set(np.flatnonzero(b.photo == j).tolist()) - {k})
            assert abs(res.sigma0 - 1.0) < 0.1
        else:
            assert res.used[b.photo == j].all()
            assert any("too thinly read" in n and b.photo_ids[j] in n for n in res.diagnostics), res.diagnostics


def test_a_blunder_on_a_point_of_two_photographs_is_inseparable():
    """Every point on two photographs only, a blunder on one reading of some: where the two readings
    of such a point test alike both are left out as inseparable; the sound one is never named the
    blunder while the blunder is kept (the hostile pass: it was, by rounding)."""
    rng = np.random.default_rng(5)
    b = _noisy(_block(count=200, seed=3), rng)
    order = np.lexsort((rng.random(b.n_obs), b.point))          # two readings of each point, at random
    p_sorted = b.point[order]
    rank = np.arange(b.n_obs) - np.searchsorted(p_sorted, p_sorted)
    keep = np.zeros(b.n_obs, bool)
    keep[order[rank < 2]] = True
    b = b.copy(photo=b.photo[keep], point=b.point[keep], xy_mm=b.xy_mm[keep].copy(), sigma_mm=b.sigma_mm[keep])
    pts = rng.choice(np.unique(b.point), 8, replace=False)
    bad = np.array([int(np.flatnonzero(b.point == p)[0]) for p in pts])
    b.xy_mm[bad] += 0.4 * np.c_[np.ones(8), -np.ones(8)]
    res = adjust(b, Options(robust="snooping"))
    out = {r["reading"] for r in res.rejected}
    assert set(bad.tolist()) <= out
    for r in res.rejected:                  # a sound reading is never named the blunder on its own
        if r["reading"] not in set(bad.tolist()):
            assert "cannot be told" in r["reason"] or "fewer than two" in r["reason"], r


def test_options_are_checked():
    from pipeline.errors import SolutionError
    b = _noisy(_block(count=40), np.random.default_rng(1))
    for kw in ({"alpha": 0.0}, {"alpha": 2.0}, {"alpha": -1e-3}, {"snoop_rounds": 0}, {"robust": "tukey"}):
        with pytest.raises(SolutionError):
            adjust(b, Options(robust=kw.pop("robust", "snooping"), **kw))


def test_snooping_beyond_its_order_is_refused(monkeypatch):
    """Above the order the w-test can invert, ``snooping`` alone is refused (not run without tests);
    Huber / Cauchy fall back to their cut, said in a note."""
    from pipeline.bundle import solver
    from pipeline.errors import SolutionError
    b = _noisy(_block(count=40), np.random.default_rng(1))
    monkeypatch.setattr(solver, "SNOOP_MAX", 10)
    with pytest.raises(SolutionError, match="data snooping needs"):
        adjust(b, Options(robust="snooping"))
    res = adjust(b, Options(robust="cauchy"))
    assert any("normalised residual alone" in n for n in res.diagnostics)


def test_w_tests_of_a_reading_without_redundancy():
    """r_i = 0 (H = I): untestable, w = 0; a left-out reading's cofactor is I + H."""
    H = np.stack([np.eye(2), 0.5 * np.eye(2)])
    v = np.array([[3.0, 4.0], [3.0, 0.0]])
    t = w_tests(H, v, np.array([True, False]), np.array([2, 2]))
    assert t.dof.tolist() == [0, 2] and t.w[0] == 0.0
    assert t.T[1] == pytest.approx(9.0 / 1.5)
    assert np.isnan(t.redundancy[1]) and t.redundancy[0] == pytest.approx(0.0, abs=1e-12)


def test_a_wrong_control_point_is_rejected_not_its_readings():
    """Six control points (σ 20 m), one of them 1 km off in height: its a-priori coordinates test
    worse than any of its readings, so they are rejected and the readings kept (the hostile pass:
    all nine sound readings of the point were rejected and the wrong control value kept)."""
    from pipeline.bundle.block import Prior
    b = _noisy(_block(count=120, seed=11), np.random.default_rng(12))
    truth = b.points.copy()
    ctl = np.array([3, 17, 40, 55, 80, 101])
    w = np.zeros((b.n_points, 3, 3))
    w[ctl] = np.eye(3) / 0.02 ** 2
    val = truth + np.random.default_rng(2).normal(0, 0.02, truth.shape)
    bad = 40
    val[bad, 2] += 1.0
    b.point_prior = Prior(val, w)
    for datum in ("none", "minimal"):      # the sound controls stay (the second pass: all six went at once)
        r = adjust(b, Options(robust="snooping", datum=datum))
        assert [x["point_id"] for x in r.rejected if x["kind"] == "control"] == [b.point_ids[bad]], datum
    res = adjust(b, Options(robust="snooping"))
    kinds = [(r["kind"], r["point_id"]) for r in res.rejected]
    assert ("control", b.point_ids[bad]) in kinds
    assert not any(r["kind"] == "reading" and r["point_id"] == b.point_ids[bad] for r in res.rejected)
    assert abs(res.sigma0 - 1.0) < 0.1
    assert abs(res.block.points[bad, 2] - truth[bad, 2]) < 0.05          # the readings put it back
    assert np.array_equal(b.point_prior.weight[bad], np.eye(3) / 0.02 ** 2)   # the caller's block untouched


def test_prior_test_statistic_is_chi2():
    """T of a sound prior is χ²(rank): residual and cofactor built from a known Σ₀ and Q."""
    from pipeline.bundle.snooping import prior_tests
    rng = np.random.default_rng(3)
    S0 = np.eye(3) * 4.0
    Q = np.diag([1.0, 2.0, 3.0])
    C = S0 - Q
    e = rng.multivariate_normal(np.zeros(3), C, 4000)
    T, dof, w = prior_tests(e, np.zeros_like(e), np.repeat(np.linalg.inv(S0)[None], 4000, 0),
                            np.repeat(Q[None], 4000, 0))
    assert (dof == 3).all() and abs(T.mean() - 3.0) < 5 * np.sqrt(6 / 4000)
    assert abs(np.mean(w > 3.29) - 0.001) < 0.003


def test_a_wrong_stellar_attitude_is_rejected_not_the_readings(strip):
    """One stellar attitude turned by 0.02 rad about its z axis (about 200 σ): its own test is worse
    than any reading of its photograph, so the attitude is rejected and the photograph's readings
    and distances kept (the hostile pass: 72 sound readings and 6 distances were rejected instead,
    at σ₀ 1.99)."""
    from pipeline.bundle.rotation import orientation
    st = strip.stellar
    i = 5
    R = st.rotations.copy()
    R[i] = orientation(0.0, 0.0, 0.02) @ R[i]
    d = strip.copy(stellar=replace(st, rotations=R))
    res = adjust(d, Options(datum="none", robust="snooping"))
    j = int(st.photos[i])
    assert [(r["kind"], r["photo_id"]) for r in res.rejected if r["kind"] == "stellar"] == [("stellar", strip.photo_ids[j])]
    assert not any(r["photo_id"] == strip.photo_ids[j] and r["kind"] in ("reading", "distance") for r in res.rejected)
    assert abs(res.sigma0 - 1.0) < 0.15
    assert st.photos.size == strip.stellar.photos.size == len(R)                # the caller's block untouched
