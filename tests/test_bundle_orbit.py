"""Orbit-bound exposure stations (Light 1972b eq. 5c): the variational partials against central
differences, their signs and limits one by one, and station covariances from orbit terms."""
import numpy as np
import pytest

from pipeline.bundle.orbitbound import Ranges, covariance_from_orbit_terms, orbit_axes, range_rows, stations
from pipeline.moon import GM_KM3_S2
from pipeline.geometry.orbit import propagate, propagate_with_partials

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


# ------------------------------------------------------------------ stations bound in the adjustment
def _strip(rng, n_photos=10, dt_s=20.0, per_photo=40, sigma_um=5.0, jitter_km=0.0023):
    """A Lunar Orbiter-like strip: one pass at 100 km, nadir-looking 80 mm frames on 55 mm, points on
    ±1 km of relief read on every frame they fall on; stations on the orbit with timing jitter.
    The pass crosses the pole (+z), where a nadir camera has φ ≈ 0: at the equator it would look
    along ±x, φ = ±90°, where Kenefick's φ, ω, κ lose a degree of freedom (gimbal lock)."""
    from pipeline.bundle.block import Block
    from pipeline.bundle.rotation import angles_of, looking_at, orientation
    from pipeline.synthetic.precision import project
    r0 = 1837.4
    vc = np.sqrt(GM_KM3_S2 / r0)
    state = np.array([0, 0, r0, vc * np.cos(0.35), vc * np.sin(0.35), 0])
    times = np.arange(n_photos) * dt_s
    X, _, V = stations(state, 0.0, times)
    Xj = X + rng.normal(0, jitter_km, X.shape)
    T = looking_at(Xj, X * (1737.4 / np.linalg.norm(X, axis=1))[:, None], 0.3)
    ext = np.c_[angles_of(T), Xj]
    c = 80.0
    j = np.repeat(np.arange(n_photos), per_photo)
    xy = rng.uniform(-26, 26, (j.size, 2))
    Tj = orientation(ext[j, 0], ext[j, 1], ext[j, 2])
    ray = np.einsum("nji,nj->ni", Tj, np.c_[xy, np.full(j.size, -c)])
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    rad = 1737.4 + rng.uniform(-0.5, 0.5, j.size)
    o = Xj[j]
    od = np.einsum("ni,ni->n", o, ray)
    t = -od - np.sqrt(od ** 2 - (np.einsum("ni,ni->n", o, o) - rad ** 2))
    pts = o + t[:, None] * ray
    inner = np.array([0, 0, c, 0, 0, 0, 0, 0.0])
    photo = np.tile(np.arange(n_photos), pts.shape[0])
    point = np.repeat(np.arange(pts.shape[0]), n_photos)
    xy_all, uz = project(inner, ext, pts, photo, point)
    with np.errstate(invalid="ignore"):
        vis = (uz < 0) & (np.abs(xy_all) <= 27.5).all(1)
    photo, point, xy_all = photo[vis], point[vis], xy_all[vis]
    keep = np.bincount(point, minlength=pts.shape[0]) >= 2
    sel = keep[point]
    old = np.flatnonzero(keep)
    renum = -np.ones(pts.shape[0], int)
    renum[old] = np.arange(old.size)
    sig = sigma_um * 1e-3
    b = Block(photo[sel], renum[point[sel]], xy_all[sel] + rng.normal(0, sig, (sel.sum(), 2)), sig, inner, ext,
              pts[old], inner_free=np.zeros(8, bool))
    return b, state, times, ext


