"""Self-calibrating bundle solver on synthetic convergent blocks with known truth and noise.

Tolerances follow from the error model: an inner-cone estimate's Mahalanobis distance from the
truth is χ²₈ (99.9 % point 26.1); σ₀ of r redundant observations has σ ≈ 1/√(2r).
"""
import numpy as np
import pytest

from pipeline.bundle.block import Prior
from pipeline.bundle.collinearity import INNER
from pipeline.bundle.datum import null_space
from pipeline.synthetic.precision import Design, build_block
from pipeline.bundle.solver import Options, adjust
from pipeline.errors import SolutionError

from bundle_dense import dense_jacobian

TRUE_INNER = (0.020, -0.015, 50.0, -4e-6, 2e-9, 0.0, 3e-6, -2e-6)
CHI2_8_999 = 26.12


def _design(**kw):
    base = dict(focal_mm=50.0, format_mm=(55.0, 55.0), balance_radius_mm=30.0, count=120, relief_km=2.0,
                sigma_image_um=15.0, inner_truth=TRUE_INNER, free=("xp", "yp", "c", "k1", "k2", "p1", "p2"))
    base.update(kw)
    return Design(**base)


def _noisy(block, rng, perturb=True):
    b = block.copy(xy_mm=block.xy_mm + rng.normal(0, 1, block.xy_mm.shape) * block.sigma_mm[:, None])
    if perturb:
        b.exterior[:, :3] += rng.normal(0, 2e-3, b.exterior[:, :3].shape)
        b.exterior[:, 3:] += rng.normal(0, 0.2, b.exterior[:, 3:].shape)
        b.points += rng.normal(0, 0.2, b.points.shape)
        b.inner[2] += 0.3
        b.inner[3:] = 0.0
    return b


@pytest.fixture(scope="module")
def block():
    return build_block(_design(), np.random.default_rng(11))


@pytest.fixture(scope="module")
def solved(block):
    b = _noisy(block, np.random.default_rng(12))
    return b, adjust(b, Options(datum="minimal"))


def _mahalanobis(res, truth):
    free = np.flatnonzero(res.block.inner_free)
    d = (res.block.inner - np.asarray(truth))[free]
    return float(d @ np.linalg.solve(res.inner_covariance[np.ix_(free, free)], d))


def test_recovers_injected_calibration(solved):
    b, res = solved
    assert res.converged
    assert _mahalanobis(res, TRUE_INNER) < CHI2_8_999
    r = res.redundancy
    assert abs(res.sigma0 - 1.0) < 4 / np.sqrt(2 * r)
    assert res.block.inner[5] == 0.0                       # k3 fixed
    assert res.inner_covariance[5, 5] == 0.0
    assert len(res.history) >= 2 and res.history[-1]["sigma0"] <= res.history[0]["sigma0"]


def test_dense_and_sparse_agree(solved):
    b, res = solved
    sp = adjust(b, Options(datum="minimal", dense_max=0))
    np.testing.assert_allclose(sp.block.inner, res.block.inner, rtol=0, atol=1e-9 * np.abs(res.block.inner).max())
    np.testing.assert_allclose(sp.inner_covariance, res.inner_covariance, rtol=1e-6, atol=1e-20)
    assert sp.sigma0 == pytest.approx(res.sigma0, rel=1e-9)


def test_inner_datum_same_calibration_and_constraints_hold(solved):
    b, res = solved
    inn = adjust(b, Options(datum="inner", covariance_photos=(0,), covariance_points=(0, 5)))
    np.testing.assert_allclose(inn.block.inner, res.block.inner, atol=1e-8 * abs(res.block.inner[2]))
    np.testing.assert_allclose(inn.inner_covariance, res.inner_covariance, rtol=1e-5, atol=1e-20)
    assert inn.sigma0 == pytest.approx(res.sigma0, rel=1e-6)
    _, Gp = null_space(inn.block.exterior, inn.block.points)
    # corrections from the approximations carry no translation, rotation or scale
    dx = inn.block.points - b.points
    g = np.einsum("pak,pa->k", Gp, dx) / np.sqrt(np.einsum("pak,pak->k", Gp, Gp))
    assert np.abs(g).max() < 1e-6 * np.linalg.norm(dx)
    # S-transformed covariances: positive definite, and a point's covariance no longer zero anywhere
    for c in list(inn.exterior_covariance.values()) + list(inn.point_covariance.values()):
        assert np.all(np.linalg.eigvalsh(c) > 0)


def test_minimal_datum_fixes_exposure(solved):
    b, res = solved
    fixed = np.flatnonzero(res.block.exterior_fixed.all(1))
    assert fixed.size == 1
    j = fixed[0]
    np.testing.assert_array_equal(res.block.exterior[j], b.exterior[j])


