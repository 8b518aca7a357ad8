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
from pathlib import Path
import tomllib

import numpy as np

from .errors import InputError


def _rotation_factors(theta, tau, phi):
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(phi), np.sin(phi)
    cu, su = np.cos(tau), np.sin(tau)
    o, z = np.ones_like(ct), np.zeros_like(ct)

    def m(rows):
        return np.stack([np.stack(r, -1) for r in rows], -2)

    r_theta = m([[ct, st, z], [-st, ct, z], [z, z, o]])
    r_phi = m([[cp, z, -sp], [z, o, z], [sp, z, cp]])
    r_tau = m([[o, z, z], [z, cu, su], [z, -su, cu]])
    d_theta = m([[-st, ct, z], [-ct, -st, z], [z, z, z]])
    d_phi = m([[-sp, z, -cp], [z, z, z], [cp, z, -sp]])
    d_tau = m([[z, z, z], [z, -su, cu], [z, -cu, -su]])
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
        x, y = np.asarray(x_mm, float), np.asarray(y_mm, float)
        r2 = x * x + y * y
        radial = self.k1 * r2 + self.k2 * r2 ** 2 + self.k3 * r2 ** 3
        dx = x * radial + self.p1 * (r2 + 2 * x * x) + 2 * self.p2 * x * y
        dy = y * radial + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * y * y)
        return dx, dy

    def undistort(self, x_mm, y_mm):
        """Measured → ideal coordinates (mm): x + correction(x)."""
        dx, dy = self.correction(x_mm, y_mm)
        return np.asarray(x_mm, float) + dx, np.asarray(y_mm, float) + dy

    def distort(self, x_mm, y_mm, iterations=8):
        """Ideal → measured coordinates (mm), the inverse of :meth:`undistort` by fixed-point
        iteration; converges to below 1e-12 mm for corrections under 1 mm in a few steps."""
        xi, yi = np.asarray(x_mm, float), np.asarray(y_mm, float)
        x, y = xi.copy(), yi.copy()
        for _ in range(iterations):
            dx, dy = self.correction(x, y)
            x, y = xi - dx, yi - dy
        return x, y


@dataclass(frozen=True)
class Camera:
    """A camera file (``samples/cameras/*.toml``): geometry, distortion and the film format keys."""

    name: str
    focal_mm: float
    principal_point_mm: tuple
    format_mm: tuple
    distortion: Distortion
    raw: dict = field(default_factory=dict, compare=False, repr=False)

    def in_format(self, a_mm, b_mm, margin_mm=0.0):
        """True where (a, b) lies inside the format (about the principal point), less a margin."""
        w, h = self.format_mm
        return (np.abs(np.asarray(a_mm)) <= w / 2 - margin_mm) & (np.abs(np.asarray(b_mm)) <= h / 2 - margin_mm)


def _need(d, key, path, kind=(int, float)):
    if key not in d:
        raise InputError(path, f"missing key '{key}'")
    v = d[key]
    if kind is not None and not isinstance(v, kind) or isinstance(v, bool):
        raise InputError(path, f"key '{key}' = {v!r}: expected {kind}")
    return v


def load_camera(path):
    """Read and check a camera file; raises :class:`InputError` naming the key on bad content."""
    path = Path(path)
    try:
        d = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise InputError(path, f"cannot read camera file: {e}") from None
    name = _need(d, "name", path, str)
    focal = float(_need(d, "focal_mm", path))
    if not focal > 0:
        raise InputError(path, f"focal_mm = {focal}: expected a positive focal length")
    pp = _need(d, "principal_point_mm", path, list)
    fmt = _need(d, "format_mm", path, list)
    if len(pp) != 2 or len(fmt) != 2:
        raise InputError(path, "principal_point_mm and format_mm must be [x, y] pairs")
    dist = d.get("distortion")
    if not isinstance(dist, dict):
        raise InputError(path, "missing table [distortion]")
    if dist.get("model") != "brown":
        raise InputError(path, f"[distortion] model = {dist.get('model')!r}: expected 'brown'")
    coeffs = {k: float(dist.get(k, 0.0)) for k in ("k1", "k2", "k3", "p1", "p2")}
    return Camera(name, focal, tuple(map(float, pp)), tuple(map(float, fmt)), Distortion(**coeffs), d)
