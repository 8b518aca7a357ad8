"""Baarda's data snooping: redundancy numbers and the w-test of every reading of a bundle.

For whitened observations l (each divided by its σ) with the Jacobian A and the normal matrix
N = AᵀA + P (P the a-priori weights), the residuals v = (I − A N⁻¹Aᵀ) e have the cofactor
Q_vv = I − H with H = A N⁻¹ Aᵀ. The diagonal block of Q_vv belonging to one reading tells how much
of an error in that reading the residual shows: its trace is the reading's *redundancy number*
r_i (Σ r_i over the readings and the a-priori observations is the redundancy), and a blunder ∇ in
it shows as Q_vv,i ∇ in its residual.

With the points eliminated (:mod:`.normal`), the block of H of a reading of point p on photograph
j, with camera-side rows a_c (the inner cone, exposure j and, for a distance, its bias) and
point-side rows a_p, is

    H_i = a_p V_p⁻¹ a_pᵀ + B_i S⁻¹ B_iᵀ,      B_i = a_c − a_p V_p⁻¹ N_pc,

N_pc the point's coupling to the camera-side parameters (the inner cone, the exposures it is read
on and the altimeter's biases) and S the reduced camera system: the same Q_pp, Q_pc, Q_cc the
solution's covariances use (Kenefick 1971 §2.2), evaluated only on the reading's own rows.

The test of a reading is the quadratic form of its residual in its own cofactor,

    T_i = v_iᵀ Q_vv,i⁺ v_i  ~  χ²(k_i)   (k_i the rank of Q_vv,i: 2 for an image reading, 1 for a distance),

with σ₀ = 1 a priori (each reading's σ taken as given: Baarda's w-test; for k_i = 1, T = w²). A
reading left out of the adjustment is tested the same way on its misclosure, whose cofactor is
I + H_i. Each test is stated as the equivalent normal deviate w (the two-sided N(0, 1) quantile
of its p-value), so that one critical value (3.29 for α₀ = 0.001) serves every dimension.
A reading with Q_vv,i ≈ 0 (r_i < 10⁻⁶: nothing else checks it) cannot be tested and is said so.

The iteration (:func:`snoop_round`) rejects, in each round, the readings over the critical value
and over half the round's largest that are the worst of both their point and their photograph
(a blunder spreads into the other readings of its point and, on a photograph of few readings,
into all of them); a reading of the same point whose w is within 5 % of a rejected one's (on
two photographs, or three along one base, either may be the wrong one), or of the same thinly
read photograph within 1 %, is rejected with it as inseparable; and a rejected reading whose w has fallen below the critical value is taken back,
once.

References
----------
Baarda, W. (1968). A testing procedure for use in geodetic networks. Netherlands Geodetic
Commission, Publications on Geodesy 2(5). Förstner, W. (1987), Reliability analysis of parameter
estimation in linear models with applications to mensuration problems in computer vision,
CVGIP 40, 273–310 (redundancy numbers). Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2.
"""
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy import special, stats

#: the reduced system is inverted densely for the tests up to this order (beyond: not available)
SNOOP_MAX = 8000
#: the tests' chunk of rows of B (about 100 MB of B S⁻¹ at the largest order)
_CHUNK_VALUES = 12_000_000


@dataclass
class Tests:
    """The w-test of every reading.

    Attributes
    ----------
    H : ndarray (n, 2, 2)
        The reading's block of A N⁻¹ Aᵀ (whitened).
    redundancy : ndarray (n,)
        r_i = tr(I − H_i) of a reading in the adjustment (NaN for one left out).
    T : ndarray (n,)
        The test statistic, χ²(dof) under H₀.
    dof : ndarray of int (n,)
        1 or 2; 0 where the reading cannot be tested (r_i ≈ 0).
    w : ndarray (n,)
        The equivalent normal deviate, ``|N(0, 1)|`` with the same p-value.
    p : ndarray (n,)
        The p-value of T.
    """

    H: np.ndarray
    redundancy: np.ndarray
    T: np.ndarray
    dof: np.ndarray
    w: np.ndarray
    p: np.ndarray

    def expanded(self, index, n):
        """The tests placed at ``index`` among ``n`` readings, the others NaN (dof 0): e.g. in the
        order of the readings as given, before the ones that cannot enter were dropped."""
        def put(a, fill):
            out = np.full((n,) + a.shape[1:], fill, dtype=a.dtype if fill == 0 else float)
            out[index] = a
            return out
        return Tests(put(self.H, np.nan), put(self.redundancy, np.nan), put(self.T, np.nan),
                     put(self.dof, 0), put(self.w, np.nan), put(self.p, np.nan))


