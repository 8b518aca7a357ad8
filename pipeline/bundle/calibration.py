"""Calibration results as photogrammetrists report them (Kenefick 1971 eqs. 14–16, Tables 1–8).

Definitions used (stated in every report this package writes, :data:`DEFINITIONS`):

- Gaussian radial correction K(r) = k₁r² + k₂r⁴ + k₃r⁶ (eq. 1: the measured coordinate plus x̄·K is
  the ideal one for the Gaussian focal length c), r the *measured* radius about the principal point.
- Balanced radial distortion δ′(r) and calibrated focal length c′: the radial distortion, positive
  away from the principal point (Kenefick, below eq. 14), referred to the focal length c′ for which
  it is zero at the balance radius r₀ (30 mm in Kenefick). A measured radius r maps to the ideal
  radius r(1 + K(r)) for c, that is (c′/c)·r(1 + K(r)) for c′; δ′ = r − (c′/c) r (1 + K(r)), and
  δ′(r₀) = 0 gives, exactly,

      c′ = c / (1 + K(r₀)),      δ′(r) = r (K(r₀) − K(r)) / (1 + K(r₀))
                                       = k₀′ r + k₁′ r³ + k₂′ r⁵ + k₃′ r⁷,

  k₀′ = K(r₀)/(1 + K(r₀)), k_n′ = −k_n/(1 + K(r₀)). (Kenefick's eq. 14 names k₀′, k₁′ (and k₂′ in
  Table 6); the first-order form c′ = c(1 − K(r₀)) differs from ours by c·K(r₀)², 0.1 mm for the
  500 mm lens of Table 1 — a third of its σ.)
- Decentering profile P(r) = √(p₁² + p₂²)·r² (eq. 15) and phase angle φ₀ = atan(−p₁/p₂) (eq. 16),
  measured from +x toward +y, taken in (−180°, 180°] as atan2(−p₁, p₂).
- Standard deviations by linear propagation from the full covariance of the inner cone. For P,
  whose gradient is undefined at p₁ = p₂ = 0 (every simulated design), σ_P(r) is r² times the σ of
  (p₁, p₂) along the estimated direction (p₁, p₂)/``|p|``, or along the worst direction (the largest
  eigenvalue of their 2 × 2 covariance) when ``|p|`` is below its own σ — the definition that does not
  depend on an unknown direction.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §3.2 eqs. 14–15, §3.4 eq. 16, Tables 1–8.
"""
import numpy as np

from pipeline.bundle.collinearity import INNER

DEFINITIONS = {
    "radial_correction": "K(r) = k1 r^2 + k2 r^4 + k3 r^6 (Kenefick 1971 eq. 1), r the measured radius (mm)",
    "balancing": "delta'(r) = r (K(r0) - K(r)) / (1 + K(r0)): radial distortion positive away from the principal "
                 "point, referred to c' and zero at the balance radius r0",
    "calibrated_focal_length": "c' = c / (1 + K(r0)) (exact; first-order form c (1 - K(r0)))",
    "decentering_profile": "P(r) = sqrt(p1^2 + p2^2) r^2 (Kenefick 1971 eq. 15)",
    "phase_angle": "phi0 = atan2(-p1, p2) (Kenefick 1971 eq. 16), from +x toward +y",
    "sigma_P": "r^2 times the sigma of (p1, p2) along the estimated direction, or along the worst direction "
               "when |p| < its sigma",
    "propagation": "linear, from the full 8x8 covariance of the inner cone",
}


def _K(inner, r):
    k1, k2, k3 = inner[3], inner[4], inner[5]
    r2 = np.asarray(r, float) ** 2
    return r2 * (k1 + r2 * (k2 + r2 * k3))


def balanced(inner, r0_mm, r_mm):
    """c′ (mm), δ′(r) (mm) and their gradients w.r.t. the 8 inner-cone parameters.

    Returns
    -------
    c_bal : float
    g_c : ndarray (8,)
    delta : ndarray (len(r),)
    g_delta : ndarray (len(r), 8)
    """
    inner = np.asarray(inner, float)
    r = np.atleast_1d(np.asarray(r_mm, float))
    c = inner[2]
    K0, K = _K(inner, r0_mm), _K(inner, r)
    s = 1.0 + K0
    c_bal = c / s
    g_c = np.zeros(8)
    g_c[2] = 1.0 / s
    p0 = np.array([r0_mm ** 2, r0_mm ** 4, r0_mm ** 6])
    g_c[3:6] = -c * p0 / s ** 2
    delta = r * (K0 - K) / s
    pr = np.stack([r ** 2, r ** 4, r ** 6], -1)
    g = np.zeros((r.size, 8))
    g[:, 3:6] = r[:, None] * ((p0[None, :] - pr) * s - (K0 - K)[:, None] * p0[None, :]) / s ** 2
    return c_bal, g_c, delta, g


