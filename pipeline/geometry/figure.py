"""The figure of the Moon from feature coordinates: mean radius and least-squares surfaces.

Surfaces X²/a² + Y²/b² + Z²/c² = 1 about a centre (fixed at the centre of mass, or free: centre of
figure vs centre of mass), fitted by Gauss–Newton on the radial residual

    ε_i = ``|p_i − c|`` − ρ(u_i),   ρ(u) = (u_x²/a² + u_y²/b² + u_z²/c²)^(−1/2),  u = (p − c)/``|p − c|``,

with analytic partials (checked against finite differences in the tests):

* ``sphere``   a = b = c = R;
* ``ellipse``  the equatorial ellipse Jones fitted (semi-axis a toward 0°, b toward 90° longitude);
  its polar semi-axis is tied to (a + b)/2, which for near-equatorial data (``|lat|`` ≤ 5°) changes the
  fit by less than a metre, and is reported but not independent;
* ``spheroid`` a = b (equatorial), c (polar);
* ``triaxial`` a, b, c free.

Weighted (1/σ²) and robust (Huber loss) variants; standard errors from the
inverse normal matrix scaled by the variance of unit weight.

References
----------
Jones 1969, "Contour charts" (equatorial ellipse 1736.589 / 1734.213 km); Light 1972, the
triaxial ellipsoid X²/a² + Y²/b² + Z²/c² = 1.
"""
from dataclasses import dataclass

import numpy as np

SURFACES = ("sphere", "ellipse", "spheroid", "triaxial")

# parameter names and the map params -> (a, b, c) with its Jacobian, per surface
_MODELS = {
    "sphere": (["r_km"], lambda p: (p[0], p[0], p[0]), np.array([[1.0], [1.0], [1.0]])),
    "ellipse": (["a_km", "b_km"], lambda p: (p[0], p[1], 0.5 * (p[0] + p[1])),
                np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])),
    "spheroid": (["a_km", "c_km"], lambda p: (p[0], p[0], p[1]), np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])),
    "triaxial": (["a_km", "b_km", "c_km"], lambda p: (p[0], p[1], p[2]), np.eye(3)),
}


def surface_residuals(points_km, axes_km, centre_km, jacobian=True):
    """Radial residuals ε (km) and their partials w.r.t. (a, b, c) and the centre.

    Returns
    -------
    eps : (n,)
    d_axes : (n, 3)   ∂ε/∂(a, b, c)
    d_centre : (n, 3) ∂ε/∂(c_x, c_y, c_z)
    """
    A = np.asarray(axes_km, float)
    v = np.asarray(points_km, float) - np.asarray(centre_km, float)
    d = np.linalg.norm(v, axis=1)
    u = v / d[:, None]
    s = (u ** 2 / A ** 2).sum(1)
    rho = s ** -0.5
    eps = d - rho
    if not jacobian:
        return eps, None, None
    d_axes = -(rho ** 3)[:, None] * u ** 2 / A ** 3
    grad_u = -(rho ** 3)[:, None] * u / A ** 2                       # ∂ρ/∂u
    proj = grad_u - (grad_u * u).sum(1, keepdims=True) * u           # (I − uuᵀ)∇ρ
    d_centre = -u + proj / d[:, None]
    return eps, d_axes, d_centre


@dataclass
class SurfaceFit:
    name: str
    axes_km: tuple
    centre_km: tuple
    sigma: dict
    rms_m: float
    n: int
    iterations: int
    condition_number: float = float("nan")
    undetermined: dict = None        # parameter -> why the data do not determine it

    def document(self):
        a, b, c = self.axes_km
        return {"a_km": a, "b_km": b, "c_km": c, "centre_km": list(self.centre_km), "sigma": self.sigma,
                "rms_m": self.rms_m, "n": self.n, "function_evaluations": self.iterations,
                "condition_number": self.condition_number,
                "determined": not self.undetermined,
                "undetermined": dict(self.undetermined or {})}


#: A fitted semi-axis or centre coordinate with a standard error above this is not determined by the
#: data: the Moon's axes differ by about 2 km, so a σ of 1 km says nothing about them.
MAX_SIGMA_KM = 1.0
#: Parameters correlated above this cannot be told apart by the data (e.g. c and the centre's z from
#: near-equatorial sites).
MAX_CORRELATION = 0.999


