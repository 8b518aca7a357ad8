"""Compiled kernels (numba) of the points' elimination from the normal equations.

:func:`eliminate_points` makes one pass over the points, each point's readings together, and
forms everything the reduced camera system needs (:mod:`.normal`, Kenefick 1971 §2.2): the
readings' sums into the inner-cone and exposure blocks (C, U, H and their right-hand sides), each
point's V = Σ J_pᵀJ_p + V₀ (damped) and its inverse, N_cp's blocks W_i (inner × point) and W_e (one
per reading), and the products N_cp V⁻¹ N_pc of the elimination, summed per pair of photographs
that share the point into the blocks of S_ee. The same sums written with numpy broadcasting cost
several passes through memory per product over a million readings; here each reading's numbers
are used while they are in registers. No Python loop runs per reading or per point.

The pairs' blocks are addressed through ``pair_slot``: for each point, its readings' pairs (t ≤ u
in the point's order) in loop order, each the index of the block (photograph a ≤ photograph b) it
adds to (:func:`pair_keys` gives the keys, :class:`~.normal.Structure` the slots, once per block).

Compiled on first use and cached on disk (``cache=True``), so a new process loads them. Compiled
with numpy's error model: a division by zero (a singular V, a point at the projection centre) gives
inf / NaN, which the callers diagnose, never a ``ZeroDivisionError`` raised out of compiled code
(issue 28: a retrograde orbit's velocity made the dispatcher return ``SystemError``).
"""
import numpy as np
from numba import njit, prange


@njit(cache=True, error_model="numpy")
def pair_keys(order, ptr, photo, n_photos):
    """The key a·m + b (a ≤ b the photographs) of every pair of readings (t ≤ u) of each point, in
    the order :func:`eliminate_points` visits them."""
    n = ptr.size - 1
    total = 0
    for p in range(n):
        k = ptr[p + 1] - ptr[p]
        total += k * (k + 1) // 2
    keys = np.empty(total, np.int64)
    s = 0
    for p in range(n):
        for t in range(ptr[p], ptr[p + 1]):
            jt = photo[order[t]]
            for u in range(t, ptr[p + 1]):
                ju = photo[order[u]]
                keys[s] = min(jt, ju) * n_photos + max(jt, ju)
                s += 1
    return keys