def test_orbit_bound_stations_recover_the_orbit():
    """Readings and stations bound to the orbit: the pass's state is recovered within its stated σ
    (χ² of the 6-vector against its covariance, over trials), and σ₀ ≈ 1."""
    from pipeline.bundle.block import Prior
    from pipeline.bundle.orbitbound import Pass
    from pipeline.bundle.solver import Options, adjust
    rng = np.random.default_rng(11)
    m2, s0 = [], []
    for trial in range(12):
        b, state, times, ext_true = _strip(rng)
        # a loose prior on the state (1 km, 1 m/s: tracking), which holds the rotation about the
        # Moon's axis that an orbit alone leaves free; the start 200 m and 0.2 m/s off
        prior_cov = np.diag([1.0] * 3 + [1e-6] * 3 + [1.0, 1.0])
        # the prior is an observation: its value is drawn about the truth with its own covariance
        observed = np.r_[state, 0, 0] + rng.multivariate_normal(np.zeros(8), prior_cov) * np.r_[np.ones(6), 0, 0]
        q0 = np.r_[state + np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 2e-4, 3)], 0, 0]
        ps = Pass(np.arange(b.n_photos), times, 0.0, q0, prior=Prior.from_covariance(observed, prior_cov),
                  station_cov_km2=np.eye(3) * 0.0023 ** 2)
        b.passes = [ps]
        b.exterior[:, :3] += rng.normal(0, 1e-3, (b.n_photos, 3))
        b.exterior[:, 3:] = ps.stations()[0]
        b.points += rng.normal(0, 0.1, b.points.shape)
        res = adjust(b, Options(datum="none"))
        assert res.converged
        err = res.block.passes[0].value[:6] - state
        C = res.pass_covariance[0][:6, :6]
        m2.append(err @ np.linalg.solve(C, err))
        s0.append(res.sigma0)
    # E χ²₆ = 6 with σ √12/√12 per trial: the mean of 12 is 6 ± 2.1 (3σ: 6 ± 3)
    assert np.mean(m2) == pytest.approx(6.0, abs=3.0), m2
    assert np.mean(s0) == pytest.approx(1.0, abs=0.05)


def test_group_terms_against_finite_differences():
    """The groups' right-hand side is −½ ∂cost/∂(q, exterior): the normal equations' pieces are the
    cost's own derivatives — a pass (all eight parameters free) and a stellar calibration together."""
    from pipeline.bundle.block import Prior
    from pipeline.bundle.orbitbound import Pass
    from pipeline.bundle.rotation import orientation
    from pipeline.bundle.solver import Options, _Problem
    from pipeline.bundle.stellar import StellarAttitudes
    rng = np.random.default_rng(2)
    b, state, times, _ = _strip(rng, n_photos=6)
    q = np.r_[state + np.r_[0.05, -0.03, 0.02, 1e-5, -2e-5, 1e-5], 0.01, 1e-5]
    b.passes = [Pass(np.arange(b.n_photos), times, 0.0, q, free=np.ones(8, bool),
                     prior=Prior.from_covariance(np.r_[state, 0, 0], np.diag([1, 1, 1, 1e-6, 1e-6, 1e-6, 1e-2, 1e-8])))]
    cal = np.array([0.01, -0.02, 1.5])
    T = orientation(b.exterior[:, 0], b.exterior[:, 1], b.exterior[:, 2])
    S = np.einsum("ba,nbc->nac", orientation(*cal), T) @ orientation(1e-4, -2e-4, 3e-4)   # Cᵀ T, a little off
    b.stellar = StellarAttitudes(np.arange(b.n_photos), S, 1e-4, cal + [2e-4, -1e-4, 3e-4])
    pb = _Problem(b, Options(datum="none"))
    inner, ext, pts = b.inner, b.exterior, b.points
    qq = pb.group_values()
    red, _ = pb.reduced(inner, ext, pts, 0.0, qq)
    nc = 8 + 6 * b.n_photos
    steps = np.r_[[1e-4] * 3, [1e-7] * 3, 1e-4, 1e-8, [1e-7] * 3]
    for k in range(qq.size):
        e = np.zeros(qq.size)
        e[k] = steps[k]
        g = (pb.cost(inner, ext, pts, qq + e)[0] - pb.cost(inner, ext, pts, qq - e)[0]) / (2 * steps[k])
        assert red.rhs[nc + k] == pytest.approx(-0.5 * g, rel=1e-5, abs=1e-6 * abs(red.rhs[nc:]).max()), k
    # an exposure's angles and station: the groups' part of its right-hand side (with and without them)
    bare = _Problem(b.copy(passes=[], stellar=None), Options(datum="none")).reduced(inner, ext, pts, 0.0)[0]
    for j, a in ((0, 0), (2, 1), (3, 2), (0, 3), (3, 4), (5, 5)):
        h = 1e-7 if a < 3 else 1e-6
        e = np.zeros_like(ext)
        e[j, a] = h
        g = (pb.group_cost(ext + e, qq) - pb.group_cost(ext - e, qq)) / (2 * h)
        got = red.rhs[8 + 6 * j + a] - bare.rhs[8 + 6 * j + a]
        assert got == pytest.approx(-0.5 * g, rel=1e-5, abs=1e-8 * abs(g) + 1e-9), (j, a)


