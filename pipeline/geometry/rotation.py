"""Rotations about the coordinate axes, written once: Jones' attitude R(θ, τ, φ) (Jones 1969 eq. 9,
:func:`pipeline.geometry.camera.rotation`) and Kenefick's orientation T(φ, ω, κ) (Kenefick 1971
eq. 1, :func:`pipeline.bundle.rotation.orientation`) are products of them.

The elementary rotations, as Kenefick writes them (passive: they turn the axes, not the vectors)::

    R_x(α) = [[1, 0, 0], [0, c, s], [0, −s, c]]
    R_y(α) = [[c, 0, s], [0, 1, 0], [−s, 0, c]]
    R_z(α) = [[c, s, 0], [−s, c, 0], [0, 0, 1]]          c = cos α, s = sin α

Jones' roll turns the other way about y: R_φ = R_y(−φ) (``sense=-1``).
"""
import numpy as np

__all__ = ["elementary"]


def _stack(rows):
    return np.stack([np.stack(r, -1) for r in rows], -2)


def elementary(axis, angle_rad, sense=1):
    """The rotation about ``axis`` by ``sense · angle`` and its derivative with respect to ``angle``.

    Parameters
    ----------
    axis : {"x", "y", "z"}
    angle_rad : array_like
        Angles of any shape S (radians).
    sense : {1, -1}
        −1 for the rotation by −angle (exact: cos is even, sin odd, and only signs change).

    Returns
    -------
    R, dR : ndarray
        Of shape S + (3, 3) each: R_axis(sense · angle) and ∂R/∂angle.
    """
    a = np.asarray(angle_rad, float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    sc, ss = (c, s) if sense > 0 else (-c, -s)       # sense·cos, sense·sin, as in ∂R/∂angle
    if axis == "x":
        return (_stack([[o, z, z], [z, c, ss], [z, -ss, c]]),
                _stack([[z, z, z], [z, -s, sc], [z, -sc, -s]]))
    if axis == "y":
        return (_stack([[c, z, ss], [z, o, z], [-ss, z, c]]),
                _stack([[-s, z, sc], [z, z, z], [-sc, z, -s]]))
    if axis == "z":
        return (_stack([[c, ss, z], [-ss, c, z], [z, z, o]]),
                _stack([[-s, sc, z], [-sc, -s, z], [z, z, z]]))
    raise ValueError(f"axis {axis!r}: expected 'x', 'y' or 'z'")
