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

from pipeline.geometry.camera import image_vector, rotation_derivatives

#: shortest base along the track between a combination's photographs j and its reference n (km).
#: Eq. 12's H divides by the reference pair's y-parallax, so its relative error is that of the base:
#: with times truncated to 0.1 s (±95 m on a base, SPEC "Error budget") a 1 km base gives H to 10 %,
#: and on IP-9.2 such A–B references (12 km across the track, little along it) stop the iterations
#: converging. Within a sequence every base is the forward base (5–7 km at 86 % overlap), so this
#: only drops short references between side-lapping sequences.
MIN_REF_BASE_KM = 3.0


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


def build_combinations(obs, geom, min_ref_base_km=MIN_REF_BASE_KM):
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
    v = image_vector(obs.a_mm, obs.b_mm, geom.focal_mm)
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
    n = len(comb)
    ds, seqs = [], []
    for slot, idx in _slot_index(comb).items():
        T = terms.dq[slot]                                   # (2 e, 2 q, n)
        dqs = dq_dangle[idx]                                 # (n, 2 q, 3 angles)
        ds.append(T[:, 0, :, None] * dqs[None, :, 0, :] + T[:, 1, :, None] * dqs[None, :, 1, :])
        seqs.append(geom.sequence[obs.photo[idx]])
    # each slot adds to its photograph's sequence: per sequence, the slots' derivatives masked to
    # it, summed in slot order (the order a scattered += would add them: the same floating-point
    # sum). A combination's three slots share one sequence in a quarter of IP-9.2's 0.57 M
    # equations; fancy-indexed scatter of the rest took 1.1 s of its 3.3 s reduction.
    J = np.empty((2, n, n_seq, 3))
    for s_ in range(n_seq):
        acc = None
        for d, seq in zip(ds, seqs):
            term = d * (seq == s_)[None, :, None]
            acc = term if acc is None else acc + term
        J[:, :, s_, :] = acc
    return J.reshape(2, n, 3 * n_seq)


def _time_slots(terms, comb, obs, geom):
    """Per slot: the photograph index and ∂(ε_w, ε_s)/∂t of its station (station moves with V·dt)."""
    out = []
    for slot, idx in _slot_index(comb).items():
        ph = obs.photo[idx]
        out.append((ph, np.einsum("acn,nc->an", terms.dpos[slot], geom.velocity_km_s[ph])))  # (2, n)
    return out


def _reading_slots(terms, dq_dab, comb):
    """Per slot: the reading index and ∂(ε_w, ε_s)/∂(a, b) of that reading, shape (2, n, 2)."""
    return [(idx, np.einsum("abn,nbc->anc", terms.dq[slot], dq_dab[idx])) for slot, idx in _slot_index(comb).items()]


def _scatter_T(slots, y, size):
    """Jᵀy for a Jacobian given by slots (index, derivative).

    A derivative of shape (2, n) fills column ``index``; one of shape (2, n, C) fills columns
    ``index·C + c``. ``y`` has shape (2, n, m); the result (size, m). Accumulated with bincount.
    """
    out = np.zeros((size, y.shape[2]))
    for idx, d in slots:
        dd = d if d.ndim == 3 else d[..., None]
        C = dd.shape[2]
        for c in range(C):
            for k in range(y.shape[2]):
                out[:, k] += np.bincount(idx * C + c, (dd[:, :, c] * y[:, :, k]).sum(0), minlength=size)
    return out


def _cross_T(slots_a, slots_b, W, size_a, size_b):
    """Jₐᵀ W J_b for two slot-given Jacobians, dense (size_a, size_b), by bincount over index pairs."""
    out = np.zeros(size_a * size_b)
    for ia, da in slots_a:
        da = da if da.ndim == 3 else da[..., None]
        for ib, db in slots_b:
            db = db if db.ndim == 3 else db[..., None]
            for ca in range(da.shape[2]):
                for cb in range(db.shape[2]):
                    w = (da[:, :, ca] * db[:, :, cb] * W).sum(0)
                    key = (ia * da.shape[2] + ca) * size_b + ib * db.shape[2] + cb
                    out += np.bincount(key, w, minlength=size_a * size_b)
    return out.reshape(size_a, size_b)


def time_jacobian(terms, comb, obs, geom):
    """∂(ε_w, ε_s)/∂t of every photograph, sparse (2·n_comb, n_photos) (for tests and inspection)."""
    nc = len(comb)
    rows, cols, vals = [], [], []
    for ph, d in _time_slots(terms, comb, obs, geom):
        for r in range(2):
            rows.append(r * nc + np.arange(nc))
            cols.append(ph)
            vals.append(d[r])
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(2 * nc, geom.position_km.shape[0]))


