"""Two-body orbits in the rotating selenographic frame.

States (position km, velocity km/s) are body-fixed. Each state is carried to an inertial frame
that coincides with the body-fixed frame at the state's epoch, propagated there under two-body
gravity, and turned back with the Moon (rotation rate :data:`pipeline.moon.OMEGA_RAD_S`), which
matters at the metre level over a sequence (SPEC "Samples").

Accuracy: :func:`propagate_each` solves Kepler's equation in universal variables (exact two-body
motion; Newton to 1e-13 in the universal anomaly), a few 1e-9 km from an integration at rtol 1e-12
over the minutes of a sequence (tested). :func:`propagate_with_partials` integrates the
variational equations (DOP853, rtol 1e-12, atol 1e-12 km), imported only when needed: SciPy's
integrators take half a second to import, longer than a site's reduction needs its orbits.
"""
import numpy as np

from pipeline.moon import GM_KM3_S2, OMEGA_RAD_S

_OMEGA = np.array([0.0, 0.0, OMEGA_RAD_S])


def _inertial_velocity(st):
    """v + ω × r of body-fixed states (..., 6): the velocity in the inertial frame that coincides
    with the body-fixed one at the states' epoch."""
    return st[..., 3:] + np.cross(_OMEGA, st[..., :3])


def _rot_z(angle_rad):
    """Rotation matrices about z for an array of angles, shape (n, 3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _stumpff(z):
    """Stumpff's C(z) and S(z) for an array of z (series near 0, where the closed forms cancel)."""
    z = np.asarray(z, float)
    C, S = np.full_like(z, np.nan), np.full_like(z, np.nan)        # NaN stays NaN
    small = np.abs(z) < 1e-3
    zs = z[small]
    C[small] = 1 / 2 - zs / 24 + zs ** 2 / 720 - zs ** 3 / 40320 + zs ** 4 / 3628800
    S[small] = 1 / 6 - zs / 120 + zs ** 2 / 5040 - zs ** 3 / 362880 + zs ** 4 / 39916800
    pos, neg = (z >= 1e-3), (z <= -1e-3)
    sq = np.sqrt(z[pos])
    C[pos] = (1 - np.cos(sq)) / z[pos]
    S[pos] = (sq - np.sin(sq)) / sq ** 3
    sq = np.sqrt(-z[neg])
    C[neg] = (np.cosh(sq) - 1) / (-z[neg])
    S[neg] = (np.sinh(sq) - sq) / sq ** 3
    return C, S