@njit(cache=True, parallel=True, error_model="numpy")
def eliminate_points(Ji, Je, Jp, F, w, fi, fe, fp, photo, order, ptr, V0, gp0, lam, pair_slot, n_slots, n_photos,
                     n_spans):
    """One pass over the points: the normal equations' blocks and the points' elimination.

    The points are cut into ``n_spans`` spans of about equal readings, run in parallel, each with
    its own sums of the blocks shared between points (returned with a leading span axis, for the
    caller to add).

    Parameters
    ----------
    Ji, Je, Jp : (N, 2, 8), (N, 2, 6), (N, 2, 3)
        Jacobians of the readings.
    F : (N, 2)
        Residuals.
    w : (N,)
        Each reading's whitening: √(weight)/σ.
    fi, fe, fp : (8,), (m, 6), (n, 3)
        1 for a free parameter, 0 for a fixed one (its column zeroed).
    photo : (N,) int
    order, ptr : the readings sorted by point and each point's span in ``order``.
    V0, gp0 : (n, 3, 3), (n, 3)
        The points' a-priori weights (and unit diagonals of fixed ones) and right-hand sides.
    lam : float
        Marquardt's λ for the points' diagonal.
    pair_slot : (Σ k(k+1)/2,) int
        The block of S_ee each pair of readings of a point adds to (module docstring).

    Returns
    -------
    Per span: C (s, 8, 8), gi (s, 8), U (s, m, 6, 6), ge (s, m, 6), H (s, m, 6, 8) — Σ JᵀJ and −JᵀF
    of the whitened readings (undamped) — and Sii (s, 8, 8) = Σ W_i V⁻¹ W_iᵀ, Sei (s, m, 6, 8) =
    Σ W_e V⁻¹ W_iᵀ, P (s, slots, 6, 6) = Σ W_e V⁻¹ W_eᵀ, ri (s, 8) = Σ W_i V⁻¹ g_p, re (s, m, 6) =
    Σ W_e V⁻¹ g_p, the parts the elimination subtracts; per point and reading: Vinv (n, 3, 3),
    gp (n, 3), Wi (n, 8, 3), We (N, 6, 3).
    """
    N = F.shape[0]
    n = ptr.size - 1
    cum = np.zeros(n + 1, np.int64)             # where each point's pairs start in pair_slot
    for p in range(n):
        k = ptr[p + 1] - ptr[p]
        cum[p + 1] = cum[p] + k * (k + 1) // 2
    cuts = np.zeros(n_spans + 1, np.int64)
    for c in range(1, n_spans + 1):
        cuts[c] = np.searchsorted(ptr, (N * c) // n_spans)
    cuts[n_spans] = n
    C = np.zeros((n_spans, 8, 8))
    gi = np.zeros((n_spans, 8))
    U = np.zeros((n_spans, n_photos, 6, 6))
    ge = np.zeros((n_spans, n_photos, 6))
    H = np.zeros((n_spans, n_photos, 6, 8))
    Sii = np.zeros((n_spans, 8, 8))
    Sei = np.zeros((n_spans, n_photos, 6, 8))
    P = np.zeros((n_spans, n_slots, 6, 6))
    ri = np.zeros((n_spans, 8))
    re = np.zeros((n_spans, n_photos, 6))
    Vinv = np.zeros((n, 3, 3))
    gp = np.zeros((n, 3))
    Wi = np.zeros((n, 8, 3))
    We = np.zeros((N, 6, 3))
    for c in prange(n_spans):
        _eliminate_span(cuts[c], cuts[c + 1], cum, Ji, Je, Jp, F, w, fi, fe, fp, photo, order, ptr, V0, gp0, lam,
                        pair_slot, C[c], gi[c], U[c], ge[c], H[c], Sii[c], Sei[c], P[c], ri[c], re[c],
                        Vinv, gp, Wi, We)
    return C, gi, U, ge, H, Vinv, gp, Wi, We, Sii, Sei, P, ri, re


@njit(cache=True, error_model="numpy")
def _eliminate_span(p0, p1, cum, Ji, Je, Jp, F, w, fi, fe, fp, photo, order, ptr, V0, gp0, lam, pair_slot,
                    C, gi, U, ge, H, Sii, Sei, P, ri, re, Vinv, gp, Wi, We):
    """:func:`eliminate_points` over the points p0 … p1 − 1 into this span's sums."""
    max_k = 0
    for p in range(p0, p1):
        max_k = max(max_k, ptr[p + 1] - ptr[p])
    Y = np.zeros((max_k, 6, 3))                    # W_e V⁻¹ of the point's readings
    Z = np.zeros((8, 3))                           # W_i V⁻¹
    V = np.zeros((3, 3))
    g = np.zeros(3)
    ji = np.zeros((2, 8))                          # one reading, whitened and masked
    je = np.zeros((2, 6))
    jp = np.zeros((2, 3))
    f = np.zeros(2)
    for p in range(p0, p1):
        a, b = ptr[p], ptr[p + 1]
        s = cum[p]
        for r in range(3):
            g[r] = gp0[p, r]
            for c in range(3):
                V[r, c] = V0[p, r, c]
        for t in range(a, b):
            k = order[t]
            j = photo[k]
            wk = w[k]
            for o in range(2):
                f[o] = F[k, o] * wk
                for c in range(8):
                    ji[o, c] = Ji[k, o, c] * wk * fi[c]
                for c in range(6):
                    je[o, c] = Je[k, o, c] * wk * fe[j, c]
                for c in range(3):
                    jp[o, c] = Jp[k, o, c] * wk * fp[p, c]
            for o in range(2):
                fo = f[o]
                for r in range(3):
                    x = jp[o, r]
                    g[r] -= x * fo
                    for c in range(3):
                        V[r, c] += x * jp[o, c]
                    for c in range(8):
                        Wi[p, c, r] += ji[o, c] * x
                    for c in range(6):
                        We[k, c, r] += je[o, c] * x
                for r in range(8):
                    x = ji[o, r]
                    gi[r] -= x * fo
                    for c in range(8):
                        C[r, c] += x * ji[o, c]
                for r in range(6):
                    x = je[o, r]
                    ge[j, r] -= x * fo
                    for c in range(6):
                        U[j, r, c] += x * je[o, c]
                    for c in range(8):
                        H[j, r, c] += x * ji[o, c]
        for r in range(3):
            V[r, r] *= 1.0 + lam
        # V⁻¹ by the adjugate (a singular V gives inf / nan, caught by the caller)
        A0 = V[1, 1] * V[2, 2] - V[1, 2] * V[2, 1]
        A1 = V[1, 2] * V[2, 0] - V[1, 0] * V[2, 2]
        A2 = V[1, 0] * V[2, 1] - V[1, 1] * V[2, 0]
        det = V[0, 0] * A0 + V[0, 1] * A1 + V[0, 2] * A2
        Vi = Vinv[p]
        Vi[0, 0] = A0 / det
        Vi[0, 1] = (V[0, 2] * V[2, 1] - V[0, 1] * V[2, 2]) / det
        Vi[0, 2] = (V[0, 1] * V[1, 2] - V[0, 2] * V[1, 1]) / det
        Vi[1, 0] = A1 / det
        Vi[1, 1] = (V[0, 0] * V[2, 2] - V[0, 2] * V[2, 0]) / det
        Vi[1, 2] = (V[0, 2] * V[1, 0] - V[0, 0] * V[1, 2]) / det
        Vi[2, 0] = A2 / det
        Vi[2, 1] = (V[0, 1] * V[2, 0] - V[0, 0] * V[2, 1]) / det
        Vi[2, 2] = (V[0, 0] * V[1, 1] - V[0, 1] * V[1, 0]) / det
        for r in range(3):
            gp[p, r] = g[r]
        # Z = W_i V⁻¹; S_ii and r_i parts
        for r in range(8):
            for c in range(3):
                Z[r, c] = Wi[p, r, 0] * Vi[0, c] + Wi[p, r, 1] * Vi[1, c] + Wi[p, r, 2] * Vi[2, c]
            ri[r] += Z[r, 0] * g[0] + Z[r, 1] * g[1] + Z[r, 2] * g[2]
            for c in range(8):
                Sii[r, c] += Z[r, 0] * Wi[p, c, 0] + Z[r, 1] * Wi[p, c, 1] + Z[r, 2] * Wi[p, c, 2]
        for t in range(a, b):
            k = order[t]
            j = photo[k]
            y = Y[t - a]
            for r in range(6):
                for c in range(3):
                    y[r, c] = We[k, r, 0] * Vi[0, c] + We[k, r, 1] * Vi[1, c] + We[k, r, 2] * Vi[2, c]
                re[j, r] += y[r, 0] * g[0] + y[r, 1] * g[1] + y[r, 2] * g[2]
                for c in range(8):
                    Sei[j, r, c] += y[r, 0] * Wi[p, c, 0] + y[r, 1] * Wi[p, c, 1] + y[r, 2] * Wi[p, c, 2]
        for t in range(a, b):
            kt = order[t]
            for u in range(t, b):
                ku = order[u]
                slot = pair_slot[s]
                s += 1
                tt, kk = t, ku
                if photo[kt] > photo[ku]:          # the block (a ≤ b) is the transpose: swap the pair
                    tt, kk = u, kt
                y = Y[tt - a]
                for r in range(6):
                    for c in range(6):
                        P[slot, r, c] += y[r, 0] * We[kk, c, 0] + y[r, 1] * We[kk, c, 1] + y[r, 2] * We[kk, c, 2]
                if t != u and photo[kt] == photo[ku]:   # two readings on one photograph: both orders
                    y = Y[u - a]
                    for r in range(6):
                        for c in range(6):
                            P[slot, r, c] += y[r, 0] * We[kt, c, 0] + y[r, 1] * We[kt, c, 1] + y[r, 2] * We[kt, c, 2]


@njit(cache=True, parallel=True, error_model="numpy")
def back_substitute_points(Vinv, bp, Wi, We, photo, order, ptr, di, de):
    """δ_p = V⁻¹ (b_p − W_iᵀ δ_i − Σ W_eᵀ δ_e) of every point, in parallel over points (the points'
    own terms; a term of groups tied to points is the caller's)."""
    n = ptr.size - 1
    dp = np.zeros((n, 3))
    for p in prange(n):
        t0 = bp[p, 0]
        t1 = bp[p, 1]
        t2 = bp[p, 2]
        for c in range(8):
            t0 -= Wi[p, c, 0] * di[c]
            t1 -= Wi[p, c, 1] * di[c]
            t2 -= Wi[p, c, 2] * di[c]
        for t in range(ptr[p], ptr[p + 1]):
            k = order[t]
            j = photo[k]
            for c in range(6):
                x = de[j, c]
                t0 -= We[k, c, 0] * x
                t1 -= We[k, c, 1] * x
                t2 -= We[k, c, 2] * x
        for r in range(3):
            dp[p, r] = Vinv[p, r, 0] * t0 + Vinv[p, r, 1] * t1 + Vinv[p, r, 2] * t2
    return dp


@njit(cache=True, parallel=True, error_model="numpy")
def collinearity_rows(inner, T, axes, exterior, points, photo, point, xy_mm, forward, jacobians):
    """Kenefick's eq. 1 for every reading, in parallel over readings (:mod:`.collinearity`, whose
    module docstring states the equations, the two models and the fall-back of a prediction that
    does not converge). ``T`` (m, 3, 3) and ``axes`` (m, 2, 3) are each photograph's rotation and
    its φ, ω axes (:func:`~.collinearity._photo_frames`). Returns F (n, 2), J_inner (n, 2, 8),
    J_exterior (n, 2, 6), J_point (n, 2, 3) (empty (0, 2, k) without ``jacobians``) and U_z (n,)."""
    n = photo.size
    xp, yp, c, k1, k2, k3, p1, p2 = (inner[0], inner[1], inner[2], inner[3], inner[4], inner[5],
                                     inner[6], inner[7])
    F = np.empty((n, 2))
    uz = np.empty(n)
    nj = n if jacobians else 0
    Ji = np.empty((nj, 2, 8))
    Je = np.empty((nj, 2, 6))
    Jp = np.empty((nj, 2, 3))
    for k in prange(n):
        j, p = photo[k], point[k]
        d0 = points[p, 0] - exterior[j, 3]
        d1 = points[p, 1] - exterior[j, 4]
        d2 = points[p, 2] - exterior[j, 5]
        U0 = T[j, 0, 0] * d0 + T[j, 0, 1] * d1 + T[j, 0, 2] * d2
        U1 = T[j, 1, 0] * d0 + T[j, 1, 1] * d1 + T[j, 1, 2] * d2
        U2 = T[j, 2, 0] * d0 + T[j, 2, 1] * d1 + T[j, 2, 2] * d2
        iz = 1.0 / U2
        qx, qy = U0 * iz, U1 * iz
        ax, ay = xy_mm[k, 0], xy_mm[k, 1]
        ok = False
        if forward:
            ix, iy = -c * qx, -c * qy
            # Newton on x̄ + Δ(x̄) = ideal, started from ideal − Δ(ideal) (collinearity.ideal_to_measured)
            r2 = ix * ix + iy * iy
            K = r2 * (k1 + r2 * (k2 + r2 * k3))
            xb = ix - (ix * K + p1 * (r2 + 2 * ix * ix) + 2 * p2 * ix * iy)
            yb = iy - (iy * K + 2 * p1 * ix * iy + p2 * (r2 + 2 * iy * iy))
            hx = hy = np.inf
            for _ in range(12):
                r2 = xb * xb + yb * yb
                K = r2 * (k1 + r2 * (k2 + r2 * k3))
                dK = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3))
                gxx = 1 + K + xb * xb * dK + 6 * p1 * xb + 2 * p2 * yb
                gxy = xb * yb * dK + 2 * p1 * yb + 2 * p2 * xb
                gyy = 1 + K + yb * yb * dK + 2 * p1 * xb + 6 * p2 * yb
                hx = xb + xb * K + p1 * (r2 + 2 * xb * xb) + 2 * p2 * xb * yb - ix
                hy = yb + yb * K + 2 * p1 * xb * yb + p2 * (r2 + 2 * yb * yb) - iy
                det = gxx * gyy - gxy * gxy
                xb, yb = xb - (gyy * hx - gxy * hy) / det, yb - (gxx * hy - gxy * hx) / det
                if not max(abs(hx), abs(hy)) > 1e-12:
                    break
            ok = np.sqrt(hx * hx + hy * hy) < 1e-9
            if ok:
                ax, ay = xb + xp, yb + yp
        xb, yb = ax - xp, ay - yp
        r2 = xb * xb + yb * yb
        K = r2 * (k1 + r2 * (k2 + r2 * k3))
        dK = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3))
        dx = xb * K + p1 * (r2 + 2 * xb * xb) + 2 * p2 * xb * yb
        dy = yb * K + 2 * p1 * xb * yb + p2 * (r2 + 2 * yb * yb)
        gxx = 1 + K + xb * xb * dK + 6 * p1 * xb + 2 * p2 * yb
        gxy = xb * yb * dK + 2 * p1 * yb + 2 * p2 * xb
        gyy = 1 + K + yb * yb * dK + 2 * p1 * xb + 6 * p2 * yb
        f0, f1 = xb + dx + c * qx, yb + dy + c * qy
        g00, g01, g10, g11 = 1.0, 0.0, 0.0, 1.0
        if forward:
            det = gxx * gyy - gxy * gxy
            g00, g01, g10, g11 = gyy / det, -gxy / det, -gxy / det, gxx / det
            if ok:
                f0, f1 = xy_mm[k, 0] - ax, xy_mm[k, 1] - ay
            else:
                f0, f1 = g00 * f0 + g01 * f1, g10 * f0 + g11 * f1
        F[k, 0], F[k, 1] = f0, f1
        uz[k] = U2
        if not jacobians:
            continue
        r4 = r2 * r2
        # the Jacobians of eq. 1 first, then (forward) G⁻¹ times each column, in place
        Ji[k, 0, 0], Ji[k, 0, 1], Ji[k, 1, 0], Ji[k, 1, 1] = -gxx, -gxy, -gxy, -gyy
        Ji[k, 0, 2], Ji[k, 1, 2] = qx, qy
        Ji[k, 0, 3], Ji[k, 0, 4], Ji[k, 0, 5] = xb * r2, xb * r4, xb * r4 * r2
        Ji[k, 1, 3], Ji[k, 1, 4], Ji[k, 1, 5] = yb * r2, yb * r4, yb * r4 * r2
        Ji[k, 0, 6], Ji[k, 0, 7] = r2 + 2 * xb * xb, 2 * xb * yb
        Ji[k, 1, 6], Ji[k, 1, 7] = 2 * xb * yb, r2 + 2 * yb * yb
        ci = c * iz
        for m in range(3):
            if m < 2:      # ∂U/∂(φ, ω) = a × U
                w0, w1, w2 = axes[j, m, 0], axes[j, m, 1], axes[j, m, 2]
                du0, du1, du2 = w1 * U2 - w2 * U1, w2 * U0 - w0 * U2, w0 * U1 - w1 * U0
            else:          # ∂U/∂κ = −e_z × U
                du0, du1, du2 = U1, -U0, 0.0
            Je[k, 0, m] = ci * (du0 - qx * du2)
            Je[k, 1, m] = ci * (du1 - qy * du2)
            pa = ci * (T[j, 0, m] - qx * T[j, 2, m])       # ∂U/∂X_j = T, ∂U/∂X^c = −T
            pb = ci * (T[j, 1, m] - qy * T[j, 2, m])
            Jp[k, 0, m], Jp[k, 1, m] = pa, pb
            Je[k, 0, 3 + m], Je[k, 1, 3 + m] = -pa, -pb
        if forward:
            for m in range(8):
                t0, t1 = Ji[k, 0, m], Ji[k, 1, m]
                Ji[k, 0, m], Ji[k, 1, m] = g00 * t0 + g01 * t1, g10 * t0 + g11 * t1
            for m in range(6):
                t0, t1 = Je[k, 0, m], Je[k, 1, m]
                Je[k, 0, m], Je[k, 1, m] = g00 * t0 + g01 * t1, g10 * t0 + g11 * t1
            for m in range(3):
                t0, t1 = Jp[k, 0, m], Jp[k, 1, m]
                Jp[k, 0, m], Jp[k, 1, m] = g00 * t0 + g01 * t1, g10 * t0 + g11 * t1
    return F, Ji, Je, Jp, uz