def reading_jacobian(terms, dq_dab, comb, obs):
    """∂(ε_w, ε_s)/∂(a, b) of every reading, sparse (2·n_comb, 2·n_obs) (for tests and inspection)."""
    nc = len(comb)
    rows, cols, vals = [], [], []
    for idx, d in _reading_slots(terms, dq_dab, comb):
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
    # ∂(angles, dt)/∂(readings a, b interleaved) and ∂(angles, dt)/∂(true time errors): rows the
    # 3·n_seq angles then the n_photos time corrections (zero rows for what is not solved)
    sensitivity_readings: np.ndarray = field(repr=False, default=None)
    sensitivity_times: np.ndarray = field(repr=False, default=None)

    def sigma_rad(self):
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None)).reshape(-1, 3)


@dataclass
class _AttitudeProblem:
    """What stays fixed over the iterations of :func:`solve_attitude`: the readings, the
    geometry, the combinations, the free angles and the time-correction basis."""

    obs: Observations
    geom: Geometry
    comb: Combinations
    n_seq: int
    free: np.ndarray              # indices of the solved angles in the (n_seq · 3) vector
    time_correction: bool
    sigma_time_s: float
    chunk: int
    Z: np.ndarray = None          # time corrections = Z @ the solved ones (common shift and scale held)
    P_held: np.ndarray = None

    def chunks(self):
        comb = self.comb
        for a in range(0, len(comb), self.chunk):
            yield Combinations(comb.j[a:a + self.chunk], comb.k[a:a + self.chunk], comb.n[a:a + self.chunk])


def _linearise(pr, angles, dt, covariance=False):
    """Normal equations at (angles, time corrections) (and, with ``covariance``, the sandwich
    terms), summed over chunks of condition equations (Jones 1969 eqs. 12–16)."""
    obs, geom, free, n_seq = pr.obs, pr.geom, pr.free, pr.n_seq
    n_ph, n_obs = geom.position_km.shape[0], obs.a_mm.size
    g = Geometry(geom.position_km + geom.velocity_km_s * dt[:, None], geom.velocity_km_s, geom.sequence,
                 geom.focal_mm, geom.time_s)
    q, dq_da, dq_dab = normal_coordinates(obs, angles, g)
    p = free.size
    acc = dict(Naa=np.zeros((p, p)), ga=np.zeros(p), Nta=np.zeros((n_ph, p)), Ntt=np.zeros((n_ph, n_ph)),
               gt=np.zeros(n_ph), wee=0.0, w=0.0)
    if covariance:
        acc.update(JWEo=np.zeros((2 * n_obs, p)), TWEo=np.zeros((n_ph, 2 * n_obs)),
                   JWEt=np.zeros((n_ph, p)))
    for c in pr.chunks():
        terms = condition_terms(q, c, obs, g.position_km)
        W = np.broadcast_to(jones_weights(obs, c, g, terms.H), terms.e.shape)
        Ja = attitude_jacobian(terms, dq_da, c, obs, g, n_seq)[:, :, free]     # (2, n, p)
        WJa = Ja * W[..., None]
        # as matrix products (BLAS), not einsum: 5× faster on IP-9.2's chunks
        WJa2 = WJa.reshape(-1, WJa.shape[2])
        acc["Naa"] += Ja.reshape(-1, Ja.shape[2]).T @ WJa2
        acc["ga"] += WJa2.T @ terms.e.reshape(-1)
        acc["wee"] += float(np.sum(W * terms.e ** 2))
        acc["w"] += float(np.sum(W))
        need_t = pr.time_correction or (covariance and pr.sigma_time_s > 0)
        ts = _time_slots(terms, c, obs, g) if need_t else None
        if pr.time_correction:
            acc["Nta"] += _scatter_T(ts, WJa, n_ph)
            acc["Ntt"] += _cross_T(ts, ts, W, n_ph, n_ph)
            acc["gt"] += _scatter_T(ts, (W * terms.e)[..., None], n_ph)[:, 0]
        if covariance:
            rs = _reading_slots(terms, dq_dab, c)
            acc["JWEo"] += _scatter_T(rs, WJa, 2 * n_obs)
            if pr.time_correction:
                acc["TWEo"] += _cross_T(ts, rs, W, n_ph, 2 * n_obs)
            if pr.sigma_time_s > 0:
                acc["JWEt"] += _scatter_T(ts, WJa, n_ph)
    if pr.time_correction:
        Z = pr.Z
        N = np.block([[acc["Naa"], acc["Nta"].T @ Z], [Z.T @ acc["Nta"], Z.T @ acc["Ntt"] @ Z]])
        gvec = np.r_[acc["ga"], Z.T @ acc["gt"]]
    else:
        N, gvec = acc["Naa"], acc["ga"]
    return N, gvec, acc