def test_prior_on_inner_cone_pulls_estimate(block):
    b = _noisy(block, np.random.default_rng(13))
    value = np.array(TRUE_INNER)
    value[0] += 0.05                           # a wrong principal point, observed with 1 µm
    cov = np.diag([1e-6 ** 2, 1e-6 ** 2] + [1.0] * 6)
    b.inner_prior = Prior.from_covariance(value, cov)
    res = adjust(b)
    assert res.block.inner[0] == pytest.approx(value[0], abs=5e-6)
    assert np.sqrt(res.inner_covariance[0, 0]) < 1.1e-6


def test_exterior_priors_define_the_datum(block):
    b = _noisy(block, np.random.default_rng(14), perturb=False)
    cov = np.diag([1e-4 ** 2] * 3 + [0.01 ** 2] * 3)
    truth_ext = block.exterior.copy()
    b.exterior_prior = Prior.from_covariance(truth_ext, np.broadcast_to(cov, (b.n_photos, 6, 6)))
    res = adjust(b, Options(datum="none", covariance_photos=(1,)))
    assert res.converged
    assert _mahalanobis(res, TRUE_INNER) < CHI2_8_999
    assert np.abs(res.block.exterior[:, 3:] - truth_ext[:, 3:]).max() < 0.05


def test_unconstrained_datum_is_diagnosed(block):
    b = _noisy(block, np.random.default_rng(15), perturb=False)
    with pytest.raises(SolutionError, match="datum is undefined"):
        adjust(b, Options(datum="none"))


def test_singular_system_is_diagnosed(block):
    """A datum of priors on one exposure only leaves the scale free: a clear message."""
    b = _noisy(block, np.random.default_rng(16), perturb=False)
    w = np.zeros((b.n_photos, 6, 6))
    w[0] = np.eye(6) * 1e12                    # σ 1 µrad, 1 mm: position and attitude fixed, scale free
    b.exterior_prior = Prior(b.exterior.copy(), w)
    with pytest.raises(SolutionError, match="singular") as e:
        adjust(b, Options(datum="none"))
    assert "null direction" in str(e.value) or "singular at" in str(e.value)


def test_point_on_one_photograph_is_dropped_and_named(block):
    b = _noisy(block, np.random.default_rng(17), perturb=False)
    lone = np.flatnonzero(b.point == 3)
    keep = np.ones(b.n_obs, bool)
    keep[lone[1:]] = False
    b = b.copy(photo=b.photo[keep], point=b.point[keep], xy_mm=b.xy_mm[keep], sigma_mm=b.sigma_mm[keep])
    res = adjust(b)
    assert any("one photograph only" in n and "Q4" in n for n in res.diagnostics)
    assert np.isnan(res.residuals_mm[lone[0]]).all() and not res.used[lone[0]]
    assert np.all(np.isfinite(res.inner_sigma))


def test_robust_rejects_blunders_and_reports_them(block):
    rng = np.random.default_rng(18)
    b = _noisy(block, rng)
    bad = rng.choice(b.n_obs, 6, replace=False)
    b.xy_mm[bad] += rng.choice([-1, 1], (6, 2)) * 0.5           # 0.5 mm: 33 σ
    res = adjust(b, Options(robust="huber"))
    found = {r["reading"] for r in res.rejected}
    assert set(bad.tolist()) <= found
    assert len(found) <= 6 + 5                                   # a 4σ₀ cut rejects ~0.03 % of good readings
    assert _mahalanobis(res, TRUE_INNER) < CHI2_8_999
    assert abs(res.sigma0 - 1.0) < 0.1
    plain = adjust(b)
    assert plain.sigma0 > 3                                      # without it the blunders dominate


def test_functional_variance_against_the_dense_inverse():
    """hᵀN⁻¹h of a function of the points (the mean radius's gradient here) through the Schur
    complement equals the dense normal matrix's, built from the Jacobians column by column."""
    from pipeline.bundle.collinearity import evaluate
    from pipeline.synthetic.precision import Design, build_block
    from pipeline.bundle.solver import Options, _Problem, _apply_datum
    from pipeline.bundle.cholesky import Factor
    d = Design(focal_mm=50.0, format_mm=(55.0, 55.0), balance_radius_mm=30.0, count=15, relief_km=2.0,
               sigma_image_um=15.0, free=("xp", "yp", "c", "k1"))
    b = build_block(d, np.random.default_rng(7))
    _apply_datum(b, Options())
    pb = _Problem(b, Options())
    red, _ = pb.reduced(b.inner, b.exterior, b.points, 0.0)
    m, n = b.n_photos, b.n_points
    F, Ji, Je, Jp, _ = evaluate(b.inner, b.exterior, b.points, b.photo, b.point, b.xy_mm)
    J = dense_jacobian(Ji, Je, Jp, b.photo, b.point, 1.0 / b.sigma_mm, pb.fi, pb.fe, pb.fp, m, n)
    free = np.r_[pb.fi, pb.fe.ravel(), pb.fp.ravel()]
    N = J.T @ J + np.diag(1.0 - free)
    h = np.zeros((n, 3))
    r = np.linalg.norm(b.points, axis=1)
    h[:] = b.points / r[:, None] / n
    dense = np.r_[np.zeros(8 + 6 * m), h.ravel()]
    expected = dense @ np.linalg.solve(N, dense)
    solve = Factor(red.S).solve
    got = red.functional_variance(solve, h, m)
    assert got == pytest.approx(expected, rel=1e-8)
    # one function per point (its radial direction): diag(own) + Tᵀ S⁻¹ T is the dense inverse's
    # block of the radii, off-diagonal (the common part) included
    u = b.points / r[:, None]
    own, T = red.point_functionals(u)
    H = np.zeros((8 + 6 * m + 3 * n, n))
    H[8 + 6 * m + 3 * np.arange(n)[:, None] + np.arange(3), np.arange(n)[:, None]] = u
    dense_cov = H.T @ np.linalg.solve(N, H)
    assert np.allclose(np.diag(own) + T.T @ solve(T), dense_cov, rtol=1e-8, atol=1e-12 * np.abs(dense_cov).max())
    assert np.allclose(own, np.einsum("pa,pab,pb->p", u, red.Vinv, u))