def decentering(inner, cov, r_mm):
    """P(r) (mm), σ_P(r) (mm), φ₀ (rad) and σ_φ₀ (rad) from p₁, p₂ and their covariance."""
    p = np.asarray(inner, float)[6:8]
    C = np.asarray(cov, float)[6:8, 6:8]
    r = np.atleast_1d(np.asarray(r_mm, float))
    mag = float(np.hypot(*p))
    P = mag * r ** 2
    w, v = np.linalg.eigh(C)
    worst = float(np.sqrt(max(w[-1], 0.0)))
    if mag > 0:
        u = p / mag
        along = float(np.sqrt(max(u @ C @ u, 0.0)))
    else:
        along = worst
    s = along if mag > along else worst
    phi0 = float(np.arctan2(-p[0], p[1]))
    if mag > 0:
        g = np.array([-p[1], p[0]]) / mag ** 2
        s_phi = float(np.sqrt(max(g @ C @ g, 0.0)))
    else:
        s_phi = float("inf")
    return P, s * r ** 2, phi0, s_phi


def report(inner, cov, r0_mm, radii_mm, corner_mm):
    """The calibration as Kenefick tabulates it (Tables 1, 2): constants with σ and the profiles against r.

    Parameters
    ----------
    inner : (8,) adjusted inner cone; cov : (8, 8) its covariance (zero rows for fixed parameters).
    r0_mm : balance radius; radii_mm : radii of the table; corner_mm : radius of the format corner.
    """
    inner = np.asarray(inner, float)
    cov = np.asarray(cov, float)
    rr = np.r_[np.atleast_1d(radii_mm), corner_mm]
    c_bal, g_c, delta, g_d = balanced(inner, r0_mm, rr)
    P, sP, phi0, s_phi = decentering(inner, cov, rr)
    K0 = float(_K(inner, r0_mm))
    s = 1.0 + K0
    k_bal = {"k0'": K0 / s, "k1'": -inner[3] / s, "k2'": -inner[4] / s, "k3'": -inner[5] / s}
    g_k = {"k0'": np.r_[0, 0, 0, np.array([r0_mm ** 2, r0_mm ** 4, r0_mm ** 6]) / s ** 2, 0, 0],
           "k1'": np.r_[0, 0, 0, -1 / s + inner[3] * r0_mm ** 2 / s ** 2, inner[3] * r0_mm ** 4 / s ** 2,
                        inner[3] * r0_mm ** 6 / s ** 2, 0, 0]}
    sd = lambda g: float(np.sqrt(max(g @ cov @ g, 0.0)))     # noqa: E731
    rows = []
    for i, r in enumerate(rr[:-1]):
        rows.append({"r_mm": float(r), "delta_um": float(delta[i] * 1e3), "sigma_delta_um": sd(g_d[i]) * 1e3,
                     "P_um": float(P[i] * 1e3), "sigma_P_um": float(sP[i] * 1e3)})
    constants = {n: {"value": float(inner[i]), "sigma": float(np.sqrt(max(cov[i, i], 0.0)))}
                 for i, n in enumerate(INNER)}
    return {
        "balance_radius_mm": float(r0_mm),
        "c_balanced_mm": {"value": float(c_bal), "sigma": sd(g_c)},
        "balanced_coefficients": {k: {"value": float(v), "sigma": sd(g_k[k]) if k in g_k else None}
                                  for k, v in k_bal.items()},
        "phase_angle_deg": {"value": float(np.degrees(phi0)), "sigma": float(np.degrees(s_phi))},
        "constants": constants,
        "table": rows,
        "corner": {"r_mm": float(corner_mm), "delta_um": float(delta[-1] * 1e3),
                   "sigma_delta_um": sd(g_d[-1]) * 1e3, "P_um": float(P[-1] * 1e3),
                   "sigma_P_um": float(sP[-1] * 1e3)},
        "definitions": DEFINITIONS,
    }


def design_sigmas_um(inner, cov, r0_mm, corner_mm):
    """σ (µm) of x_p, y_p, c′, δ′(corner), P(corner): the keys of ``precision.json``."""
    inner = np.asarray(inner, float)
    c_bal, g_c, delta, g_d = balanced(inner, r0_mm, [corner_mm])
    _, sP, _, _ = decentering(np.r_[inner[:6], 0.0, 0.0], cov, [corner_mm])
    sd = lambda g: float(np.sqrt(max(g @ cov @ g, 0.0))) * 1e3      # noqa: E731
    return {"xp": float(np.sqrt(max(cov[0, 0], 0))) * 1e3, "yp": float(np.sqrt(max(cov[1, 1], 0))) * 1e3,
            "c_balanced": sd(g_c), "delta_balanced_corner": sd(g_d[0]), "P_corner": float(sP[0]) * 1e3}


def design_values_mm(inner, r0_mm, corner_mm):
    """The quantities of :func:`design_sigmas_um` themselves (mm): for the Monte Carlo scatter."""
    inner = np.asarray(inner, float)
    c_bal, _, delta, _ = balanced(inner, r0_mm, [corner_mm])
    return {"xp": inner[0], "yp": inner[1], "c_balanced": c_bal, "delta_balanced_corner": float(delta[0]),
            "p": inner[6:8].copy()}
