"""Least-squares matching (Gruen 1985) and the correlation search on synthetic images with known truth.

The texture is a sum of Gaussian blobs evaluated analytically, so the search image is the reference
seen through an exact affine map and shift; independent noise is added to both images.
"""
import numpy as np
import pytest

from framelets.lsm import _Spline, lsm_model, match, ncc_search, predicted_template, window_offsets

SIZE = 80


class Texture:
    def __init__(self, seed, n=260):
        rng = np.random.default_rng(seed)
        self.q = rng.uniform(0, SIZE, (n, 2))
        self.c = rng.normal(0, 1, n)
        self.s = rng.uniform(1.2, 3.0, n)

    def __call__(self, P):
        d2 = (P ** 2).sum(1)[:, None] + (self.q ** 2).sum(1)[None] - 2 * P @ self.q.T
        return np.exp(-d2 / (2 * self.s ** 2)) @ self.c


def pair(seed, A, t, p1=(40.0, 40.0), gain=1.0, offset=0.0):
    """Reference image and the search image where reference point p1 + x lies at t + A x."""
    f = Texture(seed)
    V, U = np.mgrid[0:SIZE, 0:SIZE]
    P = np.stack([U.ravel(), V.ravel()], 1).astype(float)
    img1 = f(P).reshape(SIZE, SIZE)
    img2 = offset + gain * f(np.asarray(p1) + (P - t) @ np.linalg.inv(A).T).reshape(SIZE, SIZE)
    return img1, img2


A_TRUE = np.array([[1.02, 0.03], [-0.02, 0.97]])
T_TRUE = np.array([41.37, 38.71])


@pytest.fixture(scope="module")
def images():
    return pair(3, A_TRUE, T_TRUE, gain=0.8, offset=0.3)


@pytest.mark.parametrize("relief", [None, "bump"])
def test_jacobian_against_finite_differences(images, relief):
    """Analytic partials of the model, the plain affine one and with the relief bump's q."""
    img1, img2 = images
    spline = _Spline(img2, 10, 10, 70, 70)
    x = window_offsets(6)
    p = np.array([40.3, 39.6, 1.01, 0.02, -0.01, 0.98, 0.1, 0.9])
    if relief:
        relief, p = (E_RELIEF, S_RELIEF), np.append(p, 0.4)
    _, J, _ = lsm_model(p, x, spline, relief)
    for k in range(len(p)):
        h = 1e-6 * max(1.0, abs(p[k]))
        dp = np.zeros_like(p)
        dp[k] = h
        num = (lsm_model(p + dp, x, spline, relief)[0] - lsm_model(p - dp, x, spline, relief)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, k], num, rtol=1e-5, atol=1e-7 * np.abs(num).max())


def test_noise_free_recovers_shift_affine_and_radiometry(images):
    img1, img2 = images
    m = match(img1, (40, 40), img2, T_TRUE + [2.4, -1.7], np.eye(2), 10, 5)
    assert m.ok, m.reason
    np.testing.assert_allclose(m.uv_px, T_TRUE, atol=2e-3)
    np.testing.assert_allclose(m.affine, A_TRUE, atol=2e-3)
    assert m.gain == pytest.approx(1 / 0.8, rel=1e-2)      # g1 = r0 + r1 g2: r1 = 1/gain
    assert m.ncc > 0.8 and m.ncc_final > 0.999