def test_stellar_calibration_recovered():
    """Stellar attitudes (±20″) of every exposure of the strip, taken through a camera mounted at an
    unknown calibration: the adjustment recovers the calibration within its stated σ (χ²₃ over
    trials). A common rotation of every T_i is absorbed by C, so C is only as well known as the
    block's own orientation: a strip of stations on one line leaves its roll about that line to
    control: four control points (±1 m, two on each side of the track) shrink σ_C severalfold
    against the same strip without them (measured: 4·10⁻⁴ against 2·10⁻³ rad), both honest."""
    from pipeline.bundle.block import Prior
    from pipeline.bundle.orbitbound import Pass
    from pipeline.bundle.rotation import orientation
    from pipeline.bundle.solver import Options, adjust
    from pipeline.bundle.stellar import StellarAttitudes
    rng = np.random.default_rng(31)
    sig = np.radians(20 / 3600)
    m2, s_c = [], []
    for trial in range(10):
        b, state, times, ext_true = _strip(rng)
        cal = np.array([0.3, -1.2, 2.0]) + rng.normal(0, 0.01, 3)          # a side-looking mount
        T = orientation(ext_true[:, 0], ext_true[:, 1], ext_true[:, 2])
        noise = orientation(*rng.normal(0, sig, (3, b.n_photos)))
        S = np.einsum("ba,nbc->nac", orientation(*cal), np.einsum("nab,nbc->nac", noise, T))   # Cᵀ·(noisy T)
        b.stellar = StellarAttitudes(np.arange(b.n_photos), S, sig, cal + rng.normal(0, 0.003, 3))
        prior_cov = np.diag([1.0] * 3 + [1e-6] * 3 + [1.0, 1.0])
        observed = np.r_[state, 0, 0] + rng.multivariate_normal(np.zeros(8), prior_cov) * np.r_[np.ones(6), 0, 0]
        b.passes = [Pass(np.arange(b.n_photos), times, 0.0, observed, prior=Prior.from_covariance(observed, prior_cov))]
        across = b.points @ orbit_axes(state[:3], state[3:])[1]          # cross-track coordinate
        far = np.r_[np.argsort(across)[:2], np.argsort(across)[-2:]]       # two on each side
        w = np.zeros((b.n_points, 3, 3))
        w[far] = np.eye(3) / 0.001 ** 2
        b.point_prior = Prior(b.points.copy(), w)              # the true points: control known to ±1 m
        b.exterior[:, :3] += rng.normal(0, 1e-3, (b.n_photos, 3))
        b.points += rng.normal(0, 0.01, b.points.shape)
        res = adjust(b, Options(datum="none"))
        assert res.converged
        err = res.block.stellar.calibration - cal
        C = res.calibration_covariance
        m2.append(err @ np.linalg.solve(C, err))
        free = adjust(b.copy(point_prior=None), Options(datum="none"))       # the same without control
        s_c.append(np.sqrt(np.trace(C) / np.trace(free.calibration_covariance)))
    # E χ²₃ = 3; the mean of 10 is 3 ± 0.77 (1σ)
    assert np.mean(m2) == pytest.approx(3.0, abs=2.3), m2
    assert np.median(s_c) < 0.5, s_c                          # control fixes what C and the block share


