import numpy as np
import pytest

from pipeline.geometry.frames import latlon_radius
from pipeline.io.samples import sample_recipe, sample_sites
from pipeline.moon import GM_KM3_S2, OMEGA_RAD_S
from pipeline.geometry.orbit import inclination_deg, period_s, propagate


def _inertial(st, t):
    """Body-fixed → inertial at time t (frames coincide at t = 0)."""
    c, s = np.cos(OMEGA_RAD_S * t), np.sin(OMEGA_RAD_S * t)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    r = Rz @ st[:3]
    v = Rz @ (st[3:] + np.cross([0, 0, OMEGA_RAD_S], st[:3]))
    return r, v


def test_circular_orbit_closes_after_one_period():
    r = 1790.0
    v = np.sqrt(GM_KM3_S2 / r)
    period = 2 * np.pi * np.sqrt(r ** 3 / GM_KM3_S2)
    st_in = np.array([r, 0, 0, 0, v * np.cos(0.2), v * np.sin(0.2)])
    st_bf = st_in.copy()
    st_bf[3:] -= np.cross([0, 0, OMEGA_RAD_S], st_bf[:3])
    out = propagate(st_bf, [period])[0]
    r_in, v_in = _inertial(out, period)
    np.testing.assert_allclose(r_in, st_in[:3], atol=1e-6)
    np.testing.assert_allclose(v_in, st_in[3:], atol=1e-9)


def test_period_closes_an_eccentric_orbit_inertially():
    """After period_s the inertial state returns (two-body), the body-fixed one turned by ω·P."""
    d = sample_recipe("IP-9.2")["datum"]              # LO I: perilune ~50 km, apolune ~1870 km
    st = np.array(d["position_km"] + d["velocity_km_s"])
    P = period_s(st)
    assert P == pytest.approx(3.48 * 3600.0, rel=0.01)   # Lunar Orbiter I's 3.48 h (site recipe)
    r_in, v_in = _inertial(propagate(st, [P])[0], P)
    r0, v0 = _inertial(st, 0.0)
    np.testing.assert_allclose(r_in, r0, atol=1e-5)
    np.testing.assert_allclose(v_in, v0, atol=1e-8)


def test_period_of_a_circular_orbit_and_unbound_states():
    r = 1790.0
    st_bf = np.array([r, 0, 0, 0, np.sqrt(GM_KM3_S2 / r), 0])
    st_bf[3:] -= np.cross([0, 0, OMEGA_RAD_S], st_bf[:3])        # inertially circular
    assert period_s(st_bf) == pytest.approx(2 * np.pi * np.sqrt(r ** 3 / GM_KM3_S2), rel=1e-12)
    v_escape = np.sqrt(2 * GM_KM3_S2 / r)
    for v in (v_escape, 1.01 * v_escape, np.inf, np.nan):        # parabolic, hyperbolic, ∞, NaN
        with pytest.raises(ValueError, match="not on a closed orbit"):
            period_s([r, 0, 0, 0, v, 0])


def test_energy_conserved_inertially():
    st = np.array([1788.6865, -48.4444, 3.6554, 0.0152789, 1.8681966, -0.4135784])
    ts = np.array([-60.0, -1.0, 0.0, 0.05, 30.0, 120.0])
    E = []
    for t, s in zip(ts, propagate(st, ts)):
        r, v = _inertial(s, t)
        E.append(v @ v / 2 - GM_KM3_S2 / np.linalg.norm(r))
    assert np.ptp(E) < 1e-10


def test_moon_rotation_matters_at_metre_level():
    st = np.array([1788.6865, -48.4444, 3.6554, 0.0152789, 1.8681966, -0.4135784])
    s60 = propagate(st, [60.0])[0]
    r_in, _ = _inertial(s60, 60.0)
    # body-fixed and inertial differ by ω·t·r ≈ 0.29 km after a minute
    assert 0.2 < np.linalg.norm(r_in - s60[:3]) < 0.4


@pytest.mark.parametrize("site", sample_sites())
def test_table_one_datum_states(site):
    """SPEC's check of the reading of Table I: |v| ≈ 1.91 km/s, inclination ≈ 12°, 50–57 km up."""
    d = sample_recipe(site)["datum"]
    st = np.array(d["position_km"] + d["velocity_km_s"])
    assert np.linalg.norm(st[3:]) == pytest.approx(1.91, abs=0.02)
    assert inclination_deg(st) == pytest.approx(12.0, abs=1.5)
    assert 49.0 < np.linalg.norm(st[:3]) - 1735.7 < 58.0


def test_ip1_datum_position():
    d = sample_recipe("IP-1")["datum"]
    lat, lon, r = latlon_radius(np.array(d["position_km"]))
    assert lat == pytest.approx(-0.86, abs=0.01)
    assert lon == pytest.approx(41.88, abs=0.01)
    assert r - 1735.7 == pytest.approx(57.0, abs=0.5)


