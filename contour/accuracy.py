"""Map-accuracy class of a contour chart from the σ of its heights (Light 1972).

Light's class A rule for contours: the standard error of the heights may be at most 0.3 of the
contour interval, σ_h ≤ 0.3·CI, so the smallest class-A interval that heights of standard error
σ_h support is σ_h / 0.3 (SPEC, "Figure and charts"). Light's rule for σ_h from the geometry,
σ_h = S_p·(H/B)·σ_x, is what the reduction's error model already carries into each feature's σ of
the mean, so the chart takes σ_h from there: the median over its features (a chart is judged by
its typical point, not its worst).

References
----------
Light 1972, "Mapping accuracy of lunar photography" (class A: σ_p = 3·10⁻⁴ S_m, contour interval
= σ_h / 0.3).
"""
import numpy as np

CLASS_A_RATIO = 0.3      # σ_h / contour interval at the class-A limit (Light 1972)


def class_a_interval_m(sigma_h_m):
    """The smallest contour interval (m) heights of standard error ``sigma_h_m`` support in class A.

    NaN for a NaN or negative σ; +∞ for +∞.
    """
    s = np.asarray(sigma_h_m, float)
    return np.where(s >= 0, s / CLASS_A_RATIO, np.nan)[()]


def accuracy_statement(sigma_h_m, interval_m):
    """One line for a chart: σ_h, the class-A interval it supports, and whether ``interval_m`` is class A."""
    need = float(class_a_interval_m(sigma_h_m))
    if not np.isfinite(need):
        return "σ of the heights unknown: map-accuracy class not stated (Light 1972)"
    # rounded up: an interval printed as enough must be enough
    verdict = "class A" if need <= interval_m else f"not class A (class A needs an interval ≥ {np.ceil(need):.0f} m)"
    return (f"median σ of the heights {sigma_h_m:.1f} m: contour interval {interval_m:.0f} m is {verdict} "
            f"(Light 1972: σ_h ≤ 0.3 × interval; class-A interval here {np.ceil(need):.0f} m)")
