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

Compiled on first use and cached on disk (``cache=True``), so a new process loads them.
"""
import numpy as np
from numba import njit


@njit(cache=True)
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


@njit(cache=True)
def eliminate_points(Ji, Je, Jp, F, photo, order, ptr, V0, gp0, lam, pair_slot, n_slots, n_photos):
    """One pass over the points: the normal equations' blocks and the points' elimination.

    Parameters
    ----------
    Ji, Je, Jp : (N, 2, 8), (N, 2, 6), (N, 2, 3)
        Whitened Jacobians of the readings (fixed columns zeroed).
    F : (N, 2)
        Whitened residuals.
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
    C (8, 8), gi (8,), U (m, 6, 6), ge (m, 6), H (m, 6, 8): Σ JᵀJ and −JᵀF of the readings (undamped);
    Vinv (n, 3, 3), gp (n, 3), Wi (n, 8, 3), We (N, 6, 3);
    Sii (8, 8) = Σ W_i V⁻¹ W_iᵀ, Sei (m, 6, 8) = Σ W_e V⁻¹ W_iᵀ, P (slots, 6, 6) = Σ W_e V⁻¹ W_eᵀ,
    ri (8,) = Σ W_i V⁻¹ g_p, re (m, 6) = Σ W_e V⁻¹ g_p — the parts the elimination subtracts.
    """
    N = F.shape[0]
    n = ptr.size - 1
    C = np.zeros((8, 8))
    gi = np.zeros(8)
    U = np.zeros((n_photos, 6, 6))
    ge = np.zeros((n_photos, 6))
    H = np.zeros((n_photos, 6, 8))
    Vinv = np.zeros((n, 3, 3))
    gp = np.zeros((n, 3))
    Wi = np.zeros((n, 8, 3))
    We = np.zeros((N, 6, 3))
    Sii = np.zeros((8, 8))
    Sei = np.zeros((n_photos, 6, 8))
    P = np.zeros((n_slots, 6, 6))
    ri = np.zeros(8)
    re = np.zeros((n_photos, 6))
    max_k = 0
    for p in range(n):
        max_k = max(max_k, ptr[p + 1] - ptr[p])
    Y = np.zeros((max_k, 6, 3))                    # W_e V⁻¹ of the point's readings
    Z = np.zeros((8, 3))                           # W_i V⁻¹
    V = np.zeros((3, 3))
    g = np.zeros(3)
    s = 0
    for p in range(n):
        a, b = ptr[p], ptr[p + 1]
        for r in range(3):
            g[r] = gp0[p, r]
            for c in range(3):
                V[r, c] = V0[p, r, c]
        for t in range(a, b):
            k = order[t]
            j = photo[k]
            for o in range(2):
                f = F[k, o]
                for r in range(3):
                    x = Jp[k, o, r]
                    g[r] -= x * f
                    for c in range(3):
                        V[r, c] += x * Jp[k, o, c]
                    for c in range(8):
                        Wi[p, c, r] += Ji[k, o, c] * x
                    for c in range(6):
                        We[k, c, r] += Je[k, o, c] * x
                for r in range(8):
                    x = Ji[k, o, r]
                    gi[r] -= x * f
                    for c in range(8):
                        C[r, c] += x * Ji[k, o, c]
                for r in range(6):
                    x = Je[k, o, r]
                    ge[j, r] -= x * f
                    for c in range(6):
                        U[j, r, c] += x * Je[k, o, c]
                    for c in range(8):
                        H[j, r, c] += x * Ji[k, o, c]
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
            zg = Z[r, 0] * g[0] + Z[r, 1] * g[1] + Z[r, 2] * g[2]
            ri[r] += zg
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
                tt, uu, kk = t, u, ku
                if photo[kt] > photo[ku]:          # the block (a ≤ b) is the transpose: swap the pair
                    tt, uu, kk = u, t, kt
                y = Y[tt - a]
                for r in range(6):
                    for c in range(6):
                        P[slot, r, c] += y[r, 0] * We[kk, c, 0] + y[r, 1] * We[kk, c, 1] + y[r, 2] * We[kk, c, 2]
                if t != u and photo[kt] == photo[ku]:   # two readings on one photograph: both orders
                    y = Y[u - a]
                    for r in range(6):
                        for c in range(6):
                            P[slot, r, c] += y[r, 0] * We[kt, c, 0] + y[r, 1] * We[kt, c, 1] + y[r, 2] * We[kt, c, 2]
    return C, gi, U, ge, H, Vinv, gp, Wi, We, Sii, Sei, P, ri, re