def test_range_rows_against_finite_differences():
    from pipeline.bundle.orbitbound import Ranges, range_rows
    rng = np.random.default_rng(4)
    ext = np.c_[rng.normal(0, 0.1, (3, 3)), rng.normal(0, 1, (3, 2)), 1837 + rng.normal(0, 1, 3)]
    pts = np.c_[rng.normal(0, 5, (4, 2)), 1737 + rng.normal(0, 1, 4)]
    r = Ranges([0, 1, 2, 2], [0, 1, 2, 3], [100.0, 99.0, 101.0, 100.5], [0.002, 0.002, 0.003, 0.002])
    F, Je, Jp = range_rows(r, ext, pts)
    assert np.all(F[:, 1] == 0) and np.all(Je[:, 1] == 0) and np.all(Jp[:, 1] == 0)
    for a in range(3):
        e = np.zeros_like(pts)
        e[:, a] = 1e-6
        fd = (range_rows(r, ext, pts + e)[0] - range_rows(r, ext, pts - e)[0]) / 2e-6
        np.testing.assert_allclose(Jp[:, :, a], fd, rtol=1e-6, atol=1e-3)
        e = np.zeros_like(ext)
        e[:, 3 + a] = 1e-6
        fd = (range_rows(r, ext + e, pts)[0] - range_rows(r, ext - e, pts)[0]) / 2e-6
        np.testing.assert_allclose(Je[:, :, 3 + a], fd, rtol=1e-6, atol=1e-3)
    # sign: a point farther than its stated distance has a positive residual
    assert F[0, 0] == pytest.approx((np.linalg.norm(pts[0] - ext[0, 3:]) - 100.0) / 0.002)


def _with_altimeter(b, ext_true, rng, sigma_km=0.002):
    """The strip with each photograph's altimeter terminus (the ground point on its camera axis) read
    at the principal point, transferred to every other photograph it is on (without that it is a
    point of its own and the distance fixes nothing else), and its distance observed."""
    from pipeline.bundle.orbitbound import Ranges
    from pipeline.bundle.rotation import orientation
    from pipeline.synthetic.precision import project
    T = orientation(ext_true[:, 0], ext_true[:, 1], ext_true[:, 2])
    axis = -T[:, 2, :]                                  # −z of the camera, object frame
    o = ext_true[:, 3:]
    rad = 1737.4 + rng.uniform(-0.5, 0.5, len(o))
    od = np.einsum("ni,ni->n", o, axis)
    t = -od - np.sqrt(od ** 2 - (np.einsum("ni,ni->n", o, o) - rad ** 2))
    n0, photos, sig = b.n_points, np.arange(b.n_photos), b.sigma_mm[0]
    term = o + t[:, None] * axis
    m = len(o)
    ph, pt = np.tile(photos, m), np.repeat(np.arange(m), m)
    xy, uz = project(b.inner, ext_true, term, ph, pt)
    with np.errstate(invalid="ignore"):
        on = (uz < 0) & (np.abs(xy) <= 27.5).all(1)
    ph, pt, xy = ph[on], pt[on], xy[on]
    out = b.copy(points=np.r_[b.points, term], point_fixed=np.r_[b.point_fixed, np.zeros((m, 3), bool)],
                 photo=np.r_[b.photo, ph], point=np.r_[b.point, n0 + pt],
                 xy_mm=np.r_[b.xy_mm, xy + rng.normal(0, sig, xy.shape)], sigma_mm=np.r_[b.sigma_mm, np.full(len(ph), sig)],
                 point_ids=[str(i) for i in range(n0 + m)])
    out.ranges = Ranges(photos, n0 + photos, t + rng.normal(0, sigma_km, len(o)), sigma_km)
    return out


