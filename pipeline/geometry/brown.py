"""Brown's lens distortion polynomial (Kenefick 1971 eq. 1), written once for NumPy arrays and
for the compiled point-by-point inversion (:mod:`pipeline.geometry.distort_compiled`)."""


def brown_correction(x, y, k1, k2, k3, p1, p2):
    """The correction (dx, dy) of :class:`Distortion`, arithmetic only: numpy arrays, or
    scalars in :func:`pipeline.geometry.distort_compiled.distort_points` (one formula for both)."""
    xx, yy, xy2 = x * x, y * y, 2.0 * x * y
    r2 = xx + yy
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))          # Horner: evaluated in every step of distort()
    return x * radial + p1 * (r2 + 2.0 * xx) + p2 * xy2, y * radial + p1 * xy2 + p2 * (r2 + 2.0 * yy)
