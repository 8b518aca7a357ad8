import numpy as np
import pytest

from pipeline.frames import latlon_radius
from pipeline.io import sample_recipe, sample_sites
from pipeline.moon import GM_KM3_S2, OMEGA_RAD_S
from pipeline.orbit import inclination_deg, propagate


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