def _sandwich(pr, N, acc, reading_cov):
    """The covariance of the solved parameters at the solution and their sensitivities to the
    readings and the times: x̂ moves by −N⁻¹ JᵀW (∂e/∂readings) δreadings. Returns (cov, Go, Gt)."""
    obs, Z = pr.obs, pr.Z
    n_ph = pr.geom.position_km.shape[0]
    Ninv = np.linalg.inv(N)
    JWEo = acc["JWEo"].T                                               # (p, 2·n_obs)
    if pr.time_correction:
        JWEo = np.vstack([JWEo, Z.T @ acc["TWEo"]])
    Go = -(Ninv @ JWEo)
    if reading_cov is None:
        s2 = np.repeat(obs.sigma_mm ** 2, 2)
        cov = (Go * s2) @ Go.T
    else:
        sigma_ind, blocks = reading_cov
        cov = (Go * np.repeat(np.asarray(sigma_ind) ** 2, 2)) @ Go.T
        for idx, F, C in blocks:                 # readings interleaved (a, b) in Go's columns
            cols = (2 * np.asarray(idx)[:, None] + np.arange(2)).ravel()
            GF = Go[:, cols] @ F
            cov = cov + GF @ C @ GF.T
    Gt = None
    if pr.sigma_time_s > 0:
        JWEt = acc["JWEt"].T                                           # (p, n_ph)
        if pr.time_correction:
            JWEt = np.vstack([JWEt, Z.T @ acc["Ntt"]])
        Gt = -(Ninv @ JWEt)
        St = pr.sigma_time_s ** 2 * (pr.P_held if pr.time_correction else np.eye(n_ph))
        cov = cov + Gt @ St @ Gt.T
    return cov, Go, Gt


def solve_attitude(obs, geom, n_seq, solve_roll=False, initial=None, max_iter=20, tol_rad=1e-10,
                   time_correction=False, sigma_time_s=0.0, min_ref_base_km=MIN_REF_BASE_KM, chunk=131072,
                   progress=False, reading_cov=None):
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
    progress : bool or str
        Show a progress bar of the iterations (a string names it).
    reading_cov : (ndarray, list), optional
        Readings correlated within a photograph (a film reduction, :mod:`pipeline.io.filmcov`): the
        independent σ of each reading (replacing ``obs.sigma_mm`` in the covariance) and blocks
        (reading indices, F, C) whose F C Fᵀ is the correlated part.
    chunk : int
        Combinations processed at a time; every sum over rows is accumulated chunk by chunk, so the
        memory is bounded and the time linear in the number of condition equations.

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
    n_ph = geom.position_km.shape[0]
    n_obs = obs.a_mm.size
    dt = np.zeros(n_ph)
    Z, P_held = time_constraint_basis(geom) if time_correction else (None, None)
    pr = _AttitudeProblem(obs, geom, comb, n_seq, free, time_correction, sigma_time_s, chunk, Z, P_held)
    history = []
    converged = False

    from pipeline.io.progress import bar as progress_bar
    from pipeline.io.progress import quiet
    # no total: the number of iterations is not known in advance (max_iter is only a limit)
    bar = progress_bar(desc=progress if isinstance(progress, str) else "attitude", unit="it",
                       leave=False, disable=not progress or quiet())
    for it in range(1, max_iter + 1):
        bar.update()
        N, gvec, acc = _linearise(pr, angles, dt)
        step = -np.linalg.solve(N, gvec)
        da = np.zeros(3 * n_seq)
        da[free] = step[:free.size]
        angles = angles + da.reshape(n_seq, 3)
        ddt = Z @ step[free.size:] if time_correction else np.zeros(n_ph)
        dt = dt + ddt
        rms = float(np.sqrt(acc["wee"] / acc["w"]))
        history.append({"iteration": it, "weighted_rms_m": rms * 1e3,
                        "corrections_rad": da.reshape(n_seq, 3).tolist(),
                        "max_time_correction_s": float(np.abs(ddt).max())})
        bar.set_postfix(rms_m=f"{rms * 1e3:.1f}", max_correction=f"{np.max(np.abs(da)):.1e}")
        if np.max(np.abs(da)) < tol_rad:
            converged = True
            break
    bar.close()

    N, _, acc = _linearise(pr, angles, dt, covariance=True)
    cov, Go, Gt = _sandwich(pr, N, acc, reading_cov)
    full = np.zeros((3 * n_seq, 3 * n_seq))
    full[np.ix_(free, free)] = cov[:free.size, :free.size]
    rms = float(np.sqrt(acc["wee"] / acc["w"]))
    # the sensitivities, for the radii's propagation with every correlation kept
    sens_r, sens_t = np.zeros((3 * n_seq + n_ph, 2 * n_obs)), np.zeros((3 * n_seq + n_ph, n_ph))
    sens_r[free] = Go[:free.size]
    if time_correction:
        sens_r[3 * n_seq:] = Z @ Go[free.size:]
    if sigma_time_s > 0:
        sens_t[free] = Gt[:free.size]
        if time_correction:
            sens_t[3 * n_seq:] = Z @ Gt[free.size:]
    return AttitudeResult(angles, solved, full, dt, history, int(2 * len(comb)), rms, converged, comb,
                          sens_r, sens_t)
