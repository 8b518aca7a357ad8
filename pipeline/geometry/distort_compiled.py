"""The fixed-point inverse of the lens distortion, compiled (numba): :meth:`pipeline.geometry.camera.Distortion.distort`.

Kept apart from :mod:`pipeline.geometry.camera` so that numba is imported only when a distortion is first
inverted, not by every command that reads a camera file.
"""
import numpy as np
from numba import njit

from pipeline.geometry.brown import brown_correction

_brown_compiled = njit(cache=True, error_model="numpy")(brown_correction)


@njit(cache=True, error_model="numpy")
def distort_points(xi, yi, k1, k2, k3, p1, p2, iterations):
    """:meth:`Distortion.distort` on flat arrays: the same correction as :meth:`Distortion.correction`."""
    n = xi.size
    xo, yo = np.empty(n), np.empty(n)
    for i in range(n):
        x, y = xi[i], yi[i]
        step = np.inf
        for _ in range(iterations):
            dx, dy = _brown_compiled(x, y, k1, k2, k3, p1, p2)
            xn, yn = xi[i] - dx, yi[i] - dy
            step = max(abs(xn - x), abs(yn - y))
            x, y = xn, yn
            if step < 1e-10:                  # NaN compares False: all steps then run
                break
        if step < 1e-6:
            xo[i], yo[i] = x, y
        else:                                 # diverging (or NaN): not a position on this film
            xo[i], yo[i] = np.nan, np.nan
    return xo, yo
