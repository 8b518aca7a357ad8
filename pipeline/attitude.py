"""Camera attitude from the condition equations (Jones 1969, "Theory").

For a feature i read on photographs j, k and a reference photograph n, the normal-photograph
coordinates (a', b', f') = R(θ, τ, φ)·(a, b, f) (eq. 9, f = −focal for a positive) give
q = (a'/f', b'/f'); the height of the datum station above the feature along R0 from the pair (j, n)
(eq. 12/13)

    H = −(B_y,jn + B_z,0,j q_y,j − B_z,0,n q_y,n) / (q_y,j − q_y,n),

the rays ρ_ij = −(H + B_z,0,j)(q_x,j, q_y,j, 1) (eq. 8), and the two condition residuals (eqs. 14–16)

    ε_w = B_x,jk − (ρ_x,ij − ρ_x,ik),    ε_s = B_y,jk − (ρ_y,ij − ρ_y,ik),

weighted by Jones' empirical w² (eq. 18). Gauss–Newton on the attitude of each sequence (swing and
tilt; roll too where side-lapping sequences make it observable), linearised with the chain rule
through H (eq. 15, appendix) — every partial here is analytic and checked against finite
differences in the tests. Optionally (Jones' step 6) a time correction per photograph is solved
jointly, a common shift and scale held (a common shift and the scale of the bases are not
observable from the photographs; SPEC "Error budget").

Combinations: every feature, every pair j < k of its photographs and every reference n ≠ j whose
base to j along the track is at least ``min_ref_base_km`` (Jones: "the process was then repeated
with a new reference until all possible combinations were used"). The same reading enters many
combinations, so the covariance of the solution is the sandwich G Σ Gᵀ propagated from the
readings' σ (and the times' σ), not the naive inverse of the normal matrix.

Frames: station positions and velocities are in the moon-stabilized frame about the datum station
(so B_0j is the station position itself). Units: km, mm, rad, s.
"""
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .camera import rotation_derivatives

ANGLES = ("swing", "tilt", "roll")


@dataclass
class Geometry:
    """Stations of the photographs in the moon-stabilized frame about the datum station."""

    position_km: np.ndarray      # (n_photos, 3), B_0j
    velocity_km_s: np.ndarray    # (n_photos, 3)
    sequence: np.ndarray         # (n_photos,) int index of each photograph's sequence
    focal_mm: float
    time_s: np.ndarray = None    # (n_photos,), for the time-correction constraints


@dataclass
class Observations:
    """Distortion-corrected readings about the principal point (mm) with their σ (mm)."""

    feature: np.ndarray   # (n_obs,) int, sorted so that a feature's readings are contiguous
    photo: np.ndarray     # (n_obs,) int
    a_mm: np.ndarray
    b_mm: np.ndarray
    sigma_mm: np.ndarray


@dataclass
class Combinations:
    """Index arrays (into the observations) of every (j, k, n) combination."""

    j: np.ndarray
    k: np.ndarray
    n: np.ndarray

    def __len__(self):
        return self.j.size


def _feature_runs(feature):
    starts = np.flatnonzero(np.r_[True, feature[1:] != feature[:-1]])
    counts = np.diff(np.r_[starts, feature.size])
    return starts, counts


def build_combinations(obs, geom, min_ref_base_km=1.0):
    """All (j, k, n) combinations of every feature, vectorised by feature multiplicity.

    The loop runs over the distinct numbers of photographs per feature (a few dozen at most),
    never over features.
    """
    starts, counts = _feature_runs(obs.feature)
    js, ks, ns = [], [], []
    for m in np.unique(counts):
        if m < 2:
            continue
        jj, kk = np.triu_indices(m, 1)
        t_j = np.repeat(jj, m)
        t_k = np.repeat(kk, m)
        t_n = np.tile(np.arange(m), jj.size)
        keep = t_n != t_j
        t_j, t_k, t_n = t_j[keep], t_k[keep], t_n[keep]
        base = starts[counts == m][:, None]
        js.append((base + t_j).ravel())
        ks.append((base + t_k).ravel())
        ns.append((base + t_n).ravel())
    if not js:
        return Combinations(*(np.zeros(0, int),) * 3)
    j, k, n = np.concatenate(js), np.concatenate(ks), np.concatenate(ns)
    y = geom.position_km[:, 1]
    good = np.abs(y[obs.photo[n]] - y[obs.photo[j]]) >= min_ref_base_km
    return Combinations(j[good], k[good], n[good])


