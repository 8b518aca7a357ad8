"""The normal equations reduced by eliminating the points (Kenefick 1971 §2.2; Brown's reduced system).

With the readings whitened (divided by σ and multiplied by √(robust weight)) the Gauss–Newton
step of the merged observation equations (Kenefick eq. 6) solves the normal equations (eqs. 7, 8)

    [ N_cc + W_cc    N_cp       ] [δ_c]   [b_c]
    [ N_cpᵀ          N_pp + W_pp] [δ_p] = [b_p]

where c collects the inner cone (8) and the exposures (6 per photograph), p the points (3 each),
and the W's are the a-priori weights. N_pp + W_pp is block diagonal in 3 × 3 (one block per point,
independent points), so the points are eliminated block by block:

    S = N_cc + W_cc − N_cp V⁻¹ N_cpᵀ,      S δ_c = b_c − N_cp V⁻¹ b_p,
    δ_p = V⁻¹ (b_p − N_cpᵀ δ_c)           (back-substitution).

S (the reduced camera system, order 8 + 6m) is formed from the per-reading blocks: N_cp has one
6 × 3 block per reading (photograph × point) and an 8 × 3 block per point (inner cone × point);
the exposure–exposure part of N_cp V⁻¹ N_cpᵀ is a sum over the pairs of photographs that share
points. All of it is one compiled pass over the points (:func:`~.kernels.eliminate_points`); the
blocks of S are then placed in a dense array or a sparse CSC matrix. Fixed parameters are carried
with zero columns and a unit diagonal, so their correction is zero.
Levenberg–Marquardt damping multiplies every diagonal element of the normal matrix by (1 + λ).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2, eqs. 7–8. Brown, Davis & Johnson (1964).
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pipeline.interrupts import compiled


def segment_sum(index, values, n):
    """Σ of ``values`` (n_obs, …) grouped by ``index`` into ``n`` groups → (n, …); one bincount per element."""
    shape = values.shape[1:]
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((n, flat.shape[1]))
    for k in range(flat.shape[1]):          # loop over the ≤ 64 matrix elements, never over readings
        out[:, k] = np.bincount(index, flat[:, k], minlength=n)
    return out.reshape((n,) + shape)


@dataclass
class Structure:
    """Index arrays that depend only on which point is read on which photograph (kept over iterations)."""

    n_photos: int
    n_points: int
    order_point: np.ndarray             # readings sorted by point
    indptr_point: np.ndarray            # each point's span in order_point
    photo: np.ndarray                   # the photograph of each reading
    pairs: tuple = None                 # the blocks of S_ee (:func:`_pairs`), made on first use

    @classmethod
    def of(cls, photo, point, n_photos, n_points):
        order_point = np.argsort(point, kind="stable")
        indptr_point = np.r_[0, np.cumsum(np.bincount(point, minlength=n_points))]
        return cls(n_photos, n_points, order_point, indptr_point, np.ascontiguousarray(photo, np.int64))


def matvec3(A, v):
    """Per-item A v for A (n, p, 3), v (n, 3) → (n, p)."""
    return A[:, :, 0] * v[:, None, 0] + A[:, :, 1] * v[:, None, 1] + A[:, :, 2] * v[:, None, 2]


@dataclass
class Reduced:
    """The reduced camera system and what back-substitution needs."""

    S: object               # ndarray or scipy.sparse.csc_matrix, order 8 + 6m (undamped? see damping)
    rhs: np.ndarray
    Vinv: np.ndarray        # (n_points, 3, 3)
    bp: np.ndarray          # (n_points, 3)
    Wi: np.ndarray          # (n_points, 8, 3) inner × point
    We: np.ndarray          # (n_obs, 6, 3) exposure × point, per reading
    photo: np.ndarray
    point: np.ndarray
    diag_full: np.ndarray   # diagonal of the whole (unreduced, undamped) normal matrix over c
    Wq: np.ndarray = None   # (n_points, 3, k) the points' coupling to the groups tied to them (altimeter biases)
    q_cols: np.ndarray = None   # (k,) their columns in S
    order_point: np.ndarray = None      # the readings sorted by point, and each point's span
    indptr_point: np.ndarray = None

    def _q_index(self, dq):
        """Where the point-tied groups are in a vector of the groups' corrections ``dq``."""
        return self.q_cols - (self.rhs.size - dq.size)

    def back_substitute(self, dc, dq=None):
        """δ_p = V⁻¹ (b_p − N_cpᵀ δ_c − N_pq δ_q) for a camera correction dc (8 + 6m,) and the
        groups' dq → (n_points, 3) (:func:`~.kernels.back_substitute_points`)."""
        from pipeline.bundle.kernels import back_substitute_points
        di, de = np.ascontiguousarray(dc[:8], float), np.ascontiguousarray(dc[8:], float).reshape(-1, 6)
        dp = compiled(back_substitute_points, self.Vinv, self.bp, self.Wi, self.We, self.photo, self.order_point,
                      self.indptr_point, di, de)
        if self.Wq is not None and dq is not None:
            dp -= matvec3(self.Vinv, np.einsum("pag,g->pa", self.Wq, dq[self._q_index(dq)]))
        return dp

    def functional_variance(self, solve, h_points, n_photos):
        """Cofactor hᵀ N⁻¹ h of a linear function hᵀδp of the points alone (``h_points`` (n_points, 3)):
        h_pᵀV⁻¹h_p + tᵀS⁻¹t with t = N_cp V⁻¹ h_p — e.g. the mean radius of the points, without any
        point's full covariance."""
        v = matvec3(self.Vinv, h_points)
        t = np.zeros(self.rhs.size)
        t[:8] = np.einsum("pka,pa->k", self.Wi, v)
        te = segment_sum(self.photo, np.einsum("nka,na->nk", self.We, v[self.point]), n_photos)
        t[8:8 + 6 * n_photos] = te.ravel()            # the groups after the exposures: only those tied to points
        if self.Wq is not None:
            t[self.q_cols] = np.einsum("pag,pa->g", self.Wq, v)
        return float(np.sum(h_points * v) + t @ solve(t))

    def point_functionals(self, h_points):
        """One linear function per point, hₚᵀδp (``h_points`` (n_points, 3), e.g. each point's radial
        direction): the cofactor of its own part hₚᵀV⁻¹hₚ (n_points,) and the coupling
        T = N_cp V⁻¹ h (order of the reduced system × n_points), so that the functions' cofactor
        matrix is diag(own) + Tᵀ S⁻¹ T (Kenefick 1971 §2.2: Q_pp = V⁻¹ + V⁻¹ N_cpᵀ S⁻¹ N_cp V⁻¹).
        Dense T: for blocks of a site's size, not for thousands of photographs."""
        v = matvec3(self.Vinv, h_points)
        n_pts = v.shape[0]
        T = np.zeros((self.rhs.size, n_pts))
        T[:8] = np.einsum("pka,pa->kp", self.Wi, v)
        te = np.einsum("nka,na->nk", self.We, v[self.point])                 # per reading (n_obs, 6)
        rows = 8 + 6 * self.photo[:, None] + np.arange(6)
        np.add.at(T, (rows, np.broadcast_to(self.point[:, None], rows.shape)), te)
        if self.Wq is not None:
            T[self.q_cols] = np.einsum("pag,pa->gp", self.Wq, v)
        return np.sum(h_points * v, axis=1), T

    def point_covariance(self, solve, points, chunk=512):
        """Cofactor blocks Q_pp of chosen points: V⁻¹ + V⁻¹ N_cpᵀ S⁻¹ N_cp V⁻¹ — vectorised, in
        chunks of ``chunk`` points (3 right-hand sides each per solve), so that every point of a
        block costs a few solves, not one each."""
        points = np.atleast_1d(np.asarray(points, np.int64))
        nc, out = self.rhs.size, []
        pos = -np.ones(self.Vinv.shape[0], np.int64)
        for c0 in range(0, points.size, chunk):
            P = points[c0:c0 + chunk]
            k = P.size
            pos[P] = np.arange(k)
            B = np.zeros((nc, k, 3))
            B[:8] = np.transpose(self.Wi[P], (1, 0, 2))
            o = np.flatnonzero(pos[self.point] >= 0)                 # readings of these points
            rows = 8 + 6 * self.photo[o][:, None] + np.arange(6)
            np.add.at(B, (rows, pos[self.point[o]][:, None]), self.We[o])
            if self.Wq is not None:
                B[self.q_cols] += np.transpose(self.Wq[P], (2, 0, 1))
            B = np.einsum("ckb,kba->cka", B, self.Vinv[P]).reshape(nc, 3 * k)
            X = solve(B).reshape(nc, k, 3)
            out.append(self.Vinv[P] + np.einsum("cka,ckb->kab", B.reshape(nc, k, 3), X))
            pos[P] = -1
        return np.concatenate(out) if out else np.zeros((0, 3, 3))


