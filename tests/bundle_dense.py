"""The bundle's whitened Jacobian as one dense matrix, column by column — the truth the reduced
system's tests compare with (small blocks only)."""
import numpy as np


def dense_jacobian(Ji, Je, Jp, photo, point, w, fi, fe, fp, n_photos, n_points):
    """J (2 n_obs × (8 + 6m + 3n)): rows x, y of each reading times its whitening ``w``, columns the
    inner cone, the exposures and the points, fixed ones (``fi``, ``fe``, ``fp`` = 0) zero."""
    nc = 8 + 6 * n_photos
    J = np.zeros((2 * photo.size, nc + 3 * n_points))
    rows = np.arange(photo.size)
    for r in range(2):
        J[2 * rows + r, :8] = Ji[:, r] * fi * w[:, None]
        for a in range(6):
            J[2 * rows + r, 8 + 6 * photo + a] = Je[:, r, a] * fe[photo, a] * w
        for a in range(3):
            J[2 * rows + r, nc + 3 * point + a] = Jp[:, r, a] * fp[point, a] * w
    return J
