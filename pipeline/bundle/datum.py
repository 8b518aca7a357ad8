"""Datum of a block without control: minimal constraints or inner constraints.

Without a-priori observations of exposures or points, the collinearity equations fix the block only
up to a similarity transformation of object space (three translations, three rotations, a scale):
the normal equations have a 7-dimensional null space G. Two datums are provided.

- ``minimal`` — one exposure fixed (6 elements: its station and attitude) and one coordinate of a
  second exposure (the largest component of its base from the first: the scale). This is how
  Kenefick held "one central exposure fixed in an arbitrary position and attitude" (§3.2), with
  the scale added because a pure self-calibration has no other.
- ``inner`` — the inner constraints over the points, Gᵀ_p (X − X⁰) = 0: the corrections of the
  point coordinates from their approximations have no mean translation, rotation or scale. The
  block is adjusted under minimal constraints and then carried to the inner datum: the estimates
  by the similarity that best fits the adjusted points to their approximations, the covariances by
  the S-transformation Σ_in = P Σ_min Pᵀ, P = I − G (EᵀG)⁻¹ Eᵀ (E = G restricted to the points).

The inner cone is invariant under similarity transformations of object space (c is an angular
quantity), so its estimate and covariance do not depend on the datum.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §3.2. Brown, D. C. (1958).
"""
import numpy as np

from pipeline.bundle.rotation import angles_of, orientation, orientation_derivatives


def minimal_constraints(exterior, datum_photo=None):
    """(photo, scale_photo, scale_axis): the exposure held fixed and the coordinate that fixes the scale.

    The fixed exposure is ``datum_photo`` or the one nearest the centroid of the stations; the
    scale coordinate is the largest base component to the exposure farthest from it.
    """
    st = exterior[:, 3:]
    if datum_photo is None:
        datum_photo = int(np.argmin(np.linalg.norm(st - st.mean(0), axis=1)))
    base = st - st[datum_photo]
    far = int(np.argmax(np.linalg.norm(base, axis=1)))
    axis = int(np.argmax(np.abs(base[far])))
    return datum_photo, far, axis


def null_space(exterior, points):
    """G: the 7 similarity directions (tx, ty, tz, rx, ry, rz, scale) of all parameters.

    Returns
    -------
    Ge : ndarray (m, 6, 7), Gp : ndarray (n, 3, 7)
        Rows for the exposures (φ, ω, κ, X^c, Y^c, Z^c) and the points; the inner cone's rows are
        zero. A rotation ε about the object axes changes a station and a point by ε × X and a
        camera's orientation by T → T R(ε)ᵀ, whose angle changes solve dT = −T [ε]× by least squares.
    """
    m, n = exterior.shape[0], points.shape[0]
    centre = points.mean(0)
    Ge = np.zeros((m, 6, 7))
    Gp = np.zeros((n, 3, 7))
    Gp[:, :, :3] = np.eye(3)
    Ge[:, 3:, :3] = np.eye(3)
    T, dT = orientation_derivatives(exterior[:, 0], exterior[:, 1], exterior[:, 2])
    A = dT.reshape(m, 9, 3)
    for k in range(3):                      # three rotation axes
        e = np.zeros(3)
        e[k] = 1.0
        ex = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
        Gp[:, :, 3 + k] = np.cross(e, points - centre)
        Ge[:, 3:, 3 + k] = np.cross(e, exterior[:, 3:] - centre)
        rhs = -(T @ ex).reshape(m, 9)
        Ge[:, :3, 3 + k] = np.linalg.solve(np.einsum("nki,nkj->nij", A, A), np.einsum("nki,nk->ni", A, rhs)[..., None])[..., 0]
    Gp[:, :, 6] = points - centre
    Ge[:, 3:, 6] = exterior[:, 3:] - centre
    return Ge, Gp


def similarity_fit(source, target):
    """Scale s, rotation R and translation t minimising Σ|s R x + t − y|² (Umeyama 1991); x, y (n, 3)."""
    mx, my = source.mean(0), target.mean(0)
    X, Y = source - mx, target - my
    U, D, Vt = np.linalg.svd(Y.T @ X)
    E = np.eye(3)
    E[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ E @ Vt
    s = np.trace(np.diag(D) @ E) / np.sum(X * X)
    return s, R, my - s * R @ mx


def to_inner_datum(exterior, points, approx_points):
    """Carry an adjusted block by the similarity that fits its points to their approximations.

    Returns the transformed exterior (m, 6) and points (n, 3): stations and points by
    X → sRX + t, orientations by T → T Rᵀ.
    """
    s, R, t = similarity_fit(points, approx_points)
    pts = s * points @ R.T + t
    ext = exterior.copy()
    ext[:, 3:] = s * exterior[:, 3:] @ R.T + t
    T = orientation(exterior[:, 0], exterior[:, 1], exterior[:, 2]) @ R.T
    ext[:, :3] = angles_of(T)
    return ext, pts