@pytest.mark.parametrize("weight_sigma_px", [None, 5.0])
def test_sigma_from_covariance_agrees_with_scatter(images, weight_sigma_px):
    """150 noisy realisations: the bias is below the scatter's error, the scatter matches σ — with
    a uniform window, and with Gaussian weights (the sandwich covariance)."""
    img1, img2 = images
    rng = np.random.default_rng(7)
    noise = 0.05 * img1.std()
    err, sd = [], []
    for _ in range(150):
        g1 = img1 + rng.normal(0, noise, img1.shape)
        g2 = img2 + rng.normal(0, noise * 0.8, img2.shape)
        m = match(g1, (40, 40), g2, T_TRUE + rng.uniform(-2, 2, 2), np.eye(2), 10, 5, weight_sigma_px=weight_sigma_px)
        assert m.ok, m.reason
        err.append(m.uv_px - T_TRUE)
        sd.append(np.sqrt(np.diag(m.cov_px)))
    err, sd = np.array(err), np.array(sd)
    scatter = err.std(0)
    # the standard error of a mean of 150 is scatter/√150; allow 4 of them and the bicubic
    # interpolation's bias of a few thousandths of a pixel
    assert np.all(np.abs(err.mean(0)) < 4 * scatter / np.sqrt(150) + 0.005)
    ratio = scatter / sd.mean(0)
    # a ratio's estimate from 150 draws is good to ≈ 6 %; Gruen's covariance ignores the noise in
    # the search image's gradients, which makes it ≈ 10–15 % optimistic here
    assert np.all((ratio > 0.85) & (ratio < 1.35)), ratio


def test_reversed_sweep_and_predicted_template(images):
    """A search scan whose columns run the other way (a reversed framelet) matches through the
    predicted affine, and the template resampled into its geometry correlates."""
    A = np.array([[-1.0, 0.0], [0.0, 1.0]]) @ A_TRUE
    t = np.array([38.2, 41.6])
    img1, img2 = pair(5, A, t)
    tpl = predicted_template(img1, (40, 40), np.diag([-1.0, 1.0]), 10)
    uv, peak, _ = ncc_search(tpl, img2, t + [2, 2], 5)
    assert peak > 0.9 and np.hypot(*(uv - t)) < 0.5
    m = match(img1, (40, 40), img2, t + [2, 2], np.diag([-1.0, 1.0]), 10, 5)
    assert m.ok, m.reason
    np.testing.assert_allclose(m.uv_px, t, atol=2e-3)


def test_refusals(images):
    img1, img2 = images
    flat = np.full_like(img2, 0.5)
    assert not match(img1, (40, 40), flat, T_TRUE, np.eye(2), 10, 5).ok
    other = pair(11, A_TRUE, T_TRUE)[1]          # a different texture: no correlation
    m = match(img1, (40, 40), other, T_TRUE, np.eye(2), 10, 5)
    assert not m.ok and m.reason
    m = match(img1, (40, 40), img2, (5, 5), np.eye(2), 10, 5)     # the search leaves the scan
    assert not m.ok and "leaves" in m.reason
    # a periodic texture: the second peak is as high as the first
    u = np.arange(SIZE)
    stripes = np.sin(2 * np.pi * u / 9.0)[None, :] * np.ones((SIZE, 1)) + 0.01 * np.sin(u)[:, None]
    m = match(stripes, (40, 40), stripes, (41, 40), np.eye(2), 10, 8)
    assert not m.ok


E_RELIEF = np.array([0.3, 0.95]) / np.hypot(0.3, 0.95)
S_RELIEF, Q_RELIEF = 3.0, 0.9


def _bump_pair(seed):
    """The search image of a window whose centre is a bump of relief: reference point p1 + x lies
    at t + A x + q·exp(−|x|²/2s²)·e (a small crater moves, between two views, against its plain)."""
    f = Texture(seed)
    V, U = np.mgrid[0:SIZE, 0:SIZE]
    y = np.stack([U.ravel(), V.ravel()], 1).astype(float)
    Ainv = np.linalg.inv(A_TRUE)
    x = (y - T_TRUE) @ Ainv.T
    for _ in range(60):                      # the warp's inverse by fixed point (the bump is small)
        phi = np.exp(-0.5 * (x ** 2).sum(1) / S_RELIEF ** 2)
        x = (y - T_TRUE - Q_RELIEF * phi[:, None] * E_RELIEF) @ Ainv.T
    P = np.stack([U.ravel(), V.ravel()], 1).astype(float)
    return f(P).reshape(SIZE, SIZE), f(np.array([40.0, 40.0]) + x).reshape(SIZE, SIZE)