def critical_w(alpha):
    """The critical value of w for a two-sided test at significance ``alpha`` (3.29 at 0.001)."""
    return float(stats.norm.isf(alpha / 2.0))


def _point_couplings(red, ntot):
    """G = V⁻¹ N_pc of every point as a sparse (3 n_points × ntot) matrix: the inner-cone columns,
    the columns of each exposure the point is read on, the altimeter biases' columns."""
    n = red.Vinv.shape[0]
    Gi = np.einsum("pab,pkb->pak", red.Vinv, red.Wi)                       # (n, 3, 8)
    Ge = np.einsum("nab,nkb->nak", red.Vinv[red.point], red.We)           # (N, 3, 6)
    a3 = np.arange(3)
    rows = [np.repeat(3 * np.arange(n)[:, None] + a3, 8, 1).ravel(),
            np.repeat(3 * red.point[:, None] + a3, 6, 1).ravel()]
    cols = [np.tile(np.arange(8), 3 * n),
            (8 + 6 * red.photo[:, None, None] + np.arange(6)[None, None, :]).repeat(3, 1).ravel()]
    vals = [Gi.ravel(), Ge.ravel()]
    if red.Wq is not None:
        k = red.Wq.shape[2]
        Gq = np.einsum("pab,pbg->pag", red.Vinv, red.Wq)                   # (n, 3, k)
        rows.append(np.repeat(3 * np.arange(n)[:, None] + a3, k, 1).ravel())
        cols.append(np.tile(red.q_cols, 3 * n))
        vals.append(Gq.ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * n, ntot))