def test_altimeter_distances_fix_the_scale():
    """Light 1972b: a short arc of photographs on one orbit leaves the block's scale to the a-priori
    speed (10 m/s of 1.6 km/s here); altimeter distances (±2 m) fix it, so the pass's speed is
    determined by the data — and its error is consistent with its stated σ over trials. The
    absolute position stays the prior's: no short arc determines it (the orbit's a and e are free)."""
    from pipeline.bundle.block import Prior
    from pipeline.bundle.orbitbound import Pass
    from pipeline.bundle.solver import Options, adjust
    rng = np.random.default_rng(21)
    prior_cov = np.diag([1.0] * 3 + [1e-4] * 3 + [1.0, 1.0])
    z, s_with, s_without = [], [], []
    for trial in range(10):
        b0, state, times, ext_true = _strip(rng)
        observed = np.r_[state, 0, 0] + rng.multivariate_normal(np.zeros(8), prior_cov) * np.r_[np.ones(6), 0, 0]
        q0 = np.r_[state + np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 2e-3, 3)], 0, 0]
        vhat = state[3:] / np.linalg.norm(state[3:])
        for alt in (True, False):
            b = _with_altimeter(b0, ext_true, rng) if alt else b0.copy()
            ps = Pass(np.arange(b.n_photos), times, 0.0, q0, prior=Prior.from_covariance(observed, prior_cov))
            b.passes = [ps]
            b.exterior[:, 3:] = ps.stations()[0]
            b.points += rng.normal(0, 0.1, b.points.shape)
            res = adjust(b, Options(datum="none"))
            assert res.converged
            s_v = np.sqrt(vhat @ res.pass_covariance[0][3:6, 3:6] @ vhat)
            if alt:
                z.append((res.block.passes[0].value[3:6] - state[3:]) @ vhat / s_v)
                s_with.append(s_v)
            else:
                s_without.append(s_v)
    ratio = np.median(np.array(s_with) / np.array(s_without))
    assert ratio < 0.1, (s_with, s_without)               # measured: about 0.05
    # 10 trials: the RMS of z is 1 ± 0.22 (1σ)
    assert np.sqrt(np.mean(np.square(z))) == pytest.approx(1.0, abs=0.6), z


@pytest.mark.parametrize("xyz, lat, lon", [
    ((1737.4, 0, 0), 0.0, 0.0), ((0, 1737.4, 0), 0.0, 90.0), ((0, -1737.4, 0), 0.0, -90.0),
    ((-1737.4, 0, 0), 0.0, 180.0),                 # the antimeridian is +180, not −180
    ((-1737.4, -1e-9, 0), 0.0, -180.0),            # just west of it: −180 (to 1e-9 km)
    ((0, 0, 1737.4), 90.0, 0.0), ((0, 0, -1737.4), -90.0, 0.0),
])
def test_geodetic_signs_and_wraps(xyz, lat, lon):
    from pipeline.bundle.orbitbound import geodetic
    la, lo, h = geodetic(np.array([xyz]))
    assert la[0] == pytest.approx(lat, abs=1e-9) and lo[0] == pytest.approx(lon, abs=1e-6) and abs(h[0]) < 1e-6


def test_terminus_below_a_nadir_camera():
    """Light 1972b eq. 6: a nadir camera 100 km up, the beam's 100 km distance ends on the sphere
    (h = 0 m), beneath the station; a shorter distance leaves the terminus that much higher."""
    from pipeline.bundle.orbitbound import geodetic, terminus_km
    from pipeline.bundle.rotation import looking_at
    lat, lon = np.radians(12.0), np.radians(-35.0)
    u = np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])
    X = (1737.4 + 100.0) * u[None]
    T = looking_at(X, 1737.4 * u[None], 0.4)
    P = terminus_km(X, T, np.array([100.0]))
    la, lo, h = geodetic(P)
    assert la[0] == pytest.approx(12.0, abs=1e-9) and lo[0] == pytest.approx(-35.0, abs=1e-9)
    assert abs(h[0]) < 1e-6
    assert geodetic(terminus_km(X, T, np.array([99.998])))[2][0] == pytest.approx(2.0, abs=1e-6)