def normal_coordinates(obs, angles, geom, derivatives=True):
    """q = (a'/f', b'/f') of every reading and its partials (Jones 1969 eq. 9 and appendix).

    Parameters
    ----------
    angles : ndarray, shape (n_sequences, 3)
        Swing, tilt, roll of each sequence (rad).

    Returns
    -------
    q : ndarray (n_obs, 2)
    dq_dangle : ndarray (n_obs, 2, 3) — ∂q/∂(θ, τ, φ) of the reading's own sequence
    dq_dab : ndarray (n_obs, 2, 2) — ∂q/∂(a, b)
    """
    s = geom.sequence[obs.photo]
    R, dR = rotation_derivatives(angles[s, 0], angles[s, 1], angles[s, 2])
    v = np.stack([obs.a_mm, obs.b_mm, np.full(obs.a_mm.shape, -geom.focal_mm)], -1)
    p = np.einsum("nij,nj->ni", R, v)
    q = p[:, :2] / p[:, 2:3]
    if not derivatives:
        return q, None, None

    def dq(dp):  # dp (n, 3, m) -> (n, 2, m)
        return (dp[:, :2] - q[:, :, None] * dp[:, 2:3]) / p[:, 2, None, None]

    dp_dangle = np.einsum("nijk,nj->nik", dR, v)
    dp_dab = R[:, :, :2]
    return q, dq(dp_dangle), dq(dp_dab)


@dataclass
class ConditionTerms:
    """Residuals of the condition equations and their local partials.

    ``e`` has shape (2, n_comb): rows ε_w, ε_s (km). ``dq[slot]`` (2, 2, n_comb) are ∂e/∂(q_x, q_y)
    of the reading in that slot (j, k, n); ``dpos[slot]`` (2, 3, n_comb) are ∂e/∂(X, Y, Z) of its
    station. ``H`` (n_comb,) is eq. 12's height (km).
    """

    e: np.ndarray
    H: np.ndarray
    dq: dict
    dpos: dict


def condition_terms(q, comb, obs, pos):
    """Jones' condition residuals (eqs. 12, 14, 16) with analytic partials (eq. 15, appendix)."""
    pj, pk, pn = obs.photo[comb.j], obs.photo[comb.k], obs.photo[comb.n]
    qxj, qyj = q[comb.j, 0], q[comb.j, 1]
    qxk, qyk = q[comb.k, 0], q[comb.k, 1]
    qyn = q[comb.n, 1]
    Xj, Yj, Zj = pos[pj].T
    Xk, Yk, Zk = pos[pk].T
    Yn, Zn = pos[pn, 1], pos[pn, 2]
    D = qyj - qyn
    H = -((Yn - Yj) + Zj * qyj - Zn * qyn) / D
    hj, hk, hn = H + Zj, H + Zk, H + Zn
    e_w = (Xk - Xj) + hj * qxj - hk * qxk
    e_s = (Yk - Yj) + hj * qyj - hk * qyk
    # ∂H/∂(local) from eq. 12
    dH_qyj, dH_qyn = -hj / D, hn / D
    dH_Yj, dH_Yn = 1.0 / D, -1.0 / D
    dH_Zj, dH_Zn = -qyj / D, qyn / D
    deH = np.stack([qxj - qxk, qyj - qyk])         # ∂(e_w, e_s)/∂H
    z = np.zeros_like(H)
    o = np.ones_like(H)
    dq = {
        "j": np.stack([np.stack([hj, z]), np.stack([z, hj])]) + np.stack([np.stack([z, deH[0] * dH_qyj]),
                                                                           np.stack([z, deH[1] * dH_qyj])]),
        "k": np.stack([np.stack([-hk, z]), np.stack([z, -hk])]),
        "n": np.stack([np.stack([z, deH[0] * dH_qyn]), np.stack([z, deH[1] * dH_qyn])]),
    }
    dpos = {
        "j": np.stack([np.stack([-o, deH[0] * dH_Yj, qxj + deH[0] * dH_Zj]),
                       np.stack([z, -o + deH[1] * dH_Yj, qyj + deH[1] * dH_Zj])]),
        "k": np.stack([np.stack([o, z, -qxk]), np.stack([z, o, -qyk])]),
        "n": np.stack([np.stack([z, deH[0] * dH_Yn, deH[0] * dH_Zn]),
                       np.stack([z, deH[1] * dH_Yn, deH[1] * dH_Zn])]),
    }
    return ConditionTerms(np.stack([e_w, e_s]), H, dq, dpos)


