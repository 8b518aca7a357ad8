"""Camera model: attitude rotation (Jones eq. 9), projection, lens distortion (Kenefick eq. 1).

Photo frame: coordinates (a, b) in mm on the *positive* (as seen on a print), ``a`` to the right,
``b`` in the direction of flight, origin at the principal point. Camera frame: (a, b, f) with
f = −focal_mm, the positive plane lying on the object side of the lens (Jones 1969, "Transformation
equations"). The rotation R(θ, τ, φ) takes camera-frame vectors to the moon-stabilized frame;
applied to (a, b, f) it gives Jones' normal-photograph coordinates (a', b', f').

Angles are in radians, always listed swing, tilt, roll (θ, τ, φ); the order of *application* in
eq. 9 is θ (swing, about the optical axis), then φ (roll, in the Z–X plane), then τ (tilt, in the
Y–Z plane): R = R_τ · R_φ · R_θ.
"""
from dataclasses import dataclass, field
import numpy as np
from pipeline.geometry.brown import brown_correction
from pipeline.geometry.rotation import elementary

#: Jones' attitude angles in the order they are listed everywhere (not the order applied: eq. 9
#: applies swing, then roll, then tilt)
JONES_ANGLES = ("swing", "tilt", "roll")


def _rotation_factors(theta, tau, phi):
    """R_θ, R_φ, R_τ of eq. 9 and their derivatives: R_θ = R_z(θ), R_φ = R_y(−φ), R_τ = R_x(τ)."""
    r_theta, d_theta = elementary("z", theta)
    r_phi, d_phi = elementary("y", phi, sense=-1)
    r_tau, d_tau = elementary("x", tau)
    return r_theta, r_phi, r_tau, d_theta, d_phi, d_tau


def rotation(theta, tau, phi):
    """R(θ, τ, φ), camera frame → moon-stabilized frame (Jones 1969 eq. 9).

    ``R @ (a, b, f)`` is (a', b', f') of eq. 9. Vectorised: angle arrays of shape S give (S, 3, 3).
    """
    rt, rp, ru, *_ = _rotation_factors(np.asarray(theta, float), np.asarray(tau, float),
                                       np.asarray(phi, float))
    return ru @ rp @ rt


def rotation_derivatives(theta, tau, phi):
    """R and its partial derivatives ∂R/∂θ, ∂R/∂τ, ∂R/∂φ (Jones 1969, appendix, eq. 9 partials).

    Returns
    -------
    R, dR : ndarray
        ``R`` of shape (..., 3, 3); ``dR`` of shape (..., 3, 3, 3) whose last axis runs over
        (θ, τ, φ) — swing, tilt, roll.
    """
    rt, rp, ru, dt, dp, du = _rotation_factors(np.asarray(theta, float), np.asarray(tau, float),
                                               np.asarray(phi, float))
    R = ru @ rp @ rt
    dR = np.stack([ru @ rp @ dt, du @ rp @ rt, ru @ dp @ rt], -1)
    return R, dR


def jones_angles(R):
    """Swing, tilt, roll (θ, τ, φ) rad of camera → moon-stabilized rotations R (..., 3, 3): the
    inverse of :func:`rotation`.

    From R = R_τ R_φ R_θ: R₀₂ = −sin φ, (R₀₀, R₀₁) = cos φ (cos θ, sin θ), (R₂₂, R₁₂) = cos φ (cos τ,
    sin τ). So θ = atan2(R₀₁, R₀₀) and τ = atan2(R₁₂, R₂₂) in (−π, π], φ = −asin R₀₂ in [−π/2, π/2];
    exact to rounding for ``|φ|`` < π/2 (at φ = ±π/2, θ and τ are not separable and θ takes it all).
    """
    R = np.asarray(R, float)
    phi = -np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    theta = np.arctan2(R[..., 0, 1], R[..., 0, 0])
    tau = np.arctan2(R[..., 1, 2], R[..., 2, 2])
    return np.stack([theta, tau, phi], -1)


def jones_angles_jacobian(R, dR):
    """∂(θ, τ, φ)/∂q of :func:`jones_angles`, given R (..., 3, 3) and its partials dR (..., 3, 3, k)
    with respect to k parameters q; returns (..., 3, k)."""
    R, dR = np.asarray(R, float), np.asarray(dR, float)
    a, b = R[..., 0, 0, None], R[..., 0, 1, None]
    c, d = R[..., 2, 2, None], R[..., 1, 2, None]
    dtheta = (a * dR[..., 0, 1, :] - b * dR[..., 0, 0, :]) / (a * a + b * b)
    dtau = (c * dR[..., 1, 2, :] - d * dR[..., 2, 2, :]) / (c * c + d * d)
    dphi = -dR[..., 0, 2, :] / np.sqrt(1.0 - R[..., 0, 2, None] ** 2)
    return np.stack([dtheta, dtau, dphi], -2)