def test_pass_in_a_rotated_frame():
    """A pass adjusted in a site's local frame: its stations, partials and velocities are the
    body-fixed ones turned by the frame's rows; radii (norms) unchanged."""
    from pipeline.bundle.orbitbound import Pass
    from pipeline.bundle.rotation import orientation
    R = orientation(0.3, -0.7, 1.9)
    times = DT + 1000.0
    a = Pass(np.arange(DT.size), times, 1000.0, np.r_[STATE, 0.01, 1e-5])
    b = Pass(np.arange(DT.size), times, 1000.0, np.r_[STATE, 0.01, 1e-5], frame=R)
    (Xa, Ja, Va), (Xb, Jb, Vb) = a.stations(), b.stations()
    np.testing.assert_allclose(Xb, Xa @ R.T, atol=1e-12)
    np.testing.assert_allclose(Jb, np.einsum("ab,nbc->nac", R, Ja), atol=1e-12)
    np.testing.assert_allclose(Vb, Va @ R.T, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(Xb, axis=1), np.linalg.norm(Xa, axis=1), rtol=1e-15)


def _whitened_residuals(pb, ext, pts, q):
    """Every whitened residual of a block without passes or stellar groups, end to end: the
    readings, the distances, the exposures' a-priori observations and the biases' (a test's own
    assembly, for a dense Gauss–Newton step to compare with)."""
    from pipeline.bundle.collinearity import evaluate
    b = pb.b
    F = evaluate(b.inner, ext, pts, b.photo, b.point, b.xy_mm, jacobians=False)[0] / b.sigma_mm[:, None]
    Fr = range_rows(b.ranges, ext, pts, pb.biases(q))[0][:, 0]
    L = np.sqrt(np.einsum("jii->ji", b.exterior_prior.weight))           # diagonal weights here
    Fe = (L * (ext - b.exterior_prior.value)).ravel()
    sb = b.ranges.bias_sigma_km
    Fb = np.where(sb > 0, pb.biases(q) / np.where(sb > 0, sb, 1.0), 0.0)
    return np.r_[F.ravel(), Fr, Fe, Fb]


