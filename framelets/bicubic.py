"""Evaluation of a bicubic tensor-product B-spline with its first partials, compiled (numba).

The least-squares matching interpolates the search scan by scipy's ``RectBivariateSpline``
(FITPACK's interpolating bicubic spline, ``s = 0``); this evaluates the same spline — its knots
and coefficients as FITPACK made them — at many points, the value and both first partials in one
pass (de Boor's recurrence for the four nonzero cubic B-splines and their derivatives on each
axis), where ``ev`` is called three times and locates the knot spans each time.

References
----------
de Boor, C. (1978), A Practical Guide to Splines, ch. X (B-splines and their derivatives).
Dierckx, P. (1993), Curve and Surface Fitting with Splines (FITPACK: ``regrid``, ``bispev``).
"""
import numpy as np
from numba import njit


@njit(cache=True)
def _basis(t, k, x, N, dN):
    """Span index l (t[l] ≤ x < t[l+1], clamped to the spline's interval) and the k+1 nonzero
    B-splines of degree k at x (N) and their derivatives (dN)."""
    n = t.size
    lo, hi = k, n - k - 2                       # valid spans
    x = min(max(x, t[lo]), t[hi + 1])           # FITPACK clamps the argument to the spline's interval
    l = lo
    if x >= t[hi]:
        l = hi
    elif x > t[lo]:
        a, b = lo, hi
        while b - a > 1:                        # bisection: t[a] ≤ x < t[b]
            m = (a + b) // 2
            if t[m] <= x:
                a = m
            else:
                b = m
        l = a
    # degree k − 1 values first (for the derivative), then degree k
    h = N                                       # the values, raised in degree in place
    for i in range(k + 1):
        h[i] = 0.0
    h[0] = 1.0
    for j in range(1, k + 1):
        if j == k:                              # the derivative from the degree k − 1 values
            for i in range(k + 1):
                dN[i] = 0.0
            for i in range(k):
                d = t[l + i + 1] - t[l + i + 1 - k]
                if d > 0:
                    c = k * h[i] / d
                    dN[i] -= c
                    dN[i + 1] += c
        saved = 0.0
        for r in range(j):
            left = x - t[l + 1 - j + r]
            right = t[l + 1 + r] - x
            d = left + right
            temp = h[r] / d if d != 0 else 0.0
            h[r] = saved + right * temp
            saved = left * temp
        h[j] = saved
    return l


@njit(cache=True)
def bicubic_eval(tv, tu, c, v, u):
    """The spline (knots ``tv`` in v, ``tu`` in u, coefficients ``c`` of FITPACK's layout, v major)
    and its partials ∂/∂v, ∂/∂u at points (v, u) → three arrays (n,)."""
    k = 3
    nu = tu.size - k - 1
    n = v.size
    f = np.empty(n)
    fv = np.empty(n)
    fu = np.empty(n)
    Nv, dNv = np.zeros(k + 1), np.zeros(k + 1)
    Nu, dNu = np.zeros(k + 1), np.zeros(k + 1)
    for p in range(n):
        lv = _basis(tv, k, v[p], Nv, dNv)
        lu = _basis(tu, k, u[p], Nu, dNu)
        s = sv = su = 0.0
        for i in range(k + 1):
            row = (lv - k + i) * nu + (lu - k)
            a = e = 0.0
            for j in range(k + 1):
                cij = c[row + j]
                a += cij * Nu[j]
                e += cij * dNu[j]
            s += Nv[i] * a
            sv += dNv[i] * a
            su += Nv[i] * e
        f[p], fv[p], fu[p] = s, sv, su
    return f, fv, fu