def kepler_universal(r0, v0, dt_s, gm=GM_KM3_S2, tol=1e-13, max_iter=60):
    """Two-body states after ``dt_s`` from inertial (r0, v0), by Kepler's equation in universal
    variables (Curtis 2014, Algorithms 3.3–3.4; Vallado 2013, Algorithm 8), vectorised over states.

    Parameters
    ----------
    r0, v0 : ndarray, shape (n, 3)
        Inertial position (km) and velocity (km/s).
    dt_s : ndarray, shape (n,)
        Time steps (s), of any sign.

    Returns
    -------
    (ndarray (n, 3), ndarray (n, 3)) — position and velocity at t + dt. Any conic (α = 1/a of
    either sign: Vallado's starting values for ellipse, parabola and hyperbola); Newton on the
    universal anomaly χ, to ``|Δχ| ≤ tol·(1 + |χ|)``. ValueError for a state at the centre or not finite.
    """
    r0 = np.asarray(r0, float)
    v0 = np.asarray(v0, float)
    dt = np.asarray(dt_s, float)
    sqmu = np.sqrt(gm)
    rn0 = np.linalg.norm(r0, axis=1)
    if not np.all(rn0 > 0) or not np.all(np.isfinite(r0)) or not np.all(np.isfinite(v0)):
        raise ValueError("kepler_universal: expected finite states away from the centre (|r| > 0)")
    rv = np.einsum("ni,ni->n", r0, v0)
    vr0 = rv / rn0
    alpha = 2.0 / rn0 - np.einsum("ni,ni->n", v0, v0) / gm
    # the start (Vallado 2013, Algorithm 8): an ellipse's χ grows as √μ α dt; a hyperbola's
    # logarithmically (the elliptic start overflows cosh there on long arcs); a parabola's from
    # Barker's equation
    chi = sqmu * alpha * dt
    hyp = alpha < -1e-9
    if hyp.any():
        a = 1.0 / alpha[hyp]
        sg = np.sign(dt[hyp])
        arg = (-2.0 * gm * alpha[hyp] * dt[hyp]) / (rv[hyp] + sg * np.sqrt(-gm * a) * (1.0 - rn0[hyp] * alpha[hyp]))
        chi[hyp] = np.where(arg > 0, sg * np.sqrt(-a) * np.log(np.abs(arg)), 0.0)
    par = np.abs(alpha) <= 1e-9
    if par.any():
        h = np.linalg.norm(np.cross(r0[par], v0[par]), axis=1)
        p = h ** 2 / gm
        s = 0.5 * np.arctan2(1.0, 3.0 * np.sqrt(gm / p ** 3) * dt[par])
        w = np.arctan(np.cbrt(np.tan(s)))
        chi[par] = np.sqrt(p) * 2.0 / np.tan(2.0 * w)
    # Newton, safeguarded: F(χ) rises monotonically (F′ = r > 0), so every evaluation narrows a
    # bracket, and a step leaving it (or overflowing, as cosh does on a long hyperbolic arc) is
    # replaced by bisection, or by doubling while the bracket is open on that side
    lo, hi = np.full(chi.shape, -np.inf), np.full(chi.shape, np.inf)
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(max_iter):
            z = alpha * chi ** 2
            C, S = _stumpff(z)
            F = rn0 * vr0 / sqmu * chi ** 2 * C + (1 - alpha * rn0) * chi ** 3 * S + rn0 * chi - sqmu * dt
            dF = rn0 * vr0 / sqmu * chi * (1 - z * S) + (1 - alpha * rn0) * chi ** 2 * C + rn0
            above = np.where(np.isfinite(F), F > 0, chi > 0)
            below = np.where(np.isfinite(F), F < 0, chi < 0)
            hi = np.where(above, np.minimum(hi, chi), hi)
            lo = np.where(below, np.maximum(lo, chi), lo)
            new = chi - F / dF
            wild = ~np.isfinite(new) | (new < lo) | (new > hi) | ((new == lo) & below) | ((new == hi) & above)
            grow = np.maximum(1.0, np.abs(chi))
            fallback = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi),
                                np.where(np.isfinite(lo), chi + grow, chi - grow))
            new = np.where(wild, fallback, new)
            done = np.isfinite(F) & ~wild & (np.abs(new - chi) <= tol * (1 + np.abs(new)))
            chi = new
            if np.all(done | (hi - lo <= tol * (1 + np.abs(chi)))):
                break
        else:
            raise RuntimeError("Kepler's equation did not converge (universal anomaly)")
    z = alpha * chi ** 2
    C, S = _stumpff(z)
    f = 1 - chi ** 2 / rn0 * C
    g = dt - chi ** 3 / sqmu * S
    r = f[:, None] * r0 + g[:, None] * v0
    rn = np.linalg.norm(r, axis=1)
    fdot = sqmu / (rn * rn0) * (alpha * chi ** 3 * S - chi)
    gdot = 1 - chi ** 2 / rn * C
    return r, fdot[:, None] * r0 + gdot[:, None] * v0


def propagate_each(states, dt_s, gm=GM_KM3_S2):
    """Carry each body-fixed state by its own time step.

    Parameters
    ----------
    states : array_like, shape (n, 6)
        Body-fixed position (km) and velocity (km/s).
    dt_s : array_like, shape (n,)
        Time step of each state (s), of any sign.

    Returns
    -------
    ndarray, shape (n, 6)
        Body-fixed states at ``t + dt``.

    Notes
    -----
    Exact two-body motion in the inertial frame coinciding with the body-fixed one at each state's
    epoch (:func:`kepler_universal`), turned back with the Moon.
    """
    st = np.atleast_2d(np.asarray(states, float))
    dt = np.broadcast_to(np.asarray(dt_s, float), (st.shape[0],)).copy()
    r = st[:, :3]
    v_in = _inertial_velocity(st)
    if np.all(dt == 0.0):
        out = np.hstack([r, v_in])
    else:
        out = np.hstack(kepler_universal(r, v_in, dt, gm))
    rot = _rot_z(-OMEGA_RAD_S * dt)
    r_bf = np.einsum("nij,nj->ni", rot, out[:, :3])
    v_bf = np.einsum("nij,nj->ni", rot, out[:, 3:]) - np.cross(_OMEGA, r_bf)
    return np.hstack([r_bf, v_bf])


def at_exposure(states, time_s, truncation_s):
    """States and times at the exposures, given times recorded truncated to ``truncation_s``.

    A time truncated to a step Δ lies on average Δ/2 before the exposure, so each state is carried
    forward by Δ/2 along its orbit (Jones 1969, "Timing"; the residual error is uniform in ±Δ/2,
    σ = Δ/√12). With Δ = 0 the states are returned as they are.

    Returns
    -------
    (ndarray (n, 6), ndarray (n,), float) — states, times (s), and the shift applied (s)
    """
    shift = float(truncation_s) / 2.0
    t = np.asarray(time_s, float) + shift
    st = np.asarray(states, float)
    if shift:
        st = propagate_each(st, np.full(len(t), shift))
    return st, t, shift


def propagate(state, dt_s, gm=GM_KM3_S2):
    """States at several time steps from one body-fixed state, shape (len(dt_s), 6)."""
    dt = np.atleast_1d(np.asarray(dt_s, float))
    return propagate_each(np.repeat(np.asarray(state, float)[None, :], dt.size, 0), dt, gm)