def image_vector(a_mm, b_mm, focal_mm):
    """The camera-frame vector (a, b, f), f = −focal_mm, of photo points (a, b) — the one place the
    sign convention of the camera frame is written (Jones 1969, "Transformation equations").

    Shape: broadcast of ``a_mm`` and ``b_mm`` plus a last axis of 3.
    """
    a, b = np.broadcast_arrays(np.asarray(a_mm, float), np.asarray(b_mm, float))
    return np.stack([a, b, np.full(a.shape, -float(focal_mm))], -1)


def project(rho_ms, R, focal_mm):
    """Positive-plane photo coordinates (mm) of rays given in the moon-stabilized frame.

    Parameters
    ----------
    rho_ms : array_like, shape (..., 3)
        Vector from the camera station to the object (km or any unit), moon-stabilized frame.
    R : array_like, shape (..., 3, 3)
        Camera → moon-stabilized rotation, :func:`rotation`.
    focal_mm : float
        Positive focal length; the camera frame uses f = −focal_mm.

    Returns
    -------
    a, b : ndarray
        Ideal (distortion-free) coordinates about the principal point.
    """
    c = np.einsum("...ji,...j->...i", R, np.asarray(rho_ms, float))  # R^T rho
    f = -float(focal_mm)
    return f * c[..., 0] / c[..., 2], f * c[..., 1] / c[..., 2]


@dataclass(frozen=True)
class Distortion:
    """Brown lens distortion in Kenefick's (1971, eq. 1) convention; coefficients for r in mm.

    The correction *added* to a measured coordinate x̄ = x − x_p is
    x̄(k₁r² + k₂r⁴ + k₃r⁶) + p₁(r² + 2x̄²) + 2p₂x̄ȳ, and for y
    ȳ(k₁r² + k₂r⁴ + k₃r⁶) + 2p₁x̄ȳ + p₂(r² + 2ȳ²).
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def correction(self, x_mm, y_mm):
        """Correction (dx, dy) in mm to add to measured coordinates about the principal point."""
        return brown_correction(np.asarray(x_mm, float), np.asarray(y_mm, float), self.k1, self.k2, self.k3, self.p1, self.p2)

    def undistort(self, x_mm, y_mm):
        """Measured → ideal coordinates (mm): x + correction(x)."""
        dx, dy = self.correction(x_mm, y_mm)
        return np.asarray(x_mm, float) + dx, np.asarray(y_mm, float) + dy

    def distort(self, x_mm, y_mm, iterations=8):
        """Ideal → measured coordinates (mm), the inverse of :meth:`undistort` by fixed-point
        iteration; converges to below 1e-11 mm for corrections under 1 mm in a few steps (each
        point stops once its step moves it by less than 1e-10 mm in both coordinates, at most
        ``iterations`` steps: each step shrinks the error by the correction's slope, below 0.1
        for such a lens and about 2·10⁻³ for the sample lenses, so what is left is at most a
        tenth of the last step). Compiled (numba), point by point: a prediction projects a few
        points at a time, where numpy's per-call overhead was the whole cost.

        Far outside the format (hundreds of mm, where the polynomial's slope exceeds one) the
        iteration diverges: such a point is NaN, without floating-point warnings, and so fails
        every in-format test (a ground point seen nearly edge-on by another photograph)."""
        from pipeline.geometry.distort_compiled import distort_points     # numba, imported when first needed
        xi, yi = np.broadcast_arrays(np.asarray(x_mm, float), np.asarray(y_mm, float))
        x, y = distort_points(np.ascontiguousarray(xi).ravel(), np.ascontiguousarray(yi).ravel(),
                               self.k1, self.k2, self.k3, self.p1, self.p2, int(iterations))
        return x.reshape(xi.shape), y.reshape(xi.shape)


@dataclass(frozen=True)
class Camera:
    """A camera file (``samples/cameras/*.toml``): geometry, distortion and the film format keys."""

    name: str
    focal_mm: float
    principal_point_mm: tuple
    format_mm: tuple
    distortion: Distortion
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    path: str = field(default="", compare=False, repr=False)     # the camera file, for messages

    def in_format(self, a_mm, b_mm, margin_mm=0.0):
        """True where (a, b) lies inside the format (about the principal point), less a margin."""
        w, h = self.format_mm
        return (np.abs(np.asarray(a_mm)) <= w / 2 - margin_mm) & (np.abs(np.asarray(b_mm)) <= h / 2 - margin_mm)


#: A lens whose modelled distortion reaches 1 mm anywhere on the format is not a mapping lens (the
#: Lunar Orbiter and Hasselblad lenses of the seeds stay below 0.1 mm), and beyond that the
#: fixed-point inverse of :meth:`Distortion.distort` stops converging.
MAX_DISTORTION_MM = 1.0
