"""Orbit-bound exposure stations (Light 1972b eq. 5c): the variational partials against central
differences, their signs and limits one by one, and station covariances from orbit terms."""
import numpy as np
import pytest

from pipeline.bundle.orbitbound import covariance_from_orbit_terms, orbit_axes, stations
from pipeline.moon import GM_KM3_S2
from pipeline.orbit import propagate, propagate_with_partials

# a Lunar Orbiter-like state: 1800 km from the centre, inclined, slightly eccentric
STATE = np.array([1800.0, 120.0, 30.0, -0.1, 1.55, 0.4])
DT = np.array([-300.0, -20.0, 0.0, 15.0, 400.0])


def test_propagation_with_partials_is_propagation():
    S, _ = propagate_with_partials(STATE, DT)
    np.testing.assert_allclose(S, propagate(STATE, DT), atol=1e-9)


def test_state_partials_against_central_differences():
    _, P = propagate_with_partials(STATE, DT)
    fd = np.empty_like(P)
    for k in range(6):
        h = 1e-3 if k < 3 else 1e-6
        e = np.zeros(6)
        e[k] = h
        fd[:, :, k] = (propagate(STATE + e, DT) - propagate(STATE - e, DT)) / (2 * h)
    # the integrator's 1e-12 relative tolerance over steps of 1e-3 km: 1e-9/1e-3 ≈ 1e-6 of |P| ≈ 400
    np.testing.assert_allclose(P, fd, atol=2e-6 * np.abs(P).max())


def test_partials_at_the_epoch_are_the_identity():
    # the two frame turns cancel at dt = 0: ∂(r, v)_bf/∂(r, v)_bf = I, also for dt = −0
    for z in (0.0, -0.0):
        S, P = propagate_with_partials(STATE, [z])
        np.testing.assert_allclose(S[0], STATE, atol=1e-15)
        np.testing.assert_allclose(P[0], np.eye(6), atol=1e-15)


def test_station_partials_against_central_differences():
    times = 1000.0 + DT
    epoch, beta, rho = 1000.0, 0.02, 1e-5
    X, J, V = stations(STATE, epoch, times, beta, rho)
    fd = np.empty_like(J)
    steps = [1e-3] * 3 + [1e-6] * 3 + [1e-3, 1e-6]
    for k in range(8):
        p = np.r_[STATE, beta, rho]
        q = p.copy()
        p[k] += steps[k]
        q[k] -= steps[k]
        fd[:, :, k] = (stations(p[:6], epoch, times, p[6], p[7])[0] - stations(q[:6], epoch, times, q[6], q[7])[0]) / (2 * steps[k])
    np.testing.assert_allclose(J, fd, atol=2e-6 * np.abs(J).max())
    # β moves every station along its own velocity; ρ does nothing at the epoch and grows with |t − t₀|
    np.testing.assert_allclose(J[:, :, 6], V)
    assert np.all(J[DT == 0, :, 7] == 0)
    np.testing.assert_allclose(J[:, :, 7], V * DT[:, None])


def test_time_bias_sign():
    # a clock that reads late (β > 0: the exposure was after the recorded time) puts the station ahead
    X0, _, V = stations(STATE, 0.0, [10.0])
    X1, _, _ = stations(STATE, 0.0, [10.0], time_bias_s=0.1)
    assert (X1 - X0)[0] @ V[0] > 0
    X2, _, _ = stations(STATE, 0.0, [10.0], time_bias_s=-0.1)
    assert (X2 - X0)[0] @ V[0] < 0


@pytest.mark.parametrize("vy, cross, along", [(+1.0, +1.0, +1.0), (-1.0, -1.0, -1.0)])
def test_orbit_axes_signs(vy, cross, along):
    # equatorial circular orbit at +x: prograde (v = +y) has its angular momentum along +z
    r = np.array([1838.0, 0.0, 0.0])
    v = np.array([0.0, vy * np.sqrt(GM_KM3_S2 / 1838.0), 0.0])
    R = orbit_axes(r, v)
    np.testing.assert_allclose(R[2], [1, 0, 0])                  # radial
    np.testing.assert_allclose(R[1], [0, 0, cross])              # cross-track
    np.testing.assert_allclose(R[0], [0, along, 0])              # in-track, along v
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_covariance_from_orbit_terms():
    r = np.array([1838.0, 0.0, 0.0])
    v = np.array([0.0, 1.63, 0.0])
    s_i, s_c, s_r = 0.0023, 0.010, 0.002                        # km: timing ±2.3 m in track
    C = covariance_from_orbit_terms(np.diag([s_i ** 2, s_c ** 2, s_r ** 2]), r, v)
    np.testing.assert_allclose(C, np.diag([s_r ** 2, s_i ** 2, s_c ** 2]), atol=1e-20)
    # on an inclined state: symmetric, same eigenvalues, the in-track variance along v
    st = STATE
    C = covariance_from_orbit_terms(np.diag([s_i ** 2, s_c ** 2, s_r ** 2]), st[:3], st[3:])
    np.testing.assert_allclose(C, C.T, atol=1e-20)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(C)), np.sort([s_i ** 2, s_c ** 2, s_r ** 2]), rtol=1e-12)
    u = st[:3] / np.linalg.norm(st[:3])
    assert u @ C @ u == pytest.approx(s_r ** 2, rel=1e-12)
    # many stations at once
    Cs = covariance_from_orbit_terms(np.broadcast_to(np.diag([1.0, 2.0, 3.0]), (4, 3, 3)),
                                     np.tile(r, (4, 1)), np.tile(v, (4, 1)))
    assert Cs.shape == (4, 3, 3)