@pytest.mark.parametrize("spans", [1, 2, 3])
@pytest.mark.parametrize("dense", [True, False])
def test_reduced_system_is_the_schur_complement_of_the_dense_normals(spans, dense):
    """The compiled elimination (:func:`reduce_normals`) against the dense normal matrix built
    column by column: S = N_cc − N_cp N_pp⁻¹ N_pc and its right-hand side, with readings in a
    shuffled order, one point read twice on one photograph, uneven weights, fixed parameters, point
    priors and Marquardt damping; in one span of points and split into several (run in parallel);
    back-substitution against the dense solution."""
    from pipeline.bundle.collinearity import evaluate
    from pipeline.bundle.normal import Structure, reduce_normals
    rng = np.random.default_rng(4)
    b = _noisy(build_block(_design(count=30), np.random.default_rng(9)), rng)
    extra = int(np.flatnonzero(np.bincount(b.point) >= 3)[0])         # read again on one of its photographs
    k0 = int(np.flatnonzero(b.point == extra)[0])
    perm = rng.permutation(b.n_obs + 1)
    photo = np.r_[b.photo, b.photo[k0]][perm]
    point = np.r_[b.point, b.point[k0]][perm]
    xy = np.r_[b.xy_mm, b.xy_mm[k0:k0 + 1] + 0.01][perm]
    sigma = np.r_[b.sigma_mm, b.sigma_mm[k0]][perm]
    m, n, N = b.n_photos, b.n_points, photo.size
    F, Ji, Je, Jp, _ = evaluate(b.inner, b.exterior, b.points, photo, point, xy)
    w = rng.uniform(0.5, 1.5, N) / sigma
    fi = np.array([1, 1, 1, 1, 0, 0, 1, 0.0])
    fe = np.ones((m, 6))
    fe[0] = 0.0
    fe[1, 3] = 0.0
    fp = np.ones((n, 3))
    V0 = np.zeros((n, 3, 3))
    V0[:5] = np.eye(3) * 4.0                                           # five points observed a priori
    gp0 = rng.normal(0, 1, (n, 3)) * (np.arange(n) < 5)[:, None]
    pri = {"C0": np.diag(1.0 - fi), "g0": np.zeros(8), "U0": np.einsum("ja,ab->jab", 1.0 - fe, np.eye(6)),
           "ge": np.zeros((m, 6)), "V0": V0, "gp": gp0}
    lam = 1e-3
    red = reduce_normals(F, Ji, Je, Jp, photo, point, Structure.of(photo, point, m, n), pri, lam, dense, w, fi, fe,
                         fp, spans)
    # the dense system
    nc, k = 8 + 6 * m, 8 + 6 * m + 3 * n
    J = dense_jacobian(Ji, Je, Jp, photo, point, w, fi, fe, fp, m, n)
    Nm = J.T @ J
    Nm[:nc, :nc] += np.diag(np.r_[1.0 - fi, (1.0 - fe).ravel()])
    for p in range(n):
        Nm[nc + 3 * p:nc + 3 * p + 3, nc + 3 * p:nc + 3 * p + 3] += V0[p]
    Nm[np.arange(k), np.arange(k)] *= 1.0 + lam
    g = -J.T @ (F * w[:, None]).ravel()
    g[nc:] += gp0.ravel()
    Spp_inv = np.linalg.inv(Nm[nc:, nc:])
    S_ref = Nm[:nc, :nc] - Nm[:nc, nc:] @ Spp_inv @ Nm[nc:, :nc]
    r_ref = g[:nc] - Nm[:nc, nc:] @ Spp_inv @ g[nc:]
    S = red.S if dense else red.S.toarray()
    scale = np.abs(S_ref).max()
    assert np.allclose(S, S_ref, rtol=1e-9, atol=1e-11 * scale)
    assert np.allclose(red.rhs, r_ref, rtol=1e-9, atol=1e-11 * np.abs(r_ref).max())
    x = np.linalg.solve(Nm, g)
    dp = red.back_substitute(x[:nc])
    assert np.allclose(dp.ravel(), x[nc:], rtol=1e-7, atol=1e-9 * np.abs(x[nc:]).max())