def inclination_deg(state):
    """Inclination (degrees) of the orbit of a body-fixed state, from its inertial angular momentum."""
    st = np.asarray(state, float)
    h = np.cross(st[:3], _inertial_velocity(st))
    return float(np.degrees(np.arccos(h[2] / np.linalg.norm(h))))


def period_s(state, gm=GM_KM3_S2):
    """Two-body period (s) of the orbit of a body-fixed state: 2π √(a³/μ), a from the vis-viva
    energy of the inertial velocity v + ω × r. Raises ValueError for an unbound state."""
    st = np.asarray(state, float)
    r = np.linalg.norm(st[:3])
    v_in = _inertial_velocity(st)
    energy = 0.5 * v_in @ v_in - gm / r
    if not energy < 0.0:
        raise ValueError(f"the state is not on a closed orbit (specific energy {energy:.4g} km²/s² ≥ 0)")
    a_km = -gm / (2.0 * energy)
    return float(2.0 * np.pi * np.sqrt(a_km ** 3 / gm))


def propagate_with_partials(state, dt_s, gm=GM_KM3_S2):
    """Body-fixed states at several time steps from one body-fixed state, with their partials.

    The orbit model is :func:`propagate_each`'s (two-body); states and partials come from the
    variational equations
    integrated with it (d Φ/dt = A Φ, A = [[0, I], [G, 0]], G = −μ/r³ (I − 3 r̂r̂ᵀ), in the inertial
    frame coinciding with the body-fixed one at the epoch) and the chain rule through the two frame
    turns: the epoch's v_in = v_bf + ω × r, and r_bf(t) = R_z(−ωt) r_in(t).

    Parameters
    ----------
    state : array_like, shape (6,)
        Body-fixed position (km) and velocity (km/s) at the epoch.
    dt_s : array_like, shape (n,)
        Time steps from the epoch (s), of any sign.

    Returns
    -------
    states : ndarray, shape (n, 6)
        Body-fixed position (km) and velocity (km/s) at each step.
    partials : ndarray, shape (n, 6, 6)
        ∂(states)/∂(state at the epoch), body-fixed on both sides.

    Notes
    -----
    DOP853 at rtol 1e-12 (a few 1e-9 km from :func:`propagate_each`); the partials agree with central
    differences to 1e-7 relative (tested). Light 1972b eq. 5c chains these into the exposure
    stations' partials (:mod:`pipeline.bundle.orbitbound`).
    """
    st = np.asarray(state, float).reshape(6)
    dt = np.atleast_1d(np.asarray(dt_s, float))
    n = dt.size
    W = np.array([[0.0, -OMEGA_RAD_S, 0.0], [OMEGA_RAD_S, 0.0, 0.0], [0.0, 0.0, 0.0]])     # [ω×]
    y0 = np.hstack([st[:3], st[3:] + W @ st[:3]])
    E = np.eye(6)
    E[3:, :3] = W                                                   # ∂(r, v)_in/∂(r, v)_bf at the epoch

    def rhs(_s, y):
        y = y.reshape(n, 42)
        r = y[:, :3]
        rn = np.linalg.norm(r, axis=1)
        acc = -gm * r / rn[:, None] ** 3
        u = r / rn[:, None]
        G = -gm / rn[:, None, None] ** 3 * (np.eye(3) - 3.0 * u[:, :, None] * u[:, None, :])
        P = y[:, 6:].reshape(n, 6, 6)
        dP = np.concatenate([P[:, 3:], np.einsum("nij,njk->nik", G, P[:, :3])], 1)
        return (np.hstack([y[:, 3:6], acc, dP.reshape(n, 36)]) * dt[:, None]).ravel()

    y = np.hstack([np.repeat(y0[None], n, 0), np.repeat(np.eye(6).reshape(1, 36), n, 0)])
    if np.any(dt != 0.0):
        from scipy.integrate import solve_ivp
        sol = solve_ivp(rhs, (0.0, 1.0), y.ravel(), method="DOP853", rtol=1e-12, atol=1e-12)
        if not sol.success:
            raise RuntimeError(f"orbit propagation failed: {sol.message}")
        y = sol.y[:, -1].reshape(n, 42)
    rot = _rot_z(-OMEGA_RAD_S * dt)
    r_bf = np.einsum("nij,nj->ni", rot, y[:, :3])
    v_bf = np.einsum("nij,nj->ni", rot, y[:, 3:6]) - np.cross(_OMEGA, r_bf)
    # out: (r, v)_bf = [[R, 0], [−[ω×]R, R]] (r, v)_in
    out = np.zeros((n, 6, 6))
    out[:, :3, :3] = rot
    out[:, 3:, 3:] = rot
    out[:, 3:, :3] = -np.einsum("ij,njk->nik", W, rot)
    partials = np.einsum("nij,njk,kl->nil", out, y[:, 6:].reshape(n, 6, 6), E)
    return np.hstack([r_bf, v_bf]), partials