def test_relief_bump_matched_at_the_centre():
    """A plane (the affine model) matches the bump's window at its mean plane: the centre's
    conjugate t + q e is missed by a good part of q along e; with the bump in the model it is
    found, and the scatter over noisy realisations agrees with the stated σ."""
    img1, img2 = _bump_pair(11)
    true = T_TRUE + Q_RELIEF * E_RELIEF
    plain = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5)
    bump = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5, relief=(E_RELIEF, S_RELIEF))
    assert plain.ok and bump.ok, (plain.reason, bump.reason)
    assert abs((plain.uv_px - true) @ E_RELIEF) > 0.25 * Q_RELIEF       # the plane's bias along e
    np.testing.assert_allclose(bump.uv_px, true, atol=0.02)
    rng = np.random.default_rng(4)
    noise = 0.05 * img1.std()
    err, sd = [], []
    for _ in range(100):
        m = match(img1 + rng.normal(0, noise, img1.shape), (40, 40), img2 + rng.normal(0, noise, img2.shape),
                  T_TRUE + rng.uniform(-1, 1, 2), np.eye(2), 10, 5, relief=(E_RELIEF, S_RELIEF))
        assert m.ok, m.reason
        err.append(m.uv_px - true)
        sd.append(np.sqrt(np.diag(m.cov_px)))
    err, sd = np.array(err), np.array(sd)
    assert np.all(np.abs(err.mean(0)) < 4 * err.std(0) / 10 + 0.01)
    ratio = err.std(0) / sd.mean(0)
    # a ratio from 100 draws is good to ≈ 7 %: the plain model's ≈ 1.1 (its σ 10–15 % optimistic) ± 4 of them
    assert np.all((ratio > 0.8) & (ratio < 1.4)), ratio


def test_resample_on_a_crop_equals_the_whole_image():
    """``resample`` converts only the crop about its points: the samples equal bilinear remapping of
    the whole float32 image, in the interior, on the last pixels and beyond them (NaN), and a
    float16 scan (the measuring's cache) gives the same to its rounding."""
    import cv2
    from framelets.lsm import resample
    img = pair(3, A_TRUE, T_TRUE)[0].astype(np.float32)
    rng = np.random.default_rng(5)
    pts = np.vstack([rng.uniform(-2, SIZE + 1, (400, 2)), [[0, 0], [SIZE - 1, SIZE - 1], [SIZE - 1.5, 3.25],
                                                           [SIZE - 0.5, 10], [-0.5, 10], [10, SIZE - 1.0]]])
    want = cv2.remap(img, pts[:, 0].astype(np.float32).reshape(1, -1), pts[:, 1].astype(np.float32).reshape(1, -1),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan).ravel()
    got = resample(img, pts)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(want)], want[~np.isnan(want)], rtol=0, atol=1e-5)
    for sub in (pts[:3] + 20, pts[400:]):        # a small interior window; the edge points alone
        w = cv2.remap(img, sub[:, 0].astype(np.float32).reshape(1, -1), sub[:, 1].astype(np.float32).reshape(1, -1),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan).ravel()
        np.testing.assert_allclose(resample(img, sub), w, rtol=0, atol=1e-5, equal_nan=True)
    half = resample(img.astype(np.float16), pts)
    scale = float(np.abs(img).max())
    np.testing.assert_allclose(half[~np.isnan(want)], want[~np.isnan(want)], rtol=0, atol=scale * 2 ** -10)
    assert np.all(np.isnan(resample(img, np.array([[SIZE + 5.0, 3.0], [-4.0, -4.0]]))))


