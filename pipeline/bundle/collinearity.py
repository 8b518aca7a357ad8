"""Observation equations of the self-calibrating bundle (Kenefick 1971 eq. 1) and their Jacobians.

For the reading (x, y) of point j on photograph i, with x̄ = x − x_p, ȳ = y − y_p, r² = x̄² + ȳ²,
K = k₁r² + k₂r⁴ + k₃r⁶ and U = T_i (X_j − X^c_i) (:mod:`.rotation`), the two equations are

    F_x = x̄ + x̄K + p₁(r² + 2x̄²) + 2p₂x̄ȳ + c·U_x/U_z = 0
    F_y = ȳ + ȳK + 2p₁x̄ȳ + p₂(r² + 2ȳ²) + c·U_y/U_z = 0

— the measured coordinate corrected for distortion (the convention of SPEC and ``camera.toml``,
:meth:`pipeline.camera.Distortion.correction`) equals the central projection −c·U_x/U_z onto the
positive. (The seed's OCR prints the projection without its sign; with the camera's z axis pointing
away from the object, U_z < 0 in front of the camera, and −c·U/U_z puts a point at +X of a vertical
photograph at +x on the positive.)

Two ways to turn eq. 1 into residuals (``model``):

``"forward"`` (default)
    the reading is *predicted*: x̄ₚ solves x̄ₚ + Δ(x̄ₚ) = −c·U/U_z (the inverse of the correction, by
    Newton's method; :func:`ideal_to_measured`), and F = (x − x_p) − x̄ₚ is the residual of the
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

from .rotation import orientation

INNER = ("xp", "yp", "c", "k1", "k2", "k3", "p1", "p2")
INNER_UNITS = ("mm", "mm", "mm", "mm^-2", "mm^-4", "mm^-6", "mm^-1", "mm^-1")
EXTERIOR = ("phi", "omega", "kappa", "X", "Y", "Z")
POINT = ("X", "Y", "Z")
#: What each ``model`` means, as the reports state it.
MODELS = {"forward": "forward: each reading predicted by inverting eq. 1's correction at the ideal projection "
                     "(Newton), residual = measured - predicted (mm)",
          "kenefick": "kenefick: eq. 1 as printed, distortion evaluated at the measured coordinates "
                      "(biases k1, k2 and c' by the noise)"}


def _distortion(inner, x_mm, y_mm):
    """x̄, ȳ, the corrections (Δx, Δy) and the partials of (x̄ + Δx, ȳ + Δy) w.r.t. (x̄, ȳ)."""
    xp, yp, _, k1, k2, k3, p1, p2 = inner
    xb, yb = x_mm - xp, y_mm - yp
    r2 = xb * xb + yb * yb
    K = r2 * (k1 + r2 * (k2 + r2 * k3))
    dK = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3))          # ∂K/∂(x̄) = dK·x̄
    dx = xb * K + p1 * (r2 + 2 * xb * xb) + 2 * p2 * xb * yb
    dy = yb * K + 2 * p1 * xb * yb + p2 * (r2 + 2 * yb * yb)
    gxx = 1 + K + xb * xb * dK + 6 * p1 * xb + 2 * p2 * yb
    gxy = xb * yb * dK + 2 * p1 * yb + 2 * p2 * xb
    gyy = 1 + K + yb * yb * dK + 2 * p1 * xb + 6 * p2 * yb
    return xb, yb, r2, dx, dy, gxx, gxy, gyy


def ideal_to_measured(inner, ideal_mm, iterations=12, tol_mm=1e-12):
    """x̄ (about the principal point, mm) whose corrected coordinate x̄ + Δ(x̄) is ``ideal_mm``.

    Newton's method on the 2×2 system, started from x̄ = ideal − Δ(ideal); quadratic convergence, to
    below 1e-12 mm in two or three steps for corrections under 1 mm. Returns x̄ and a bool per
    reading, false where it did not converge (far outside any format, where the polynomial turns).
    """
    xp, yp = inner[0], inner[1]
    d = _distortion(inner, ideal_mm[:, 0] + xp, ideal_mm[:, 1] + yp)
    xb, yb = ideal_mm[:, 0] - d[3], ideal_mm[:, 1] - d[4]
    for _ in range(iterations):
        _, _, _, dx, dy, gxx, gxy, gyy = _distortion(inner, xb + xp, yb + yp)
        hx, hy = xb + dx - ideal_mm[:, 0], yb + dy - ideal_mm[:, 1]
        det = gxx * gyy - gxy * gxy
        xb = xb - (gyy * hx - gxy * hy) / det
        yb = yb - (gxx * hy - gxy * hx) / det
        with np.errstate(invalid="ignore"):
            if not np.nanmax(np.abs(np.r_[hx, hy]), initial=0.0) > tol_mm:
                break
    # converged where the last residual was below 1e-9 mm: the step after it is quadratically smaller
    with np.errstate(invalid="ignore"):
        ok = np.hypot(hx, hy) < 1e-9
    return np.stack([xb, yb], -1), ok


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


def residuals(inner, exterior, points, photo, point, xy_mm, model="forward"):
    """F of the observation equations (mm), shape (n_obs, 2); see the module docstring."""
    return evaluate(inner, exterior, points, photo, point, xy_mm, jacobians=False, model=model)[0]


def evaluate(inner, exterior, points, photo, point, xy_mm, jacobians=True, model="forward"):
    """Residuals F and the three Jacobian blocks of Kenefick's eq. 2, vectorised over readings.

    The work is done in blocks of readings (:mod:`.chunks`); see :func:`_evaluate` for the
    parameters and what is returned.
    """
    from .chunks import CHUNK, for_blocks
    n = np.asarray(photo).size
    if n <= CHUNK:
        return _evaluate(inner, exterior, points, photo, point, xy_mm, jacobians, model)
    F, uz = np.empty((n, 2)), np.empty(n)
    Ji, Je, Jp = (np.empty((n, 2, k)) for k in (8, 6, 3)) if jacobians else (None, None, None)

    def run(a, b):
        r = _evaluate(inner, exterior, points, photo[a:b], point[a:b], xy_mm[a:b], jacobians, model)
        F[a:b], uz[a:b] = r[0], r[4]
        if jacobians:
            Ji[a:b], Je[a:b], Jp[a:b] = r[1], r[2], r[3]

    for_blocks(run, n)
    return F, Ji, Je, Jp, uz


def _evaluate(inner, exterior, points, photo, point, xy_mm, jacobians=True, model="forward"):
    """Residuals F and the three Jacobian blocks of Kenefick's eq. 2, vectorised over readings.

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
    inner = np.asarray(inner, float)
    c = inner[2]
    Tp, axes = _photo_frames(exterior)                       # once per photograph
    T = Tp[photo]
    d = points[point] - exterior[photo, 3:]
    U = np.einsum("nij,nj->ni", T, d)
    iz = 1.0 / U[:, 2]
    qx, qy = U[:, 0] * iz, U[:, 1] * iz
    if model == "kenefick":
        at = xy_mm
    elif model == "forward":
        pred, ok = ideal_to_measured(inner, -c * np.stack([qx, qy], -1))
        at = np.where(ok[:, None], pred + inner[:2], xy_mm)
    else:
        raise ValueError(f"model {model!r}; expected 'forward' or 'kenefick'")
    xb, yb, r2, dx, dy, gxx, gxy, gyy = _distortion(inner, at[:, 0], at[:, 1])
    F = np.stack([xb + dx + c * qx, yb + dy + c * qy], -1)      # eq. 1 at `at`: 0 where predicted
    if model == "forward":
        det = gxx * gyy - gxy * gxy
        Ginv = np.stack([np.stack([gyy, -gxy], -1), np.stack([-gxy, gxx], -1)], -2) / det[:, None, None]
        F = np.where(ok[:, None], xy_mm - at, np.einsum("nab,nb->na", Ginv, F))
    if not jacobians:
        return F, None, None, None, U[:, 2]
    n = F.shape[0]
    Ji = np.empty((n, 2, 8))
    Ji[:, 0, 0], Ji[:, 0, 1] = -gxx, -gxy
    Ji[:, 1, 0], Ji[:, 1, 1] = -gxy, -gyy
    Ji[:, 0, 2], Ji[:, 1, 2] = qx, qy
    r4 = r2 * r2
    Ji[:, 0, 3], Ji[:, 0, 4], Ji[:, 0, 5] = xb * r2, xb * r4, xb * r4 * r2
    Ji[:, 1, 3], Ji[:, 1, 4], Ji[:, 1, 5] = yb * r2, yb * r4, yb * r4 * r2
    Ji[:, 0, 6], Ji[:, 0, 7] = r2 + 2 * xb * xb, 2 * xb * yb
    Ji[:, 1, 6], Ji[:, 1, 7] = 2 * xb * yb, r2 + 2 * yb * yb
    # ∂(c U_x/U_z, c U_y/U_z)/∂U = c/U_z · [[1, 0, −q_x], [0, 1, −q_y]]; ∂U/∂X_j = T;
    # ∂U/∂(φ, ω, κ) = a × U with the axes a of :func:`_photo_frames`; ∂U/∂X^c = −T
    ci = c * iz
    Je = np.empty((n, 2, 6))
    Jp = np.empty((n, 2, 3))
    Jp[:, 0] = ci[:, None] * (T[:, 0] - qx[:, None] * T[:, 2])
    Jp[:, 1] = ci[:, None] * (T[:, 1] - qy[:, None] * T[:, 2])
    for k in range(3):                                       # the three angles
        dU = np.cross(axes[photo, k], U) if k < 2 else np.stack([U[:, 1], -U[:, 0], np.zeros(n)], -1)
        Je[:, 0, k] = ci * (dU[:, 0] - qx * dU[:, 2])
        Je[:, 1, k] = ci * (dU[:, 1] - qy * dU[:, 2])
    Je[:, :, 3:] = -Jp
    if model == "forward":               # ∂F/∂θ = G⁻¹ ∂F₁/∂θ (module docstring)
        Ji, Je, Jp = (np.einsum("nab,nbk->nak", Ginv, J) for J in (Ji, Je, Jp))
    return F, Ji, Je, Jp, U[:, 2]