def jones_weights(obs, comb, geom, H):
    """Jones' empirical weight w² (eq. 18) of each combination, for both its ε_w and ε_s."""
    f2 = geom.focal_mm ** 2
    rj = f2 / (f2 + obs.a_mm[comb.j] ** 2 + obs.b_mm[comb.j] ** 2)
    rk = f2 / (f2 + obs.a_mm[comb.k] ** 2 + obs.b_mm[comb.k] ** 2)
    base = np.linalg.norm(geom.position_km[obs.photo[comb.k]] - geom.position_km[obs.photo[comb.j]], axis=1)
    return (rj + rk) * base / np.abs(H)


def _slot_index(comb):
    return {"j": comb.j, "k": comb.k, "n": comb.n}


def attitude_jacobian(terms, dq_dangle, comb, obs, geom, n_seq):
    """∂(ε_w, ε_s)/∂(θ, τ, φ of every sequence), shape (2, n_comb, 3·n_seq)."""
    J = np.zeros((2, len(comb), 3 * n_seq))
    for slot, idx in _slot_index(comb).items():
        d = np.einsum("abn,nbk->ank", terms.dq[slot], dq_dangle[idx])     # (2, n_comb, 3)
        seq = geom.sequence[obs.photo[idx]]
        for s in range(n_seq):
            m = seq == s
            J[:, m, 3 * s:3 * s + 3] += d[:, m]
    return J


def time_jacobian(terms, comb, obs, geom):
    """∂(ε_w, ε_s)/∂t of every photograph, sparse (2·n_comb, n_photos): station moves with V·dt."""
    rows, cols, vals = [], [], []
    nc = len(comb)
    for slot, idx in _slot_index(comb).items():
        ph = obs.photo[idx]
        d = np.einsum("acn,nc->an", terms.dpos[slot], geom.velocity_km_s[ph])  # (2, n_comb)
        for r in range(2):
            rows.append(r * nc + np.arange(nc))
            cols.append(ph)
            vals.append(d[r])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(2 * nc, geom.position_km.shape[0]))


def reading_jacobian(terms, dq_dab, comb, obs):
    """∂(ε_w, ε_s)/∂(a, b) of every reading, sparse (2·n_comb, 2·n_obs)."""
    rows, cols, vals = [], [], []
    nc = len(comb)
    for slot, idx in _slot_index(comb).items():
        d = np.einsum("abn,nbc->anc", terms.dq[slot], dq_dab[idx])   # (2, n_comb, 2)
        for r in range(2):
            for c in range(2):
                rows.append(r * nc + np.arange(nc))
                cols.append(2 * idx + c)
                vals.append(d[r, :, c])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(2 * nc, 2 * obs.a_mm.size))


def time_constraint_basis(geom):
    """Columns spanning the time corrections that the photographs can observe.

    Held (not observable from the photographs, SPEC "Error budget"): a common shift of every station
    along the track and the common scale of the bases — time corrections proportional to 1 and to
    the along-track coordinate Y of the station. With side-lapping sequences only these two are held
    for the whole block: the shift and scale of one sequence relative to the other are observed
    through their common features.

    Returns ``Z`` (n_photos, n_photos − 2) with orthonormal columns and ``P``, the projector onto the
    held part.
    """
    n = geom.position_km.shape[0]
    y = geom.position_km[:, 1]
    A = np.stack([np.ones(n), y - y.mean()], 1)
    Q, _ = np.linalg.qr(A)
    P = Q @ Q.T
    U, S, _ = np.linalg.svd(np.eye(n) - P)
    Z = U[:, S > 0.5]
    return Z, P


@dataclass
class AttitudeResult:
    angles_rad: np.ndarray             # (n_seq, 3) swing, tilt, roll
    solved: np.ndarray                 # (n_seq, 3) bool: which angles were estimated
    covariance: np.ndarray             # (3·n_seq, 3·n_seq), zero rows for unsolved angles
    dt_s: np.ndarray                   # (n_photos,) time corrections (zeros if not solved)
    history: list                      # one dict per iteration
    n_equations: int
    weighted_rms_km: float
    converged: bool
    combinations: Combinations = field(repr=False, default=None)

    def sigma_rad(self):
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None)).reshape(-1, 3)