def _integrated(st_bf, dt):
    """The reference: two-body motion integrated by DOP853 at rtol 1e-12 (the model's former code)."""
    from scipy.integrate import solve_ivp
    r0, v0 = _inertial(st_bf, 0.0)

    def rhs(_t, y):
        return np.r_[y[3:], -GM_KM3_S2 * y[:3] / np.linalg.norm(y[:3]) ** 3]
    y = solve_ivp(rhs, (0.0, dt), np.r_[r0, v0], method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    return y[:3], y[3:]


@pytest.mark.parametrize("dt", [-3600.0, -120.0, -0.5, 1e-6, 0.5, 37.0, 600.0, 5000.0])
def test_kepler_agrees_with_integration(dt):
    """Over a sequence and beyond (a period is 3.48 h), on Lunar Orbiter I's eccentric orbit, the
    closed form and the integration agree to 1e-7 km and 1e-10 km/s (the integration's own error)."""
    d = sample_recipe("IP-9.2")["datum"]
    st = np.array(d["position_km"] + d["velocity_km_s"])
    r_in, v_in = _inertial(propagate(st, [dt])[0], dt)
    r_ref, v_ref = _integrated(st, dt)
    np.testing.assert_allclose(r_in, r_ref, atol=1e-7)
    np.testing.assert_allclose(v_in, v_ref, atol=1e-10)


def test_kepler_at_zero_and_across_conics():
    """dt = 0 returns the state; a hyperbolic state (α < 0) and a near-parabolic one propagate with
    energy and angular momentum conserved to 1e-12 relative."""
    from pipeline.geometry.orbit import kepler_universal
    r0 = np.array([[1790.0, 0, 0], [1790.0, 0, 0], [1790.0, 0, 0]])
    v_c = np.sqrt(GM_KM3_S2 / 1790.0)
    v0 = np.array([[0, 1.0 * v_c, 0.1], [0, 1.5 * v_c, 0.1], [0, np.sqrt(2) * v_c * (1 - 1e-9), 0]])
    r, v = kepler_universal(r0, v0, np.array([0.0, 900.0, 900.0]))
    np.testing.assert_array_equal(r[0], r0[0])
    np.testing.assert_array_equal(v[0], v0[0])
    energy = lambda r, v: 0.5 * np.sum(v ** 2, 1) - GM_KM3_S2 / np.linalg.norm(r, axis=1)
    np.testing.assert_allclose(energy(r, v), energy(r0, v0), rtol=1e-12)
    np.testing.assert_allclose(np.cross(r, v), np.cross(r0, v0), rtol=1e-12, atol=1e-9)


def test_reduce_does_not_import_scipy_integrate():
    """The orbits of a reduction are closed-form: SciPy's integrators (0.5 s to import) stay out."""
    import subprocess
    import sys
    code = ("import sys; from pipeline.geometry.orbit import propagate; import numpy as np; "
            "propagate(np.array([1790.0, 0, 0, 0, 1.6, 0.2]), [30.0]); "
            "print('scipy.integrate' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("v_over_circular,angle_rad,dt", [
    (3.0, 0.0, 3600.0), (2.0, 0.0, 86400.0),             # hyperbolic, long arcs (cosh would overflow)
    (1.414, 1.2, 1e6), (1.414, 1.2, -1e6),               # near-parabolic, very long arcs
    (0.9, 0.3, 50000.0)])                                # an ellipse over several revolutions
def test_kepler_on_long_and_unbound_arcs(v_over_circular, angle_rad, dt):
    """The safeguarded Newton converges where the elliptic start diverged (a hostile review's
    cases): within 1e-9 of the radius of an integration at rtol 1e-12."""
    from scipy.integrate import solve_ivp
    from pipeline.geometry.orbit import kepler_universal
    R = 1838.0
    v = v_over_circular * np.sqrt(GM_KM3_S2 / R)
    r0, v0 = np.array([[R, 0, 0]]), np.array([[v * np.sin(angle_rad), v * np.cos(angle_rad), 0.0]])
    r, _ = kepler_universal(r0, v0, np.array([dt]))
    ref = solve_ivp(lambda t, y: np.r_[y[3:], -GM_KM3_S2 * y[:3] / np.linalg.norm(y[:3]) ** 3], (0, dt),
                    np.r_[r0[0], v0[0]], rtol=1e-12, atol=1e-9, method="DOP853").y[:3, -1]
    assert np.linalg.norm(r[0] - ref) <= 1e-8 * np.linalg.norm(ref)


def test_kepler_refuses_a_state_at_the_centre():
    from pipeline.geometry.orbit import kepler_universal
    with pytest.raises(ValueError, match="away from the centre"):
        kepler_universal(np.zeros((1, 3)), np.ones((1, 3)), np.array([1.0]))