def fit_surface(points_km, surface, free_centre=False, sigma_m=None, robust=False, huber_k=2.0,
                max_sigma_km=MAX_SIGMA_KM):
    """Least-squares fit of one surface to selenographic points (km).

    Solved by scipy's trust-region reflective least squares with the analytic Jacobian, the axes
    bounded to [0.5, 1.5] of the mean radius and the centre to ±0.5 of it, so that a surface the
    data cannot determine (a free-centre triaxial ellipsoid over one site) stays finite; its
    standard errors then say so, and ``condition_number`` is reported.

    Parameters
    ----------
    surface : {'sphere', 'ellipse', 'spheroid', 'triaxial'}
    free_centre : bool
        Also estimate the centre (centre of figure relative to the centre of mass).
    sigma_m : array_like, optional
        σ of each point's radius (m): weights 1/σ².
    robust : bool
        Huber loss (``huber_k`` robust σ of a first plain fit), against mountains and valleys.
    max_sigma_km : float
        A parameter whose standard error exceeds this, that ends at a bound, or that is correlated
        above :data:`MAX_CORRELATION` with another is reported in ``undetermined`` (with the
        reason) and its σ as None: the data do not determine it, whatever number the fit ends at.
    """
    from scipy.optimize import least_squares
    names, to_axes, T = _MODELS[surface]
    p = np.asarray(points_km, float)
    r = np.linalg.norm(p, axis=1)
    rm = r.mean()
    k = len(names)
    sw = np.ones(r.size) if sigma_m is None else 1.0 / (np.asarray(sigma_m, float) * 1e-3)

    def split(x):
        return to_axes(x[:k]), (x[k:] if free_centre else np.zeros(3))

    def fun(x):
        ax, c = split(x)
        return sw * surface_residuals(p, ax, c, False)[0]

    def jac(x):
        ax, c = split(x)
        _, da, dc = surface_residuals(p, ax, c)
        J = da @ T
        return sw[:, None] * (np.hstack([J, dc]) if free_centre else J)

    x0 = np.r_[np.full(k, rm), np.zeros(3 if free_centre else 0)]
    lo = np.r_[np.full(k, 0.5 * rm), np.full(3 if free_centre else 0, -0.5 * rm)]
    hi = np.r_[np.full(k, 1.5 * rm), np.full(3 if free_centre else 0, 0.5 * rm)]
    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    w = np.ones(r.size)
    if robust:
        scale = 1.4826 * np.median(np.abs(sol.fun - np.median(sol.fun))) + 1e-12
        sol = least_squares(fun, sol.x, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                            loss="huber", f_scale=huber_k * scale, xtol=1e-12, ftol=1e-12, gtol=1e-12)
        a = np.abs(sol.fun) / (huber_k * scale)
        w = np.where(a <= 1, 1.0, 1.0 / np.maximum(a, 1e-12))     # Huber's IRLS weights
    ax, c = split(sol.x)
    eps = surface_residuals(p, ax, c, False)[0]
    J = jac(sol.x)
    N = J.T @ (J * w[:, None])
    dof = max(r.size - J.shape[1], 1)
    s0 = np.sum(w * sol.fun ** 2) / dof
    cond = float(np.linalg.cond(N))
    pnames = list(names) + (["centre_x_km", "centre_y_km", "centre_z_km"] if free_centre else [])
    undetermined = {}
    try:
        cov = np.linalg.inv(N) * s0
        sig = np.sqrt(np.abs(np.diag(cov)))
        sa = np.sqrt(np.abs(np.diag(T @ cov[:k, :k] @ T.T)))
        sigma = {"a_km": float(sa[0]), "b_km": float(sa[1]), "c_km": float(sa[2])}
        if free_centre:
            sigma["centre_km"] = [float(x) for x in sig[k:]]
        corr = cov / np.outer(sig, sig)
        for i, nm in enumerate(pnames):
            if sig[i] > max_sigma_km:
                undetermined[nm] = f"standard error {sig[i]:.3g} km > {max_sigma_km:g} km"
            others = [j for j in range(len(pnames)) if j != i and abs(corr[i, j]) > MAX_CORRELATION]
            if others:
                undetermined.setdefault(nm, f"correlated {corr[i, others[0]]:+.4f} with {pnames[others[0]]}")
    except np.linalg.LinAlgError:
        sigma = {"a_km": None, "b_km": None, "c_km": None}
        undetermined = {nm: "singular normal equations" for nm in pnames}
    at_bound = np.isclose(sol.x, lo, rtol=0, atol=1e-6 * rm) | np.isclose(sol.x, hi, rtol=0, atol=1e-6 * rm)
    for i in np.flatnonzero(at_bound):
        undetermined.setdefault(pnames[i], "ends at the bound of the search")
    # the σ of what is not determined is not a number to quote
    axis_of = {"r_km": "abc", "a_km": "a" if surface != "spheroid" else "ab", "b_km": "b", "c_km": "c"}
    for nm in undetermined:
        for ax_name in axis_of.get(nm, ""):
            sigma[f"{ax_name}_km"] = None
        if nm.startswith("centre_") and "centre_km" in sigma:
            sigma["centre_km"]["xyz".index(nm[7])] = None
    return SurfaceFit(surface + ("_free_centre" if free_centre else ""),
                      tuple(float(x) for x in ax), tuple(float(x) for x in c), sigma,
                      float(np.sqrt(np.mean(eps ** 2)) * 1e3), int(r.size), int(sol.nfev), cond, undetermined)


def mean_radius(radius_km, weights=None):
    """Arithmetic (or weighted, e.g. area-weighted) mean radius and the σ of the mean (m)."""
    r = np.asarray(radius_km, float)
    if weights is None:
        return float(r.mean()), float(r.std(ddof=1) / np.sqrt(r.size) * 1e3)
    w = np.asarray(weights, float)
    m = np.sum(w * r) / np.sum(w)
    n_eff = np.sum(w) ** 2 / np.sum(w ** 2)
    var = np.sum(w * (r - m) ** 2) / np.sum(w)
    return float(m), float(np.sqrt(var / n_eff) * 1e3)


def figure_document(points_km, sigma_m=None, robust=False):
    """``figure.json`` of the SPEC contract: mean radius and every surface, fixed and free centre."""
    p = np.asarray(points_km, float)
    r = np.linalg.norm(p, axis=1)
    m, sm = mean_radius(r)
    fits = {}
    for s in SURFACES:
        for free in (False, True):
            f = fit_surface(p, s, free, sigma_m=sigma_m, robust=robust)
            fits[f.name] = f.document()
    return {"n_features": int(r.size), "mean_radius_km": m, "sigma_mean_m": sm,
            "weighted": sigma_m is not None, "robust": bool(robust), "fits": fits}