def solve_attitude(obs, geom, n_seq, solve_roll=False, initial=None, max_iter=20, tol_rad=1e-10,
                   time_correction=False, sigma_time_s=0.0, min_ref_base_km=1.0):
    """Gauss–Newton on the attitude (and optionally the times) from the condition equations.

    Parameters
    ----------
    obs, geom : Observations, Geometry
    n_seq : int
        Number of sequences solved together (each has its own three angles).
    solve_roll : bool
        Estimate roll (observable only with side-lapping sequences); otherwise it is held at
        ``initial`` (zero by default).
    initial : ndarray (n_seq, 3), optional
        Starting attitude; zero ("normal") by default, as in Jones' Fig. 8.
    time_correction : bool
        Jones' step 6: solve a time correction per photograph (common shift and scale held).
    sigma_time_s : float
        Standard deviation of the exposure times (0.1/√12 s after Jones' +0.05 s for truncated times),
        propagated into the covariance.

    Returns
    -------
    AttitudeResult

    References
    ----------
    Jones 1969 eqs. 8, 9, 12–16, 18 and appendix; Fig. 8 (convergence from a normal attitude).
    """
    angles = np.zeros((n_seq, 3)) if initial is None else np.array(initial, float)
    solved = np.zeros((n_seq, 3), bool)
    solved[:, :2] = True
    solved[:, 2] = solve_roll
    free = np.flatnonzero(solved.ravel())
    comb = build_combinations(obs, geom, min_ref_base_km)
    if len(comb) == 0:
        raise ValueError("no condition equations: no feature is on two photographs of the sequence(s)")
    pos0 = geom.position_km.copy()
    dt = np.zeros(pos0.shape[0])
    Z, P_held = time_constraint_basis(geom) if time_correction else (None, None)
    history = []
    converged = False
    g = geom
    for it in range(1, max_iter + 1):
        g = Geometry(pos0 + geom.velocity_km_s * dt[:, None], geom.velocity_km_s, geom.sequence,
                     geom.focal_mm, geom.time_s)
        q, dq_da, _ = normal_coordinates(obs, angles, g)
        terms = condition_terms(q, comb, obs, g.position_km)
        w2 = jones_weights(obs, comb, g, terms.H)
        Ja = attitude_jacobian(terms, dq_da, comb, obs, g, n_seq).reshape(2 * len(comb), -1)[:, free]
        J = Ja
        if time_correction:
            J = np.hstack([Ja, time_jacobian(terms, comb, obs, g) @ Z])
        e = terms.e.ravel()
        W = np.tile(w2, 2)
        N = J.T @ (J * W[:, None])
        step = -np.linalg.solve(N, J.T @ (W * e))
        da = np.zeros(3 * n_seq)
        da[free] = step[:free.size]
        angles = angles + da.reshape(n_seq, 3)
        if time_correction:
            dt = dt + Z @ step[free.size:]
        rms = float(np.sqrt(np.sum(W * e * e) / np.sum(W)))
        history.append({"iteration": it, "weighted_rms_m": rms * 1e3,
                        "corrections_rad": da.reshape(n_seq, 3).tolist(),
                        "max_time_correction_s": float(np.abs(Z @ step[free.size:]).max()) if time_correction else 0.0})
        if np.max(np.abs(da)) < tol_rad:
            converged = True
            break

    # final residuals and the sandwich covariance at the solution
    g = Geometry(pos0 + geom.velocity_km_s * dt[:, None], geom.velocity_km_s, geom.sequence,
                 geom.focal_mm, geom.time_s)
    q, dq_da, dq_dab = normal_coordinates(obs, angles, g)
    terms = condition_terms(q, comb, obs, g.position_km)
    w2 = jones_weights(obs, comb, g, terms.H)
    W = np.tile(w2, 2)
    Ja = attitude_jacobian(terms, dq_da, comb, obs, g, n_seq).reshape(2 * len(comb), -1)[:, free]
    Jt = time_jacobian(terms, comb, obs, g)
    J = np.hstack([Ja, Jt @ Z]) if time_correction else Ja
    N = J.T @ (J * W[:, None])
    Ninv = np.linalg.inv(N)
    JW = sp.csr_matrix(J * W[:, None]).T          # (p, rows)
    Eo = reading_jacobian(terms, dq_dab, comb, obs)
    Go = -(Ninv @ (JW @ Eo).toarray())           # ∂x̂/∂(a, b)
    s2 = np.repeat(obs.sigma_mm ** 2, 2)
    cov = (Go * s2) @ Go.T
    if sigma_time_s > 0:
        Gt = -(Ninv @ (JW @ Jt).toarray())       # ∂x̂/∂t
        St = sigma_time_s ** 2 * (P_held if time_correction else np.eye(Gt.shape[1]))
        cov = cov + Gt @ St @ Gt.T
    full = np.zeros((3 * n_seq, 3 * n_seq))
    full[np.ix_(free, free)] = cov[:free.size, :free.size]
    e = terms.e.ravel()
    rms = float(np.sqrt(np.sum(W * e * e) / np.sum(W)))
    return AttitudeResult(angles, solved, full, dt, history, int(2 * len(comb)), rms, converged, comb)