def _pairs(structure):
    """The blocks of S_ee (photograph pairs a ≤ b sharing a point, and every diagonal) and the slot
    of each pair of readings of a point (:mod:`.kernels`); made once per structure."""
    if structure.pairs is None:
        from pipeline.bundle.kernels import pair_keys
        m = structure.n_photos
        keys = pair_keys(structure.order_point, structure.indptr_point, structure.photo, m)
        diag = np.arange(m, dtype=np.int64) * (m + 1)
        uniq, inv = np.unique(np.r_[keys, diag], return_inverse=True)
        structure.pairs = (inv[:keys.size].astype(np.int64), uniq // m, uniq % m)
    return structure.pairs


def reduce_normals(F, Ji, Je, Jp, photo, point, structure, priors, lam=0.0, dense=True, w=None, fi=None, fe=None,
                   fp=None, spans=None):
    """Form the reduced camera system from the readings' residuals and Jacobians.

    Parameters
    ----------
    F : ndarray (n_obs, 2)
        Residuals.
    Ji, Je, Jp : ndarray (n_obs, 2, 8), (n_obs, 2, 6), (n_obs, 2, 3)
        Jacobians.
    priors : dict
        ``C0`` (8, 8) and ``g0`` (8,) for the inner cone, ``U0`` (m, 6, 6), ``ge`` (m, 6) for the
        exposures, ``V0`` (n, 3, 3), ``gp`` (n, 3) for the points: the a-priori weights (plus unit
        diagonals for fixed parameters) and their right-hand sides −W(x − x₀).
    lam : float
        Levenberg–Marquardt λ: the diagonal of the normal matrix is multiplied by (1 + λ).
    dense : bool
        Return S as a dense array (small blocks) or as a sparse CSC matrix.
    w : ndarray (n_obs,), optional
        Each reading's whitening √(weight)/σ (default 1: F and J already whitened).
    fi, fe, fp : ndarray (8,), (m, 6), (n, 3), optional
        1 for a free parameter, 0 for a fixed one, whose columns are zeroed (default all free).
    spans : int, optional
        Spans of points run in parallel (default: the threads numba has, for more than 20,000
        readings; one below).
    """
    from numba import get_num_threads

    from pipeline.bundle.kernels import eliminate_points
    m, n = structure.n_photos, structure.n_points
    slot, sa, sb = _pairs(structure)
    nobs = F.shape[0]
    w = np.ones(nobs) if w is None else w
    fi = np.ones(8) if fi is None else fi
    fe = np.ones((m, 6)) if fe is None else fe
    fp = np.ones((n, 3)) if fp is None else fp
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)            # noqa: E731
    if spans is None:
        spans = get_num_threads() if nobs > 20000 else 1
    C, gi, U, ge, H, Vinv, gp, Wi, We, Sii, Sei, P, ri, re = compiled(
        eliminate_points, f64(Ji), f64(Je), f64(Jp), f64(F), f64(w), f64(fi), f64(fe), f64(fp), structure.photo,
        structure.order_point, structure.indptr_point, f64(priors["V0"]), f64(priors["gp"]), float(lam), slot,
        sa.size, m, spans)
    if spans > 1:
        C, gi, U, ge, H, Sii, Sei, P, ri, re = (x.sum(0) for x in (C, gi, U, ge, H, Sii, Sei, P, ri, re))
    else:
        C, gi, U, ge, H, Sii, Sei, P, ri, re = (x[0] for x in (C, gi, U, ge, H, Sii, Sei, P, ri, re))
    C = C + priors["C0"]
    gi = gi + priors["g0"]
    U = U + priors["U0"]
    ge = ge + priors["ge"]
    diag_full = np.r_[np.diag(C), np.einsum("jii->ji", U).ravel()]
    if lam:
        C = C + np.diag(np.diag(C)) * lam
        idx = np.arange(6)
        U[:, idx, idx] *= 1.0 + lam
    S_ii = C - Sii
    S_ei = (H - Sei).reshape(6 * m, 8)
    rhs = np.r_[gi - ri, (ge - re).ravel()]
    P = -P
    d = sa == sb
    P[np.flatnonzero(d)] += U[sa[d]]
    nc = 8 + 6 * m
    a6 = np.arange(6)
    rows = np.broadcast_to(8 + 6 * sa[:, None, None] + a6[:, None], P.shape)
    cols = np.broadcast_to(8 + 6 * sb[:, None, None] + a6[None, :], P.shape)
    if dense:
        S = np.empty((nc, nc))
        S[:8, :8] = S_ii
        S[8:, :8] = S_ei
        S[:8, 8:] = S_ei.T
        S[8:, 8:] = 0.0
        S[rows, cols] = P
        S[cols, rows] = P
    else:
        off = ~d
        r_e, c_e, v_e = rows.ravel(), cols.ravel(), P.ravel()
        lo_r, lo_c, lo_v = cols[off].ravel(), rows[off].ravel(), P[off].ravel()
        ie_r = np.repeat(np.arange(8, nc), 8)
        ie_c = np.tile(np.arange(8), 6 * m)
        ii_r, ii_c = np.repeat(np.arange(8), 8), np.tile(np.arange(8), 8)
        S = sp.csc_matrix((np.concatenate([S_ii.ravel(), S_ei.ravel(), S_ei.ravel(), v_e, lo_v]),
                           (np.concatenate([ii_r, ie_r, ie_c, r_e, lo_r]),
                            np.concatenate([ii_c, ie_c, ie_r, c_e, lo_c]))), shape=(nc, nc))
    return Reduced(S, rhs, Vinv, gp, Wi, We, photo, point, diag_full, order_point=structure.order_point,
                   indptr_point=structure.indptr_point)