def test_altimeter_biases_in_the_reduced_system_are_the_dense_step():
    """Altimeter biases are tied to the termini through the distances, so the points' elimination
    reaches them (solver._with_biases). The reduced system's step — cameras, biases, and the points
    by back-substitution — equals the dense Gauss–Newton step built from a finite-difference
    Jacobian of every residual; and the biases' and a point's variances equal the dense inverse's."""
    from pipeline.bundle.block import Prior
    from pipeline.bundle.cholesky import Factor
    from pipeline.bundle.orbitbound import Ranges
    from pipeline.bundle.solver import Options, _Problem
    rng = np.random.default_rng(5)
    b0, state, times, ext_true = _strip(rng, n_photos=5, per_photo=12)
    b = _with_altimeter(b0, ext_true, rng)
    r = b.ranges
    # two biases (the first three distances share one with a 5 m a-priori σ, the rest one free),
    # started off their truth (0) and the block off its own
    b.ranges = Ranges(r.photo, r.point, r.distance_km, r.sigma_km, bias_of=[0, 0, 0, 1, 1],
                      bias_km=[0.004, -0.003], bias_sigma_km=[0.005, 0.0])
    w = np.zeros((b.n_photos, 6, 6))
    w[:, np.arange(6), np.arange(6)] = np.r_[[1e6] * 3, [1e2] * 3]             # 1 mrad, 100 m
    b.exterior_prior = Prior(ext_true.copy(), w)
    b.exterior = ext_true + np.c_[rng.normal(0, 1e-4, (b.n_photos, 3)), rng.normal(0, 0.01, (b.n_photos, 3))]
    b.points = b.points + rng.normal(0, 0.01, b.points.shape)
    pb = _Problem(b, Options(datum="none"))
    q = pb.group_values()
    red, _ = pb.reduced(b.inner, b.exterior, b.points, 0.0, q)
    fac = Factor(red.S)
    dc = fac.solve(red.rhs)
    nc = 8 + 6 * b.n_photos
    dp = red.back_substitute(dc[:nc], dc[nc:])
    # the dense step: unknowns exterior, points, biases
    m, n = b.n_photos, b.n_points
    x0 = np.r_[b.exterior.ravel(), b.points.ravel(), q]

    def resid(x):
        return _whitened_residuals(pb, x[:6 * m].reshape(m, 6), x[6 * m:6 * m + 3 * n].reshape(n, 3), x[6 * m + 3 * n:])
    h = np.r_[np.tile(np.r_[[1e-7] * 3, [1e-6] * 3], m), np.full(3 * n, 1e-6), np.full(2, 1e-6)]
    J = np.stack([(resid(x0 + e) - resid(x0 - e)) / (2 * s) for e, s in zip(np.diag(h), h)], 1)
    step = np.linalg.solve(J.T @ J, -J.T @ resid(x0))
    np.testing.assert_allclose(dc[8:nc], step[:6 * m], rtol=1e-4, atol=1e-6 * np.abs(step[:6 * m]).max())
    np.testing.assert_allclose(dc[nc:], step[6 * m + 3 * n:], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(dp.ravel(), step[6 * m:6 * m + 3 * n], rtol=1e-4, atol=1e-6 * np.abs(step).max())
    # variances: the biases' (the reduced system's inverse) and a terminus point's radius
    N = J.T @ J
    Ninv = np.linalg.inv(N)
    np.testing.assert_allclose(np.diag(fac.solve(np.eye(red.rhs.size)))[nc:], np.diag(Ninv)[6 * m + 3 * n:], rtol=1e-4)
    p = int(b.ranges.point[0])
    u = b.points[p] / np.linalg.norm(b.points[p])
    hp = np.zeros((n, 3))
    hp[p] = u
    dense = np.zeros(N.shape[0])
    dense[6 * m + 3 * p:6 * m + 3 * p + 3] = u
    assert red.functional_variance(fac.solve, hp, m) == pytest.approx(dense @ Ninv @ dense, rel=1e-4)
    own, T = red.point_functionals(np.broadcast_to(u, (n, 3)) * (np.arange(n) == p)[:, None])
    assert own[p] + T[:, p] @ fac.solve(T[:, p]) == pytest.approx(dense @ Ninv @ dense, rel=1e-4)
    Q = red.point_covariance(fac.solve, [p])[0]
    assert u @ Q @ u == pytest.approx(dense @ Ninv @ dense, rel=1e-4)


def test_altimeter_bias_recovered():
    """An altimeter reading every distance 5 m long (a zero error, Light 1972b's dD): adjusted with a
    bias per pass, the bias comes back within 3.5σ of 5 m and the orbit's radius within 3.5σ of the
    truth. The bias is determined by the photographs' own heights, to about 5 m on the 60-frame
    strip (measured 5.3 m), and it costs the orbit's radius part of the altimeter's help (measured σ
    55 m with the bias against 35 m without)."""
    from dataclasses import replace
    from pipeline.synthetic.apollo import Strip, _case, _start, build
    from pipeline.bundle.orbitbound import orbit_axes
    from pipeline.bundle.solver import Options, adjust
    d = Strip(frames=60, points_per_frame=20)
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        b, ranges, stellar, passes, truth = build(d, rng)
        biased = replace(ranges, distance_km=ranges.distance_km + 0.005)
        start = _start(b, rng)
        R = orbit_axes(truth["state"][:3], truth["state"][3:])
        out = {}
        for model in ("with", "without"):
            s = _case(start, passes, biased, stellar, d, "orbit+altimeter+stellar")
            s.ranges = (Ranges(biased.photo, biased.point, biased.distance_km, biased.sigma_km,
                               bias_of=np.zeros(biased.photo.size, int)) if model == "with" else biased)
            res = adjust(s, Options(datum="none"))
            assert res.converged
            err = (res.block.passes[0].value[:3] - truth["state"][:3]) @ R[2]
            sig = np.sqrt(R[2] @ res.pass_covariance[0][:3, :3] @ R[2])
            out[model] = (err, sig, res)
        err, sig, res = out["with"]
        dD, s_dD = res.block.ranges.bias_km[0], res.range_bias_sigma_km[0]
        assert abs(dD - 0.005) < 3.5 * s_dD and s_dD < 0.01, (dD, s_dD)
        assert abs(err) < 3.5 * sig, (err, sig)
        assert sig > 1.2 * out["without"][1]