def hat_blocks(red, S_inv, Ai, Ae, Ap, photo, point, Aq=None, q_col=None):
    """H_i = a_i N⁻¹ a_iᵀ of every reading (n, 2, 2), through the reduced system (module docstring).

    Parameters
    ----------
    red : :class:`~.normal.Reduced`
        The reduced system of the readings in the adjustment (undamped).
    S_inv : ndarray (ntot, ntot)
        Its inverse.
    Ai, Ae, Ap : ndarray (n, 2, 8), (n, 2, 6), (n, 2, 3)
        Whitened Jacobians of the readings to test (fixed columns zeroed), weighted or not: a
        reading left out is tested with its full weight.
    photo, point : ndarray of int (n,)
    Aq, q_col : ndarray (n, 2), ndarray of int (n,), optional
        A column of the camera side beyond the exposures (an altimeter bias; ``q_col`` −1: none).
    """
    n_obs, ntot = photo.size, S_inv.shape[0]
    own = np.einsum("nra,nab,nsb->nrs", Ap, red.Vinv[point], Ap)
    G = _point_couplings(red, ntot)
    r2 = np.arange(2 * n_obs)
    Pp = sp.csr_matrix((Ap.ravel(), (np.repeat(r2, 3), (3 * point[:, None, None] + np.arange(3)).repeat(2, 1).ravel())),
                       shape=(2 * n_obs, G.shape[0]))
    rows = [np.repeat(r2, 8), np.repeat(r2, 6)]
    cols = [np.tile(np.arange(8), 2 * n_obs), (8 + 6 * photo[:, None, None] + np.arange(6)).repeat(2, 1).ravel()]
    vals = [Ai.ravel(), Ae.ravel()]
    if Aq is not None:
        has = np.flatnonzero(q_col >= 0)
        rows.append(np.r_[2 * has, 2 * has + 1])
        cols.append(np.r_[q_col[has], q_col[has]])
        vals.append(np.r_[Aq[has, 0], Aq[has, 1]])
    Ac = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * n_obs, ntot))
    B = (Ac - Pp @ G).tocsr()
    H = own.copy()
    step = max(2, 2 * (_CHUNK_VALUES // max(2 * ntot, 1)))
    for r0 in range(0, 2 * n_obs, step):
        Bc = B[r0:r0 + step]
        Y = np.asarray(Bc @ S_inv)                        # sparse × dense: nnz(B) · ntot
        Bx, By, Yx, Yy = Bc[0::2], Bc[1::2], Y[0::2], Y[1::2]
        i = slice(r0 // 2, r0 // 2 + Yx.shape[0])
        hxx = np.asarray(Bx.multiply(Yx).sum(1)).ravel()
        hxy = np.asarray(By.multiply(Yx).sum(1)).ravel()
        hyy = np.asarray(By.multiply(Yy).sum(1)).ravel()
        H[i, 0, 0] += hxx
        H[i, 0, 1] += hxy
        H[i, 1, 0] += hxy
        H[i, 1, 1] += hyy
    return H


def quadratic_form(C, v, tiny, relative=False):
    """T = vᵀC⁺v of residuals ``v`` (n, k) in their cofactors ``C`` (n, k, k), and its degrees of
    freedom, the rank of C: eigenvalues above ``tiny`` (or above ``tiny`` times the largest, with
    ``relative``) count; a residual along the others is not a test."""
    lam, E = np.linalg.eigh(C)
    floor = tiny * np.maximum(np.abs(lam).max(axis=1, keepdims=True), 1e-300) if relative else tiny
    ok = lam > floor
    proj = np.einsum("nab,na->nb", E, v)
    return np.sum(np.where(ok, proj ** 2 / np.where(ok, lam, 1.0), 0.0), axis=1), ok.sum(1)


def w_tests(H, v, used, dims):
    """The tests of the readings (:class:`Tests`) from their hat blocks ``H`` (n, 2, 2), whitened
    residuals ``v`` (n, 2), whether each is in the adjustment (``used``), and how many of its two
    rows are observations (``dims``: 2 for an image reading, 1 for a distance)."""
    n = v.shape[0]
    sign = np.where(used, -1.0, 1.0)
    C = sign[:, None, None] * H + np.eye(2)              # I − H (in) or I + H (left out)
    if np.any(dims == 1):                                # a distance's second row is not an observation
        one = dims == 1
        C[one, 0, 1] = C[one, 1, 0] = C[one, 1, 1] = 0.0
    T, dof = quadratic_form(C, v, 1e-6)
    # p and w in closed form, exact far into the tail (a gross blunder's T may be 10⁶): for one
    # degree of freedom w = √T; for two, ln p = −T/2 and w = −Φ⁻¹(p/2) from ln(p/2)
    w = np.zeros(n)
    p = np.ones(n)
    one, two = dof == 1, dof == 2
    w[one] = np.sqrt(T[one])
    p[one] = special.erfc(w[one] / np.sqrt(2.0))
    w[two] = -special.ndtri_exp(-T[two] / 2.0 - np.log(2.0))
    p[two] = np.exp(-T[two] / 2.0)
    red_num = np.where(used, np.einsum("nii->n", C), np.nan)
    return Tests(H, red_num, T, dof, w, p)


def snoop_round(tests, used, candidate, group, photo, w_crit, readmitted, photo_readings=None, tie_point=0.95,
                tie_photo=0.99, few=12):
    """One round of the iteration: which readings to reject and which to take back.

    Parameters
    ----------
    tests : :class:`Tests`
    used : ndarray of bool (n,)
        In the adjustment now.
    candidate : ndarray of bool (n,)
        May change at all (False for readings left out for another reason, e.g. an orphaned point,
        or kept because their blunder cannot be located).
    group, photo : ndarray of int (n,)
        The point and the photograph of each reading. A reading is rejected only where it is the
        worst over the critical value of both its point and its photograph this round (a blunder
        spreads into the other readings of its point and, on a photograph of few readings, into
        all of them); the others wait for the next round's tests.
    w_crit : float
    readmitted : ndarray of bool (n,)
        Taken back once already (not taken back again).
    photo_readings : ndarray of int (n_photos,), optional
        Readings in use on each photograph (for ``few``).
    tie_point, tie_photo, few : float, float, int
        A reading of the same point whose w is within ``tie_point`` of a rejected one's (either
        way), or of the same photograph read on fewer than ``few`` readings within ``tie_photo``,
        cannot be told from it (a point on two or three photographs, a photograph read on a
        handful of points: their tests are nearly equal whichever is wrong): both are rejected,
        as inseparable — and where that would leave the block singular, the caller keeps them and
        says so.

    Returns
    -------
    reject, inseparable, take_back : ndarray of bool (n,)
        ``inseparable`` ⊂ ``reject``: rejected with another reading they test alike.
    """
    w = tests.w
    over = used & candidate & (tests.dof > 0) & (w > w_crit)
    reject = np.zeros(w.size, bool)
    inseparable = np.zeros(w.size, bool)
    if over.any():
        floor = max(w_crit, 0.5 * float(w[over].max()))
        idx = np.flatnonzero(over)
        idx = idx[np.argsort(-w[idx], kind="stable")]
        hit_point, hit_photo = set(), set()
        for i in idx:                    # the worst first; a point or photograph once met waits
            g, p = int(group[i]), int(photo[i])
            if w[i] >= floor and g not in hit_point and p not in hit_photo:
                reject[i] = True
            hit_point.add(g)
            hit_photo.add(p)
        thin = np.zeros(w.size, bool) if photo_readings is None else photo_readings[photo] < few
        for i in np.flatnonzero(reject):
            near_pt = (group == group[i]) & (w >= tie_point * w[i]) & (w <= w[i] / tie_point)
            near_ph = (photo == photo[i]) & thin[i] & (w >= tie_photo * w[i]) & (w <= w[i] / tie_photo)
            alike = over & (near_pt | near_ph) & ~reject
            if alike.any():
                reject |= alike
                inseparable[i] = True
                inseparable |= alike
    take_back = ~used & candidate & ~readmitted & (tests.dof > 0) & (w <= w_crit)
    return reject, inseparable, take_back


def _w_of(T, dof):
    """The two-sided normal deviate with the p-value of χ²(dof) at T, exact far into the tail (the
    log of the survival function; where it underflows, its asymptote −T/2 + (k/2 − 1) ln(T/2) −
    ln Γ(k/2))."""
    T, dof = np.asarray(T, float), np.asarray(dof, float)
    lp = np.full(T.shape, 0.0)
    ok = dof > 0
    lp[ok] = stats.chi2.logsf(T[ok], dof[ok])
    far = ok & ~np.isfinite(lp)
    lp[far] = -T[far] / 2 + (dof[far] / 2 - 1) * np.log(T[far] / 2) - special.gammaln(dof[far] / 2)
    w = np.where(ok, -special.ndtri_exp(np.minimum(lp, 0.0) - np.log(2.0)), 0.0)
    return np.maximum(w, 0.0)


def prior_tests(values, estimates, weights, Q):
    """The w-test of a-priori observations of points (control points): the residual e = x₀ − x̂ of
    each has the cofactor Σ₀ − Q_x̂ (Σ₀ = W⁺ the prior's covariance, Q_x̂ the point's posterior
    cofactor), and T = eᵀ(Σ₀ − Q_x̂)⁺e is χ²(rank) for a sound one. Returns (T, dof, w), one per
    point given (``values``, ``estimates`` (k, 3), ``weights``, ``Q`` (k, 3, 3))."""
    lam, E = np.linalg.eigh(weights)
    big = lam > 1e-12 * np.maximum(lam.max(axis=1, keepdims=True), 1e-300)
    S0 = np.einsum("nak,nk,nbk->nab", E, np.where(big, 1.0 / np.where(big, lam, 1.0), 0.0), E)
    T, dof = quadratic_form(S0 - Q, values - estimates, 1e-9, relative=True)
    return T, dof, _w_of(T, dof)
