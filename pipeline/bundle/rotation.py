"""The orientation matrix T(φ, ω, κ) of a photograph, as Kenefick (1971, eq. 1) writes it.

T takes object-space vectors to the camera frame: U = T (X − X^c). Its elements, in Kenefick's
names (the OCR of the seed gives C′ as sω sκ − cω sφ sκ; orthogonality requires sω cκ):

    A  =  cφ cκ     B  = cω sκ − sω sφ cκ     C  = sω sκ + cω sφ cκ
    A′ = −cφ sκ     B′ = cω cκ + sω sφ sκ     C′ = sω cκ − cω sφ sκ
    D  = −sφ        E  = −sω cφ               F  = cω cφ

that is T = R₃(κ) R₂(φ) R₁(ω) with R₁(ω) = [[1, 0, 0], [0, cω, sω], [0, −sω, cω]],
R₂(φ) = [[cφ, 0, sφ], [0, 1, 0], [−sφ, 0, cφ]], R₃(κ) = [[cκ, sκ, 0], [−sκ, cκ, 0], [0, 0, 1]]:
ω is applied first (about X), then φ, then κ (about the optical axis). Angles are listed
φ, ω, κ everywhere in this package, as Kenefick lists them.

References
----------
Kenefick, J. F., Gyer, M. S., Harp, B. F. (1971), In-flight calibration of the Apollo 14 500 mm
Hasselblad camera, NASA CR-115176, eq. 1 (the matrix T_i).
"""
import numpy as np

from pipeline.geometry.rotation import elementary

#: Kenefick's orientation angles, in the order listed everywhere in the bundle
KENEFICK_ANGLES = ("phi", "omega", "kappa")


def _factors(phi, omega, kappa):
    """R₁(ω) = R_x(ω), R₂(φ) = R_y(φ), R₃(κ) = R_z(κ) and their derivatives."""
    r1, d1 = elementary("x", omega)
    r2, d2 = elementary("y", phi)
    r3, d3 = elementary("z", kappa)
    return r1, r2, r3, d1, d2, d3


def orientation(phi, omega, kappa):
    """T(φ, ω, κ), object frame → camera frame (Kenefick 1971 eq. 1); arrays of shape S give (S, 3, 3)."""
    r1, r2, r3, *_ = _factors(*(np.asarray(a, float) for a in (phi, omega, kappa)))
    return r3 @ r2 @ r1


def orientation_derivatives(phi, omega, kappa):
    """T and its partials.

    Returns
    -------
    T : ndarray, shape (..., 3, 3)
    dT : ndarray, shape (..., 3, 3, 3)
        ∂T/∂φ, ∂T/∂ω, ∂T/∂κ along the last axis (the order of :data:`KENEFICK_ANGLES`).
    """
    r1, r2, r3, d1, d2, d3 = _factors(*(np.asarray(a, float) for a in (phi, omega, kappa)))
    T = r3 @ r2 @ r1
    return T, np.stack([r3 @ d2 @ r1, r3 @ r2 @ d1, d3 @ r2 @ r1], -1)


def angles_of(T):
    """(φ, ω, κ) of orientation matrices T (..., 3, 3): φ = −asin D, ω = atan2(−E, F), κ = atan2(−A′, A)."""
    T = np.asarray(T, float)
    phi = -np.arcsin(np.clip(T[..., 2, 0], -1.0, 1.0))
    omega = np.arctan2(-T[..., 2, 1], T[..., 2, 2])
    kappa = np.arctan2(-T[..., 1, 0], T[..., 0, 0])
    return np.stack([phi, omega, kappa], -1)


def looking_at(station_km, target_km, kappa_rad):
    """Orientation matrices of cameras at ``station_km`` whose optical axes pass through ``target_km``.

    The camera's −z axis (the line of sight) points at the target; its x axis is the object X axis
    made perpendicular to the line of sight (the camera "level"), then turned by κ about the axis.
    Vectorised over the leading axis of the arrays.
    """
    s = np.atleast_2d(np.asarray(station_km, float))
    t = np.atleast_2d(np.asarray(target_km, float))
    z = s - t
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    ref = np.broadcast_to(np.array([1.0, 0.0, 0.0]), z.shape)
    x = ref - np.sum(ref * z, -1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    level = np.stack([x, y, z], -2)                       # rows: camera axes in the object frame
    k = np.broadcast_to(np.asarray(kappa_rad, float), z.shape[:1])
    ck, sk = np.cos(k), np.sin(k)
    o, zr = np.ones_like(ck), np.zeros_like(ck)
    r3 = np.stack([np.stack([ck, sk, zr], -1), np.stack([-sk, ck, zr], -1), np.stack([zr, zr, o], -1)], -2)
    return r3 @ level
