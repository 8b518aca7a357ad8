"""Exposure times on one camera cycle bounded by their truncation (pipeline/bundle/cycle.py): the
polygon's moments, the truth inside it, its calibration over draws, and what it refuses."""
import numpy as np
import pytest

from pipeline.bundle.cycle import _moments, cycle_posterior

D = 0.1


def _recorded(tau0, tau1, n, rng=None, jitter=0.0):
    t = tau0 + tau1 * np.arange(n)
    if jitter:
        t = t + rng.uniform(-jitter, jitter, n)
    return t, np.floor(t / D) * D


def test_moments_of_a_square_and_a_triangle():
    _, c, C = _moments(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float))
    np.testing.assert_allclose(c, [0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(C, np.eye(2) / 12, atol=1e-15)
    area, c, C = _moments(np.array([[0, 0], [1, 0], [0, 1]], float))
    assert area == pytest.approx(0.5)
    np.testing.assert_allclose(c, [1 / 3, 1 / 3], atol=1e-15)
    np.testing.assert_allclose(C, [[1 / 18, -1 / 36], [-1 / 36, 1 / 18]], atol=1e-15)


@pytest.mark.parametrize("interval_s", [3.1955, 3.07, 2.9431, 3.0])
def test_truth_is_inside_and_the_moments_are_the_polygons(interval_s):
    """The true (τ₀, τ₁) satisfies every bound; centroid and covariance agree with uniform samples of
    the polygon drawn by rejection (to 5 σ of the samples' means and variances)."""
    rng = np.random.default_rng(7)
    t, r = _recorded(1000.0 + rng.uniform(), interval_s, 15)
    cyc = cycle_posterior(r, D)
    assert cyc is not None
    k = cyc.index
    tau = np.array([t[0], interval_s])
    assert np.all(r <= tau[0] + tau[1] * k + 1e-12) and np.all(tau[0] + tau[1] * k < r + D)
    lo, hi = cyc.vertices_s.min(0), cyc.vertices_s.max(0)
    x = rng.uniform(lo, hi, (400000, 2))
    inside = np.all((r[None] <= x[:, :1] + x[:, 1:] * k) & (x[:, :1] + x[:, 1:] * k < r[None] + D), axis=1)
    s = x[inside]
    assert s.shape[0] > 2000
    sd = np.sqrt(np.diag(cyc.covariance_s2))
    np.testing.assert_array_less(np.abs(s.mean(0) - [cyc.tau0_s, cyc.tau1_s]), 5 * sd / np.sqrt(s.shape[0]))
    # the sampling σ of a sample covariance, (σᵢ²σⱼ² + σᵢⱼ²)/n (Gaussian; a uniform's tails are lighter)
    C = cyc.covariance_s2
    tol = 5 * np.sqrt((np.outer(sd, sd) ** 2 + C ** 2) / s.shape[0])
    np.testing.assert_array_less(np.abs(np.cov(s.T) - C), tol)


def test_the_posterior_is_calibrated_over_draws_of_phase_and_interval():
    """(τ − centroid)ᵀ C⁻¹ (τ − centroid) has mean 2 for a uniform posterior in two dimensions; over
    400 draws of the phase and the interval (flat, as the posterior assumes) within 4 σ (σ of the
    mean 0.063, from the square's variance 1.6 of d²)."""
    rng = np.random.default_rng(3)
    d2 = []
    for _ in range(400):
        tau = np.array([1000.0 + rng.uniform(), 3.0 + rng.uniform(0.0, 0.2)])
        t, r = _recorded(tau[0], tau[1], 15)
        cyc = cycle_posterior(r, D)
        e = tau - [cyc.tau0_s, cyc.tau1_s]
        d2.append(e @ np.linalg.solve(cyc.covariance_s2, e))
    assert abs(np.mean(d2) - 2.0) < 4 * 0.063, np.mean(d2)


def test_a_ramp_is_wide_and_a_generic_interval_narrow():
    """Near a multiple of Δ the truncation errors are a ramp the times cannot tell from the interval.
    Where the ramp does not wrap within the sequence the polygon is a parallelogram whose τ₁
    marginal is a triangle of half-width Δ/(N − 1): σ = Δ/((N − 1)√6), 1.69× the independent
    errors' Δ/√12 / √Σ(k − k̄)² = Δ/√(N(N² − 1)) on 15 exposures. The first and last exposures
    alone bound any polygon's τ₁ to a width 2Δ/(N − 1), which the ramp fills; a generic interval's
    other bounds cut it further, so its σ is below the ramp's."""
    n = 15
    t, r = _recorded(1000.37, 3.1955, n)
    e = t - r
    assert np.all(np.diff(e) < 0)                    # one ramp, no wrap: the case the formula is for
    ramp = cycle_posterior(r, D)
    generic = cycle_posterior(_recorded(1000.37, 3.07, n)[1], D)
    s_ramp, s_gen = np.sqrt(ramp.covariance_s2[1, 1]), np.sqrt(generic.covariance_s2[1, 1])
    indep = D / np.sqrt(n * (n * n - 1))
    assert s_ramp == pytest.approx(D / ((n - 1) * np.sqrt(6)), rel=1e-9)
    assert s_ramp > indep
    width = np.ptp(generic.vertices_s[:, 1])
    assert width <= 2 * D / (n - 1) + 1e-12 and s_gen < s_ramp, (width, s_gen, s_ramp)


def test_times_of_no_one_cycle_and_bad_arguments():
    rng = np.random.default_rng(5)
    _, r = _recorded(1000.0, 3.07, 15, rng, jitter=0.4)        # jitter 4 Δ: no one interval fits
    assert cycle_posterior(r, D) is None
    assert cycle_posterior([1000.0, 1003.1, 1003.0], D) is None   # out of order
    assert cycle_posterior([1000.0, 1000.0], D) is None           # the same time twice
    two = cycle_posterior([1000.0, 1003.1], D)                    # two exposures: a parallelogram
    assert two is not None and np.isfinite(two.covariance_s2).all()
    for bad in (([1000.0], D), ([1000.0, 1003.0], 0.0), ([1000.0, np.nan], D), ([1000.0, 1003.0], -D)):
        with pytest.raises(ValueError):
            cycle_posterior(*bad)
    # a gap: the missing exposure's place is kept
    t, r = _recorded(1000.05, 3.07, 6)
    cyc = cycle_posterior(np.delete(r, 3), D)
    assert cyc.index.tolist() == [0, 1, 2, 4, 5]
    assert abs(cyc.tau1_s - 3.07) < 5 * np.sqrt(cyc.covariance_s2[1, 1])
