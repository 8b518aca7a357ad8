"""Monte Carlo of the self-calibrating bundle: the scatter of every inner-cone parameter over 200
noisy trials against the σ the adjustment predicts, and the injected calibration recovered.

With N = 200 trials the sample standard deviation of a normal variable has a relative σ of
1/√(2N) = 5 %, so each ratio scatter/σ is tested within 3 × 5 % = 15 %; the 1000-trial run of
``samples/calibrate/montecarlo-convergent-50mm.toml`` (precision.json's ``montecarlo`` block) is
the one that shows every ratio within 10 %.

The mean error of N estimates has the σ of one over √N; an unbiased estimator keeps every mean
error within a few of those. Kenefick's eq. 1 with the distortion evaluated at the measured
coordinates is not unbiased (its noise is G·ε, so small G is favoured): the test shows the bias in
k₁ under that form and its absence under the forward model.
"""
import numpy as np
import pytest

from pipeline.bundle.collinearity import INNER
from pipeline.synthetic.precision import Design, build_block, monte_carlo, precision

TRUE = (0.020, -0.015, 50.0, -4e-6, 2e-9, 0.0, 3e-6, -2e-6)
N = 200


@pytest.fixture(scope="module")
def run():
    d = Design(focal_mm=50.0, format_mm=(55.0, 55.0), balance_radius_mm=30.0, count=40, relief_km=2.0,
               sigma_image_um=15.0, inner_truth=TRUE, free=("xp", "yp", "c", "k1", "k2", "p1", "p2"))
    block = build_block(d, np.random.default_rng(4))
    sig, res, _ = precision(d, block)
    mc = monte_carlo(d, N, 5, block)
    return d, sig, res, mc


def test_scatter_matches_predicted_sigma(run):
    d, sig, res, mc = run
    sd = np.sqrt(np.diag(res.inner_cofactor))
    tol = 3 / np.sqrt(2 * N)
    for i, name in enumerate(INNER):
        if sd[i] > 0:
            assert mc["inner_scatter"][name] / sd[i] == pytest.approx(1.0, abs=tol), name
    for k in ("xp", "yp", "c_balanced", "delta_balanced_corner"):
        assert mc["scatter_um"][k] / sig[k] == pytest.approx(1.0, abs=tol), k


def test_injected_calibration_recovered_within_3_sigma(run):
    d, sig, res, mc = run
    free = np.flatnonzero(res.block.inner_free)
    Q = res.inner_cofactor[np.ix_(free, free)]
    err = mc["estimates"][:, free] - np.asarray(TRUE)[free]
    within = np.abs(err) < 3 * np.sqrt(np.diag(Q))
    assert within.mean() > 0.99                               # 99.73 % expected
    m2 = np.einsum("ti,ij,tj->t", err, np.linalg.inv(Q), err)
    assert np.mean(m2) == pytest.approx(free.size, abs=4 * np.sqrt(2 * free.size / N))   # E χ²_k = k


def test_forward_model_unbiased_kenefick_form_biased(run):
    d, sig, res, mc = run
    sd = np.sqrt(np.diag(res.inner_cofactor))
    z = {n: mc["inner_mean_error"][n] / (sd[i] / np.sqrt(N)) for i, n in enumerate(INNER) if sd[i] > 0}
    # 7 parameters: all within 3.5 σ of the mean (two-sided 5e-4 each)
    assert all(abs(v) < 3.5 for v in z.values()), z
    c_prime = mc["bias_um"]["c_balanced"] / (sig["c_balanced"] / np.sqrt(N))
    assert abs(c_prime) < 3.5
    lit = monte_carlo(d, N, 5, build_block(d, np.random.default_rng(4)), model="kenefick")
    zk = lit["inner_mean_error"]["k1"] / (sd[INNER.index("k1")] / np.sqrt(N))
    # 1000 trials of the sample design: k1 at −12.6 σ of the mean, so about −5.6 at 200; > 3 required
    assert zk < -3.0, zk
