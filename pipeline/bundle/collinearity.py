"""Observation equations of the self-calibrating bundle (Kenefick 1971 eq. 1) and their Jacobians.

For the reading (x, y) of point j on photograph i, with x̄ = x − x_p, ȳ = y − y_p, r² = x̄² + ȳ²,
K = k₁r² + k₂r⁴ + k₃r⁶ and U = T_i (X_j − X^c_i) (:mod:`~pipeline.bundle.rotation`), the two equations are

    F_x = x̄ + x̄K + p₁(r² + 2x̄²) + 2p₂x̄ȳ + c·U_x/U_z = 0
    F_y = ȳ + ȳK + 2p₁x̄ȳ + p₂(r² + 2ȳ²) + c·U_y/U_z = 0

— the measured coordinate corrected for distortion (the convention of SPEC and ``camera.toml``,
:meth:`pipeline.geometry.camera.Distortion.correction`) equals the central projection −c·U_x/U_z onto the
positive. (The seed's OCR prints the projection without its sign; with the camera's z axis pointing
away from the object, U_z < 0 in front of the camera, and −c·U/U_z puts a point at +X of a vertical
photograph at +x on the positive.)

Two ways to turn eq. 1 into residuals (``model``):

``"forward"`` (default)
    the reading is *predicted*: x̄ₚ solves x̄ₚ + Δ(x̄ₚ) = −c·U/U_z (the inverse of the correction, by
    Newton's method; :func:`~.kernels.collinearity_rows`), and F = (x − x_p) − x̄ₚ is the residual of the
    measured coordinate itself, in mm on the positive. Its Jacobian is G⁻¹ times that of eq. 1,
    G = ∂(x̄ + Δ)/∂x̄ at x̄ₚ (implicit differentiation: G dx̄ₚ = −∂F₁/∂θ).
``"kenefick"``
    eq. 1 as printed, the distortion evaluated at the *measured* coordinates, as in Kenefick's
    linearisation "evaluated with measured quantities" (eq. 2); F is the residual v of eq. 2. Its
    noise is G·ε, not ε: least squares then favours parameters that make G small where the
    readings are, which biases k₁, k₂ and the calibrated focal length c′ (1000 Monte Carlo trials of
    ``samples/calibrate/montecarlo-convergent-50mm.toml``, ``lunarshape calibrate --simulate
    montecarlo-convergent-50mm --model kenefick``: c′ +17.5 µm, 11.7 σ of the mean; k₁ −14.1 σ;
    the forward model's +0.95 and −0.92; ``tests/test_bundle_montecarlo.py``). Kept to reproduce
    the paper.

The inner cone is ordered x_p, y_p, c, k₁, k₂, k₃, p₁, p₂ (:data:`INNER`); an exposure φ, ω, κ,
X^c, Y^c, Z^c (:data:`EXTERIOR`); a point X, Y, Z. Image units mm, object units km, angles rad.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176: eq. 1 (observation equations), eq. 2 (their
linearised form v + Ḃδ̇ + B̈δ̈ + B⃛δ⃛ = ε, whose three matrices are returned here).
Brown, D. C. (1965), Decentering distortion of lenses (p₁, p₂).
"""
import numpy as np

from pipeline.bundle.rotation import orientation
from pipeline.interrupts import compiled

INNER = ("xp", "yp", "c", "k1", "k2", "k3", "p1", "p2")
EXTERIOR = ("phi", "omega", "kappa", "X", "Y", "Z")
#: What each ``model`` means, as the reports state it.
MODELS = {"forward": "forward: each reading predicted by inverting eq. 1's correction at the ideal projection "
                     "(Newton), residual = measured - predicted (mm)",
          "kenefick": "kenefick: eq. 1 as printed, distortion evaluated at the measured coordinates "
                      "(biases k1, k2 and c' by the noise)"}


def _photo_frames(exterior):
    """T of every photograph and the axes a_φ = R₃e_y, a_ω = −R₃R₂e_x (∂U/∂φ = a_φ × U, ∂U/∂ω = a_ω × U;
    ∂U/∂κ = −e_z × U), from T = R₃(κ) R₂(φ) R₁(ω) (:mod:`.rotation`)."""
    phi, kappa = exterior[:, 0], exterior[:, 2]
    T = orientation(exterior[:, 0], exterior[:, 1], exterior[:, 2])
    ck, sk = np.cos(kappa), np.sin(kappa)
    cp, sp = np.cos(phi), np.sin(phi)
    a_phi = np.stack([sk, ck, np.zeros_like(ck)], -1)                 # R₃ e_y
    a_omega = -np.stack([ck * cp, -sk * cp, -sp], -1)                 # −R₃ R₂ e_x
    return T, np.stack([a_phi, a_omega], 1)


def evaluate(inner, exterior, points, photo, point, xy_mm, jacobians=True, model="forward"):
    """Residuals F and the three Jacobian blocks of Kenefick's eq. 2, computed per reading in parallel
    (compiled: :func:`~.kernels.collinearity_rows`).

    Parameters
    ----------
    inner : array_like, shape (8,)
        x_p, y_p, c (mm), k₁, k₂, k₃, p₁, p₂ (:data:`INNER`).
    exterior : ndarray, shape (n_photos, 6)
        φ, ω, κ (rad), X^c, Y^c, Z^c (km) of each exposure.
    points : ndarray, shape (n_points, 3)
        X, Y, Z (km).
    photo, point : ndarray of int, shape (n_obs,)
        Photograph and point of each reading.
    xy_mm : ndarray, shape (n_obs, 2)
        The readings (x, y) on the positive, mm.
    model : "forward" | "kenefick"
        The reading predicted and compared (default), or eq. 1 at the measured coordinates; see the
        module docstring. A reading whose prediction does not converge (far outside the format)
        falls back to eq. 1 at its measured coordinates, scaled by G⁻¹ — the same residual to first
        order.

    Returns
    -------
    F : ndarray (n_obs, 2), mm
    J_inner : ndarray (n_obs, 2, 8)
    J_exterior : ndarray (n_obs, 2, 6)
    J_point : ndarray (n_obs, 2, 3)
        ∂F/∂(parameters); None when ``jacobians`` is false.
    u_z : ndarray (n_obs,)
        U_z (km); positive where the point lies behind the camera.
    """
    from pipeline.bundle.kernels import collinearity_rows
    if model not in ("forward", "kenefick"):
        raise ValueError(f"model {model!r}; expected 'forward' or 'kenefick'")
    inner = np.ascontiguousarray(inner, dtype=np.float64)
    exterior = np.ascontiguousarray(exterior, dtype=np.float64)
    T, axes = _photo_frames(exterior)                        # once per photograph
    F, Ji, Je, Jp, uz = compiled(collinearity_rows, inner, np.ascontiguousarray(T), np.ascontiguousarray(axes),
                                 exterior, np.ascontiguousarray(points, dtype=np.float64),
                                 np.ascontiguousarray(photo, dtype=np.int64),
                                 np.ascontiguousarray(point, dtype=np.int64),
                                 np.ascontiguousarray(xy_mm, dtype=np.float64), model == "forward", bool(jacobians))
    if not jacobians:
        return F, None, None, None, uz
    return F, Ji, Je, Jp, uz