def test_common_bump_against_truth_and_noise():
    """β from matches q_k = β c_k + ε_k (σ_k known): unbiased, its scatter over draws equal to the
    stated variance 1/Σ(c²/σ²), and a match of tiny parallax hardly weighs."""
    from framelets.lsm import common_bump
    rng = np.random.default_rng(8)
    c = np.array([0.05, 0.4, 0.9, 1.3, 1.8])
    sd = np.array([0.3, 0.25, 0.3, 0.35, 0.4])
    beta_true = -0.7
    draws = [common_bump(beta_true * c + rng.normal(0, sd), sd ** 2, c) for _ in range(4000)]
    b, v = np.array(draws).T
    assert np.allclose(v, 1 / np.sum(c * c / sd ** 2))
    assert abs(b.mean() - beta_true) < 4 * np.sqrt(v[0] / len(b))
    assert abs(b.std() / np.sqrt(v[0]) - 1) < 4 / np.sqrt(2 * len(b))
    # the near match's q moved by 1 px moves β by its weight c₀/σ₀² over Σ c²/σ²: 0.012 of a px
    b0 = common_bump(beta_true * c, sd ** 2, c)[0]
    q = beta_true * c
    q[0] += 1.0
    np.testing.assert_allclose(common_bump(q, sd ** 2, c)[0] - b0, c[0] / sd[0] ** 2 / np.sum(c * c / sd ** 2),
                               rtol=1e-9)
    assert c[0] / sd[0] ** 2 / np.sum(c * c / sd ** 2) < 0.02


def test_relief_bump_given_finds_the_centre_with_less_noise():
    """With the bump's move q given (its true value) instead of estimated, the match finds the
    centre's conjugate t + q e as well, with a smaller σ along e; the model's partials with q
    given are the plain model's (eight columns) and check against finite differences."""
    img1, img2 = _bump_pair(11)
    true = T_TRUE + Q_RELIEF * E_RELIEF
    free = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5, relief=(E_RELIEF, S_RELIEF))
    given = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5,
                  relief=(E_RELIEF, S_RELIEF, Q_RELIEF))
    assert free.ok and given.ok, (free.reason, given.reason)
    np.testing.assert_allclose(given.uv_px, true, atol=0.02)
    assert given.relief_px == Q_RELIEF and given.relief_var_px2 == 0.0 and free.relief_var_px2 > 0
    s_free = E_RELIEF @ free.cov_px @ E_RELIEF
    s_given = E_RELIEF @ given.cov_px @ E_RELIEF
    assert s_given < 0.8 * s_free
    x = window_offsets(10)
    spline = _Spline(img2, 0, 0, SIZE, SIZE)
    p = np.concatenate([T_TRUE, A_TRUE.ravel(), [0.1, 1.05]])
    _, J, _ = lsm_model(p, x, spline, (E_RELIEF, S_RELIEF, Q_RELIEF))
    assert J.shape[1] == 8
    for k in range(8):
        dp = np.zeros(8)
        dp[k] = 1e-5
        num = (lsm_model(p + dp, x, spline, (E_RELIEF, S_RELIEF, Q_RELIEF))[0]
               - lsm_model(p - dp, x, spline, (E_RELIEF, S_RELIEF, Q_RELIEF))[0]) / 2e-5
        np.testing.assert_allclose(J[:, k], num, rtol=1e-4, atol=1e-6 * np.abs(num).max())


def test_holding_the_bump_afterwards_equals_matching_with_it_given():
    """``Match.with_relief``: the free-bump match with q then held (the linearised solution of
    its own normal equations) equals matching again with q given: in the point to 0.01 px for the
    true q and for one 0.5 px off, and in its covariance to 15 % for the true q (noisy images:
    off the true q, the given match's residuals carry the wrong bump, the held one's do not)."""
    img1, img2 = _bump_pair(11)
    rng = np.random.default_rng(9)
    noise = 0.05 * img1.std()
    img1, img2 = img1 + rng.normal(0, noise, img1.shape), img2 + rng.normal(0, noise, img2.shape)
    free = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5, relief=(E_RELIEF, S_RELIEF))
    assert free.ok, free.reason
    for q in (Q_RELIEF, Q_RELIEF + 0.5):
        given = match(img1, (40, 40), img2, T_TRUE + [1.2, -0.8], np.eye(2), 10, 5, relief=(E_RELIEF, S_RELIEF, q))
        held = free.with_relief(q, E_RELIEF)
        assert given.ok and held.relief_px == q and held.relief_var_px2 == 0.0
        np.testing.assert_allclose(held.uv_px, given.uv_px, atol=0.01)
        if q == Q_RELIEF:
            np.testing.assert_allclose(np.sqrt(np.diag(held.cov_px)), np.sqrt(np.diag(given.cov_px)), rtol=0.15)
