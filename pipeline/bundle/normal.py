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
the exposure–exposure part of N_cp V⁻¹ N_cpᵀ is a sparse product over the pairs of photographs that
share points. Everything is vectorised over readings and points (segment sums by ``np.bincount``).
Fixed parameters are carried with zero columns and a unit diagonal, so their correction is zero.
Levenberg–Marquardt damping multiplies every diagonal element of the normal matrix by (1 + λ).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2, eqs. 7–8. Brown, Davis & Johnson (1964).
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


def segment_sum(index, values, n):
    """Σ of ``values`` (n_obs, …) grouped by ``index`` into ``n`` groups → (n, …); one bincount per element."""
    shape = values.shape[1:]
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((n, flat.shape[1]))
    for k in range(flat.shape[1]):          # loop over the ≤ 64 matrix elements, never over readings
        out[:, k] = np.bincount(index, flat[:, k], minlength=n)
    return out.reshape((n,) + shape)


def inv3(V):
    """Inverses of 3 × 3 blocks (n, 3, 3) by the adjugate; singular blocks give inf/nan for the caller to catch."""
    a, b, c = V[:, 0, 0], V[:, 0, 1], V[:, 0, 2]
    d, e, f = V[:, 1, 0], V[:, 1, 1], V[:, 1, 2]
    g, h, i = V[:, 2, 0], V[:, 2, 1], V[:, 2, 2]
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    adj = np.stack([np.stack([A, -(b * i - c * h), b * f - c * e], -1),
                    np.stack([B, a * i - c * g, -(a * f - c * d)], -1),
                    np.stack([C, -(a * h - b * g), a * e - b * d], -1)], -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj / det[:, None, None]


@dataclass
class Structure:
    """Index arrays that depend only on which point is read on which photograph (kept over iterations).

    ``by_photo`` and ``by_point`` are sparse 0/1 matrices (groups × readings): a segment sum over
    the readings of each photograph or point is one sparse product with them.
    """

    order: np.ndarray       # readings sorted by photograph (for the block-sparse N_cp)
    indptr: np.ndarray      # BSR row pointer over photographs
    n_photos: int
    n_points: int
    by_photo: object = None
    by_point: object = None
    order_point: np.ndarray = None      # readings sorted by point
    indptr_point: np.ndarray = None

    @classmethod
    def of(cls, photo, point, n_photos, n_points):
        order = np.lexsort((point, photo))
        counts = np.bincount(photo, minlength=n_photos)
        n = photo.size
        ones = np.ones(n)
        by_photo = sp.csr_matrix((ones, (photo, np.arange(n))), shape=(n_photos, n))
        by_point = sp.csr_matrix((ones, (point, np.arange(n))), shape=(n_points, n))
        order_point = np.argsort(point, kind="stable")
        indptr_point = np.r_[0, np.cumsum(np.bincount(point, minlength=n_points))]
        return cls(order, np.r_[0, np.cumsum(counts)], n_photos, n_points, by_photo, by_point,
                   order_point, indptr_point)


def group_sum(G, values):
    """Σ of ``values`` (n_obs, …) by the 0/1 group matrix ``G`` (groups × n_obs) → (groups, …)."""
    flat = values.reshape(values.shape[0], -1)
    return np.asarray(G @ flat).reshape((G.shape[0],) + values.shape[1:])


def _blockwise(kernel, A, B, shape):
    """``kernel(A[a:b], B[a:b])`` into one array of ``shape``, block by block (:mod:`.chunks`)."""
    from .chunks import for_blocks
    out = np.empty(shape)

    def run(a, b):
        out[a:b] = kernel(A[a:b], B[a:b])

    for_blocks(run, shape[0])
    return out


def _atb(A, B):
    return A[:, 0, :, None] * B[:, 0, None, :] + A[:, 1, :, None] * B[:, 1, None, :]


def _ab3(A, B):
    return A[:, :, 0, None] * B[:, None, 0, :] + A[:, :, 1, None] * B[:, None, 1, :] + A[:, :, 2, None] * B[:, None, 2, :]


def atb(A, B):
    """Per-reading AᵀB for A (n, 2, p), B (n, 2, q) → (n, p, q), by broadcasting (no small matmuls)."""
    return _blockwise(_atb, A, B, (A.shape[0], A.shape[2], B.shape[2]))


def ab3(A, B):
    """Per-item A B for A (n, p, 3), B (n, 3, q) → (n, p, q), by broadcasting."""
    return _blockwise(_ab3, A, B, (A.shape[0], A.shape[1], B.shape[2]))


def abt3(A, B):
    """Per-item A Bᵀ for A (n, p, 3), B (n, q, 3) → (n, p, q), by broadcasting."""
    return A[:, :, None, 0] * B[:, None, :, 0] + A[:, :, None, 1] * B[:, None, :, 1] + A[:, :, None, 2] * B[:, None, :, 2]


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

    def _q_index(self, dq):
        """Where the point-tied groups are in a vector of the groups' corrections ``dq``."""
        return self.q_cols - (self.rhs.size - dq.size)

    def back_substitute(self, dc, dq=None):
        """δ_p = V⁻¹ (b_p − N_cpᵀ δ_c − N_pq δ_q) for a camera correction dc (8 + 6m,) and the
        groups' dq → (n_points, 3)."""
        di, de = dc[:8], dc[8:].reshape(-1, 6)
        t = self.bp - np.einsum("pka,k->pa", self.Wi, di)
        dp = de[self.photo]
        t -= segment_sum(self.point, self.We[:, 0] * dp[:, 0, None] + self.We[:, 1] * dp[:, 1, None]
                         + self.We[:, 2] * dp[:, 2, None] + self.We[:, 3] * dp[:, 3, None]
                         + self.We[:, 4] * dp[:, 4, None] + self.We[:, 5] * dp[:, 5, None], self.Vinv.shape[0])
        if self.Wq is not None and dq is not None:
            t -= np.einsum("pag,g->pa", self.Wq, dq[self._q_index(dq)])
        return matvec3(self.Vinv, t)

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


def _banded_product(Ye_sorted, point_sorted, indptr, WbT, m, n, bands=4):
    """Σ over shared points of N_ep V⁻¹ N_peᵀ: the BSR product Y Wᵀ by bands of photographs (rows of
    Y are contiguous in the photograph-sorted readings), run on the pool and stacked (CSR)."""
    from .chunks import pool
    if m < 100 * bands:                  # small blocks: one product, no thread hand-offs
        bands = 1
    cuts = np.linspace(0, m, bands + 1).astype(int)

    def band(a, b):
        lo, hi = indptr[a], indptr[b]
        Y = sp.bsr_matrix((Ye_sorted[lo:hi], point_sorted[lo:hi], indptr[a:b + 1] - lo), shape=(6 * (b - a), 3 * n))
        return (Y @ WbT).tocsr()

    if bands == 1:
        return band(0, m)
    parts = [pool().submit(band, a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
    return sp.vstack([f.result() for f in parts], format="csr")


def reduce_normals(F, Ji, Je, Jp, photo, point, structure, priors, lam=0.0, dense=True):
    """Form the reduced camera system from whitened residuals and Jacobians.

    Parameters
    ----------
    F : ndarray (n_obs, 2)
        Whitened residuals.
    Ji, Je, Jp : ndarray (n_obs, 2, 8), (n_obs, 2, 6), (n_obs, 2, 3)
        Whitened Jacobians, fixed columns already zeroed.
    priors : dict
        ``C0`` (8, 8) and ``g0`` (8,) for the inner cone, ``U0`` (m, 6, 6), ``ge`` (m, 6) for the
        exposures, ``V0`` (n, 3, 3), ``gp`` (n, 3) for the points: the a-priori weights (plus unit
        diagonals for fixed parameters) and their right-hand sides −W(x − x₀).
    lam : float
        Levenberg–Marquardt λ: the diagonal of the normal matrix is multiplied by (1 + λ).
    dense : bool
        Return S as a dense array (small blocks) or as a sparse CSC matrix.
    """
    m, n = structure.n_photos, structure.n_points
    # JᵀJ and −JᵀF: per-reading blocks by broadcast products and sums by sparse 0/1 matrices; the
    # inner-cone couplings by block-sparse products (Jᵀ sorted by photograph or point) with dense Jᵢ
    nobs = F.shape[0]
    Gj, Gq = structure.by_photo, structure.by_point
    Ji2, F2 = Ji.reshape(2 * nobs, 8), F.reshape(2 * nobs)
    C = Ji2.T @ Ji2 + priors["C0"]
    gi = -(Ji2.T @ F2) + priors["g0"]
    o, q = structure.order, structure.order_point
    JeT = sp.bsr_matrix((Je[o].transpose(0, 2, 1), o, structure.indptr), shape=(6 * m, 2 * nobs))
    JpT = sp.bsr_matrix((Jp[q].transpose(0, 2, 1), q, structure.indptr_point), shape=(3 * n, 2 * nobs))
    H = (JeT @ Ji2).reshape(m, 6, 8)                                          # exposure × inner
    ge = -(JeT @ F2).reshape(m, 6) + priors["ge"]
    Wi = (JpT @ Ji2).reshape(n, 3, 8).transpose(0, 2, 1)                      # inner × point
    gp = -(JpT @ F2).reshape(n, 3) + priors["gp"]
    U = group_sum(Gj, atb(Je, Je)) + priors["U0"]
    V = group_sum(Gq, atb(Jp, Jp)) + priors["V0"]
    We = atb(Je, Jp)                                                         # exposure × point, (n, 6, 3)
    diag_full = np.r_[np.diag(C), np.einsum("jii->ji", U).ravel()]
    if lam:
        f = 1.0 + lam
        C = C + np.diag(np.diag(C)) * lam
        idx = np.arange(6)
        U = U.copy()
        U[:, idx, idx] *= f
        idx = np.arange(3)
        V = V.copy()
        V[:, idx, idx] *= f
    Vinv = inv3(V)
    Zi = ab3(Wi, Vinv)                                                       # N_ip V⁻¹ (n, 8, 3)
    Ye = ab3(We, Vinv[point])                                                # N_ep V⁻¹ per reading
    Yb = sp.bsr_matrix((Ye[o], point[o], structure.indptr), shape=(6 * m, 3 * n))
    Wb = sp.bsr_matrix((We[o], point[o], structure.indptr), shape=(6 * m, 3 * n))
    S_ii = C - np.tensordot(Zi, Wi, axes=([0, 2], [0, 2]))
    S_ei = H.reshape(6 * m, 8) - Wb @ Zi.transpose(0, 2, 1).reshape(3 * n, 8)   # (6m, 8)
    r_i = gi - np.tensordot(Zi, gp, axes=([0, 2], [0, 1]))
    r_e = ge - (Yb @ gp.ravel()).reshape(m, 6)
    # pairs of photographs sharing points: Wbᵀ built by points (no BSR transpose), the product split
    # into bands of photographs run on the pool
    qo = structure.order_point
    WbT = sp.bsr_matrix((We[qo].transpose(0, 2, 1), photo[qo], structure.indptr_point), shape=(3 * n, 6 * m))
    S_ee = _banded_product(Ye[o], point[o], structure.indptr, WbT, m, n)
    S_ee = sp.bsr_matrix((U, np.arange(m), np.arange(m + 1)), shape=(6 * m, 6 * m)).tocsr() - S_ee
    S_ie_full = np.ascontiguousarray(S_ei.T)
    rhs = np.r_[r_i, r_e.ravel()]
    if dense:
        S = np.empty((8 + 6 * m, 8 + 6 * m))
        S[:8, :8] = S_ii
        S[:8, 8:] = S_ie_full
        S[8:, :8] = S_ie_full.T
        S[8:, 8:] = S_ee.toarray()
    else:
        S = sp.bmat([[sp.csr_matrix(S_ii), sp.csr_matrix(S_ie_full)],
                     [sp.csr_matrix(S_ie_full.T), S_ee]], format="csc")
    return Reduced(S, rhs, Vinv, gp, Wi, We, photo, point, diag_full)
