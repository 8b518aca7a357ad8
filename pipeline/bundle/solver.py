"""Levenberg–Marquardt solution of the self-calibrating bundle, σ₀, robust weights, covariances.

Each iteration evaluates the observation equations and their Jacobians at the current parameters
(:mod:`.collinearity`), forms the reduced camera system (:mod:`.normal`, points eliminated),
factors it (:mod:`.cholesky`, dense or CHOLMOD), solves for the corrections of the inner cone and
the exposures, and back-substitutes the points. Marquardt's damping (diagonal × (1 + λ)) is
lowered after a step that lowers the weighted sum of squares and raised (the step retried) after
one that does not. The iteration stops when the relative change of σ₀ falls below ``tol_sigma0``.

    σ₀² = (Σ vᵀ Λ⁻¹ v over the readings + the a-priori observations) / redundancy,
    redundancy = observations (2 per reading + the observed parameters) − unknowns.

Robust estimation (``robust = "huber" | "cauchy" | "snooping"``). Huber / Cauchy: iteratively
reweighted, each reading weighted by ψ(e)/e of its normalised residual e = ``|v|``/(σ·ŝ), ŝ the robust
scale of the normalised residuals (median of the 2-D norm / 1.1774, the median of a χ₂ variable);
then every reading with e above ``reject_k`` is left out (weight 0) and the block re-adjusted by
ordinary least squares. Then — and alone with "snooping" — Baarda's data snooping
(:mod:`.snooping`): every reading, image readings and altimeter distances alike, is tested by its
residual in its own cofactor (redundancy numbers from the reduced system); the worst reading of
each point over the critical w (α₀ = ``alpha``) is rejected and a left-out reading now under it
taken back, until nothing changes. Every reading left out is reported with its photograph, point,
line, w and why; the covariance is that of the kept readings.

Parameter groups beyond the exposures and points — orbit-bound passes (:mod:`.orbitbound`) and
stellar-camera calibrations (:mod:`.stellar`) — are appended to the reduced system after the
exposures (:meth:`_Problem._with_groups`); their observations tie them to the exposures only, so
the points' elimination is unchanged. Altimeter distances enter as one-row readings; their biases
dD (one per pass, Light 1972b) are the one group tied to points (the termini), so the elimination
reaches them (:meth:`_Problem._with_biases`) and back-substitution carries them.

Posterior covariance Σ = σ₀² S⁻¹ of the inner cone (and of chosen exposures) from solving S X = E
with unit vectors E — never the whole inverse — and of chosen points by
Q_pp = V⁻¹ + V⁻¹ N_cpᵀ S⁻¹ N_cp V⁻¹.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2 (reduced normal equations, σ from the
inverse), §3.2 (mean error of the residuals). Marquardt (1963). Huber (1964).
"""
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.errors import SolutionError
from pipeline.bundle.block import Block, Prior
from pipeline.bundle.cholesky import DENSE_MAX, Factor, Singular
from pipeline.bundle.collinearity import EXTERIOR, INNER, evaluate
from pipeline.bundle.datum import minimal_constraints, null_space, to_inner_datum
from pipeline.bundle.normal import Structure, reduce_normals, segment_sum
from pipeline.bundle.orbitbound import range_bias_partials, range_rows
from pipeline.bundle.snooping import SNOOP_MAX, critical_w, hat_blocks, prior_tests, snoop_round, w_tests
from pipeline.bundle.stellar import stellar_rows

CHI2_MEDIAN_2DOF = 1.1774100225154747   # √(2 ln 2)


@dataclass
class Options:
    """Options of :func:`adjust`.

    datum : "minimal" | "inner" | "none"
        "none": the a-priori observations of exposures or points must fix the datum.
    datum_photo : int or None
        The exposure held fixed by minimal constraints (default: the one nearest the centroid).
    robust : None | "huber" | "cauchy" | "snooping"
        Huber / Cauchy weights and a cut at ``reject_k``, then data snooping; or data snooping
        alone (for a start without gross errors).
    alpha : float
        Significance of each reading's w-test (Baarda's α₀; 0.001: w > 3.29).
    snoop_rounds : int
        At most this many rounds of rejections and re-admissions.
    robust_k : float
        Huber / Cauchy constant in units of the normalised 2-D residual.
    reject_k : float
        Rejection threshold of the normalised 2-D residual (after a robust solution).
    model : "forward" | "kenefick"
        The readings predicted through the inverse of the distortion (default, unbiased), or eq. 1
        at the measured coordinates as Kenefick prints it (:mod:`.collinearity`).
    """

    datum: str = "minimal"
    datum_photo: int = None
    max_iterations: int = 60
    tol_sigma0: float = 1e-7
    lam0: float = 1e-4
    robust: str = None
    robust_k: float = 2.0
    reject_k: float = 4.0
    dense_max: int = DENSE_MAX
    covariance_photos: tuple = ()
    covariance_points: tuple = ()
    model: str = "forward"
    alpha: float = 0.001
    snoop_rounds: int = 30


@dataclass
class Result:
    """An adjusted block.

    ``inner_covariance_mm`` is σ₀² Q of the inner cone (zero rows for fixed parameters);
    ``inner_cofactor`` is Q (the covariance for σ₀ = 1, the precision a design predicts).
    """

    block: Block
    converged: bool
    sigma0: float
    redundancy: int
    history: list
    residuals_mm: np.ndarray
    used: np.ndarray                     # bool per reading
    rejected: list
    inner_cofactor: np.ndarray
    inner_covariance: np.ndarray
    exterior_covariance: dict = field(default_factory=dict)
    point_covariance: dict = field(default_factory=dict)
    factor: object = None
    reduced: object = None
    diagnostics: list = field(default_factory=list)
    mean_error_um: float = None
    original: Block = None               # the block as given: residuals_mm and used follow its readings
    model: str = "forward"               # the observation equations' form (Options.model)
    pass_covariance: list = field(default_factory=list)   # σ₀² Q of each pass's 8 parameters (PASS order)
    range_bias_sigma_km: np.ndarray = None                # σ of the altimeter's biases (Ranges.bias_km)
    calibration_covariance: np.ndarray = None             # σ₀² Q of the stellar camera's calibration angles
    tests: object = None                 # the w-tests (snooping.Tests): the readings as given (NaN: dropped), then the distances
    ranges_used: np.ndarray = None       # bool per distance
    critical_w: float = None
    snoop_rounds: int = 0

    @property
    def inner_sigma(self):
        return np.sqrt(np.diag(self.inner_covariance))


class _Problem:
    """Masks, priors and whitening of a block; evaluates the cost and the reduced system."""

    def __init__(self, block, opts):
        self.b = block
        self.o = opts
        m, n = block.n_photos, block.n_points
        self.fi = block.inner_free.astype(float)
        self.fe = (~block.exterior_fixed).astype(float)
        self.fp = (~block.point_fixed).astype(float)
        self.ranges = block.ranges
        if self.ranges is not None:           # altimeter distances: one-row readings after the image ones
            self.photo_all = np.r_[block.photo, self.ranges.photo]
            self.point_all = np.r_[block.point, self.ranges.point]
        else:
            self.photo_all, self.point_all = block.photo, block.point
        self.structure = Structure.of(self.photo_all, self.point_all, m, n)
        self.dense = 8 + 6 * m <= opts.dense_max
        self.weight = np.ones(block.n_obs)
        self.range_weight = np.ones(0 if self.ranges is None else self.ranges.photo.size)
        self.orphan = np.zeros(n, bool)       # points taken out by rejections (never taken back)
        self.Pi = np.zeros((8, 8)) if block.inner_prior is None else block.inner_prior.weight * np.outer(self.fi, self.fi)
        self.Pe = (np.zeros((m, 6, 6)) if block.exterior_prior is None
                   else block.exterior_prior.weight * self.fe[:, :, None] * self.fe[:, None, :])
        self.Pp = (np.zeros((n, 3, 3)) if block.point_prior is None
                   else block.point_prior.weight * self.fp[:, :, None] * self.fp[:, None, :])
        # parameter groups after the exposures (Light 1972b): each pass's orbit (8), then the
        # stellar camera's calibration (3), then the altimeter's biases (1 each); q is their values
        # end to end
        self.passes = list(block.passes)
        self.stellars = block.stellar_groups()
        self.n_bias = 0 if self.ranges is None else self.ranges.n_biases
        biases = [] if not self.n_bias else [
            (np.ones(1, bool), None if s_b <= 0 else Prior(np.zeros(1), np.array([[1.0 / s_b ** 2]])))
            for s_b in self.ranges.bias_sigma_km]
        groups = [(ps.free, ps.prior) for ps in self.passes] + [(x.free, x.prior) for x in self.stellars] + biases
        self.group_sizes = [len(f) for f, _ in groups]
        self.group_offsets = np.r_[0, np.cumsum(self.group_sizes)].astype(int)
        self.fq = np.concatenate([np.asarray(f, float) for f, _ in groups]) if groups else np.zeros(0)
        self.Pq = [np.zeros((len(f), len(f))) if pr is None else np.asarray(pr.weight, float) * np.outer(f, f)
                   for f, pr in groups]
        self.q0 = [None if pr is None else np.asarray(pr.value, float) for _, pr in groups]
        # whitening of the station constraints: L with LᵀL = Σ⁻¹
        self.Lst = [np.transpose(np.linalg.cholesky(np.linalg.inv(ps.station_cov_km2)), (0, 2, 1))
                    for ps in self.passes]

    def group_values(self):
        """The groups' current values, end to end (:attr:`group_offsets`)."""
        vals = [ps.value for ps in self.passes] + [x.calibration for x in self.stellars]
        if self.n_bias:
            vals.append(self.ranges.bias_km)
        return np.concatenate(vals) if vals else np.zeros(0)

    @property
    def bias_offset(self):
        """Where the altimeter's biases start in q."""
        return int(self.group_offsets[len(self.passes) + len(self.stellars)])

    def biases(self, q):
        """The altimeter's biases in ``q`` (None when there are none)."""
        return None if not self.n_bias or q is None else q[self.bias_offset:self.bias_offset + self.n_bias]

    def n_unknowns(self):
        return int(self.fi.sum() + self.fe.sum() + self.fp.sum() + self.fq.sum())

    def n_prior_obs(self):
        """Observations besides the readings: a-priori ones of parameters, three per orbit-bound
        station and per stellar attitude, one per altimeter distance."""
        # the exposures' and groups' by rank: a prior may observe one combination (e.g. Jones' roll)
        return int(np.count_nonzero(np.diag(self.Pi)) + int(np.sum(np.linalg.matrix_rank(self.Pe)))
                   + np.count_nonzero(np.einsum("jii->ji", self.Pp)) + sum(int(np.linalg.matrix_rank(P)) for P in self.Pq)
                   + 3 * sum(ps.photos.size for ps in self.passes)
                   + sum(3 * x.photos.size for x in self.stellars)
                   + int(np.count_nonzero(self.range_weight)))

    def group_pieces(self, ext, q):
        """The groups' whitened observations: per group (photos, F (n, r), J_exposure (n, r, 6),
        J_group (n, r, g)). A pass: its stations, F = L(X^c − X(q)), LᵀL = Σ⁻¹; the stellar camera:
        the observed attitudes (:func:`~.stellar.stellar_rows`)."""
        pieces = []
        for k, ps in enumerate(self.passes):
            qk = q[self.group_offsets[k]:self.group_offsets[k + 1]]
            X, B, _ = ps.stations(qk)
            L = self.Lst[k]
            F = np.einsum("nab,nb->na", L, ext[ps.photos, 3:] - X)
            Je = np.zeros((ps.photos.size, 3, 6))
            Je[:, :, 3:] = L
            pieces.append((ps.photos, F, Je, -np.einsum("nab,nbc->nac", L, B)))
        for i, x in enumerate(self.stellars):
            k = len(self.passes) + i
            F, Ja, Jc = stellar_rows(x, ext, q[self.group_offsets[k]:self.group_offsets[k + 1]])
            Je = np.zeros((F.shape[0], 3, 6))
            Je[:, :, :3] = Ja
            pieces.append((x.photos, F, Je, Jc))
        return pieces

    def group_cost(self, ext, q):
        cost = sum(float(np.sum(F * F)) for _, F, _, _ in self.group_pieces(ext, q))
        for k, P in enumerate(self.Pq):
            if self.q0[k] is not None:
                d = q[self.group_offsets[k]:self.group_offsets[k + 1]] - self.q0[k]
                cost += float(d @ P @ d)
        return cost

    def prior_terms(self, inner, ext, pts):
        b = self.b
        di = inner - b.inner_prior.value if b.inner_prior is not None else np.zeros(8)
        de = ext - b.exterior_prior.value if b.exterior_prior is not None else np.zeros_like(ext)
        dp = pts - b.point_prior.value if b.point_prior is not None else np.zeros_like(pts)
        if b.exterior_prior is not None:
            de[:, 2] = (de[:, 2] + np.pi) % (2 * np.pi) - np.pi          # κ near ±π
        gi = -self.Pi @ di
        ge = -np.einsum("jab,jb->ja", self.Pe, de)
        gp = -np.einsum("jab,jb->ja", self.Pp, dp)
        cost = float(-di @ gi - np.sum(de * ge) - np.sum(dp * gp))
        return cost, gi, ge, gp

    def linearise(self, inner, ext, pts):
        """Residuals and Jacobians of the readings at a point (:func:`~.collinearity.evaluate`)."""
        b = self.b
        return evaluate(inner, ext, pts, b.photo, b.point, b.xy_mm, model=self.o.model)

    def cost(self, inner, ext, pts, q=None, lin=None):
        """The weighted sum of squares; with ``lin`` (:meth:`linearise` at the same point) its F is used."""
        b = self.b
        F = lin[0] if lin is not None else evaluate(inner, ext, pts, b.photo, b.point, b.xy_mm, jacobians=False,
                                                    model=self.o.model)[0]
        w = self.weight / b.sigma_mm ** 2
        orbit = self.group_cost(ext, q) if self.group_sizes else 0.0
        if self.ranges is not None:
            orbit += float(np.sum(self.range_rows(ext, pts, self.biases(q))[0] ** 2))
        return float(np.sum(w[:, None] * F * F)) + self.prior_terms(inner, ext, pts)[0] + orbit, F

    def in_use(self):
        """Whether each reading, then each distance, is in the adjustment (weight > 0)."""
        return np.r_[self.weight > 0, self.range_weight > 0]

    def range_rows(self, ext, pts, biases, weighted=True):
        """The distances' whitened rows (:func:`~.orbitbound.range_rows`) and their biases' partials,
        times √(weight) of each distance (0 for one rejected) unless ``weighted`` is False."""
        F, Je, Jp = range_rows(self.ranges, ext, pts, biases)
        jb = range_bias_partials(self.ranges)
        if weighted:
            s = np.sqrt(self.range_weight)
            F, Je, Jp, jb = F * s[:, None], Je * s[:, None, None], Jp * s[:, None, None], jb * s
        return F, Je, Jp, jb

    def reduced(self, inner, ext, pts, lam, q=None, lin=None):
        """The reduced camera system (:func:`~.normal.reduce_normals`), with the parameter groups
        (passes, stellar calibration) appended after the exposures (:meth:`_with_groups`); ``lin`` is
        :meth:`linearise` at the same point, when already computed."""
        red, uz = self._reduced(inner, ext, pts, lam, lin, self.biases(q))
        if self.group_sizes:
            red = self._with_groups(red, ext, q, lam)
        if self.n_bias:
            red = self._with_biases(red, ext, pts, q, lam)
        return red, uz

    def _with_groups(self, red, ext, q, lam):
        """Append the groups to the reduced system. A group's observations (:meth:`group_pieces`)
        add J_eᵀJ_e to their exposures' diagonal blocks, J_eᵀJ_g between exposure and group, and
        Σ J_gᵀJ_g (+ the group's prior) to the group's block; points do not see the groups, so the
        elimination of the points is unchanged. Fixed parameters: zero columns, unit diagonal."""
        import scipy.sparse as sp
        m = self.b.n_photos
        nc, ng = 8 + 6 * m, int(self.group_offsets[-1])
        n = nc + ng
        rhs_e = np.zeros((m, 6))
        rq = np.zeros(ng)
        rows, cols, vals = [], [], []
        a6 = np.arange(6)
        for k, (photos, F, Je, Jg) in enumerate(self.group_pieces(ext, q)):
            o, g = self.group_offsets[k], self.group_sizes[k]
            f = self.fq[o:o + g]
            Je = Je * self.fe[photos][:, None, :]
            Jg = Jg * f
            er = 8 + 6 * photos[:, None] + a6                                   # (n, 6) exposure rows
            gc = nc + o + np.arange(g)
            UU = np.einsum("nra,nrb->nab", Je, Je)
            rows.append(np.repeat(er, 6, 1).ravel())
            cols.append(np.tile(er, (1, 6)).ravel())
            vals.append(UU.ravel())
            np.add.at(rhs_e, photos, -np.einsum("nra,nr->na", Je, F))
            EG = np.einsum("nra,nrb->nab", Je, Jg)                              # (n, 6, g)
            r2 = np.repeat(er, g, 1).ravel()
            c2 = np.tile(gc, er.size)
            rows += [r2, c2]
            cols += [c2, r2]
            vals += [EG.ravel(), EG.ravel()]
            N = np.einsum("nra,nrb->ab", Jg, Jg) + self.Pq[k]
            r = -np.einsum("nra,nr->a", Jg, F)
            if self.q0[k] is not None:
                r -= self.Pq[k] @ (q[o:o + g] - self.q0[k])
            rq[o:o + g] = r * f
            N[np.arange(g), np.arange(g)] = N.diagonal() * (1.0 + lam) + (1.0 - f)
            rows.append(np.repeat(gc, g))
            cols.append(np.tile(gc, g))
            vals.append(N.ravel())
        extra = (sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsc()
                 if vals else sp.csc_matrix((n, n)))               # only the altimeter's biases: filled later
        if isinstance(red.S, np.ndarray):
            S = np.zeros((n, n))
            S[:nc, :nc] = red.S
            S += extra.toarray()
        else:
            S = (sp.bmat([[red.S, None], [None, sp.csc_matrix((ng, ng))]], format="csc") + extra).tocsc()
        red.S = S
        red.rhs = np.r_[red.rhs[:8], red.rhs[8:] + rhs_e.ravel(), rq]
        red.diag_full = np.r_[red.diag_full, S.diagonal()[nc:]]
        return red

    def _with_biases(self, red, ext, pts, q, lam):
        """The altimeter's biases, after the other groups: unlike those, they are tied to points (the
        termini) through the distances, so the points' elimination reaches them. With N_pb the
        biases' coupling to the points and Z = V⁻¹N_pb: S_bb = N_bb − N_bpᵀZ (+ prior),
        S_ib = −N_ipV⁻¹N_pb, S_eb = N_eb − N_epV⁻¹N_pb, r_b = −J_bᵀF − Zᵀg_p, and back-substitution
        subtracts Z·δb (:class:`~.normal.Reduced` keeps N_pb as ``Wq``). Kenefick 1971 §2.2."""
        import scipy.sparse as sp
        rg, kb, o0 = self.ranges, self.n_bias, self.bias_offset
        m, n = self.b.n_photos, self.b.n_points
        nc = 8 + 6 * m
        Fr, Jer, Jpr, jb = self.range_rows(ext, pts, self.biases(q))
        has = np.flatnonzero(rg.bias_of >= 0)
        g = rg.bias_of[has]
        Je = Jer[has, 0, :] * self.fe[rg.photo[has]]                       # (r, 6)
        Jp = Jpr[has, 0, :] * self.fp[rg.point[has]]                       # (r, 3)
        Wq = np.zeros((n, 3, kb))
        np.add.at(Wq, (rg.point[has][:, None], np.arange(3), g[:, None]), jb[has, None] * Jp)
        Z = np.einsum("pab,pbg->pag", red.Vinv, Wq)
        Nbb = np.zeros(kb)
        np.add.at(Nbb, g, jb[has] ** 2)
        rb = np.zeros(kb)
        np.add.at(rb, g, -jb[has] * Fr[has, 0])
        Sbb = np.diag(Nbb) - np.einsum("pag,pah->gh", Wq, Z)
        Neb = np.zeros((m, 6, kb))
        np.add.at(Neb, (rg.photo[has][:, None], np.arange(6), g[:, None]), jb[has, None] * Je)
        Seb = Neb - segment_sum(red.photo, np.einsum("nka,nag->nkg", red.We, Z[red.point]), m)
        Sib = -np.einsum("pka,pag->kg", red.Wi, Z)
        rb = rb - np.einsum("pag,pa->g", Z, red.bp)
        qb = q[o0:o0 + kb]
        for k in range(kb):
            P = self.Pq[len(self.passes) + len(self.stellars) + k]
            Sbb[k, k] += P[0, 0]
            rb[k] -= P[0, 0] * qb[k]                                          # the prior is about 0
        Sbb[np.arange(kb), np.arange(kb)] *= 1.0 + lam
        cols = nc + o0 + np.arange(kb)
        Scb = np.r_[Sib, Seb.reshape(6 * m, kb)]                              # (nc, kb)
        if isinstance(red.S, np.ndarray):
            S = red.S.copy()
            S[:nc, cols] = Scb
            S[cols, :nc] = Scb.T
            S[np.ix_(cols, cols)] = Sbb
        else:
            A = sp.lil_matrix(red.S.shape)
            A[:nc, cols[0]:cols[-1] + 1] = Scb
            A[cols[0]:cols[-1] + 1, :nc] = Scb.T
            A[cols[0]:cols[-1] + 1, cols[0]:cols[-1] + 1] = Sbb - red.S[cols][:, cols].toarray()
            S = (red.S + A.tocsc()).tocsc()
        red.S = S
        red.rhs = red.rhs.copy()
        red.rhs[cols] = rb
        red.diag_full = np.r_[red.diag_full[:cols[0]], np.diag(Sbb) / (1.0 + lam), red.diag_full[cols[-1] + 1:]]
        red.Wq, red.q_cols = Wq, cols
        return red

    def tests(self, x, red, S_inv, lin):
        """Baarda's w-test of every reading, the image readings then the distances
        (:func:`~.snooping.w_tests`), at the solution ``x`` with ``red`` its undamped reduced system,
        ``S_inv`` the inverse of ``red.S`` and ``lin`` (:meth:`linearise`) the readings there; a
        reading left out is tested with its full weight."""
        inner, ext, pts, q = x
        b = self.b
        F, Ji, Je, Jp, _ = lin
        s = 1.0 / b.sigma_mm
        v = F * s[:, None]
        Ai = Ji * (s[:, None, None] * self.fi)
        Ae = Je * (s[:, None, None] * self.fe[b.photo][:, None, :])
        Ap = Jp * (s[:, None, None] * self.fp[b.point][:, None, :])
        dims = np.full(b.n_obs, 2)
        used = self.weight > 0
        Aq = q_col = None
        if self.ranges is not None:
            rg = self.ranges
            Fr, Jer, Jpr, jb = self.range_rows(ext, pts, self.biases(q), weighted=False)
            v = np.r_[v, Fr]
            Ai = np.r_[Ai, np.zeros((Fr.shape[0], 2, 8))]
            Ae = np.r_[Ae, Jer * self.fe[rg.photo][:, None, :]]
            Ap = np.r_[Ap, Jpr * self.fp[rg.point][:, None, :]]
            dims = np.r_[dims, np.ones(Fr.shape[0], int)]
            used = np.r_[used, self.range_weight > 0]
            Aq = np.zeros((v.shape[0], 2))
            q_col = -np.ones(v.shape[0], int)
            if self.n_bias:
                has = np.flatnonzero(rg.bias_of >= 0)
                Aq[b.n_obs + has, 0] = jb[has]
                q_col[b.n_obs + has] = red.q_cols[rg.bias_of[has]]
        H = hat_blocks(red, S_inv, Ai, Ae, Ap, self.photo_all, self.point_all, Aq, q_col)
        return w_tests(H, v, used, dims)

    def stellar_tests(self, x, S_inv):
        """The w-test of every observed stellar attitude (3 rows each: T = vᵀ(I − H)⁺v, χ²₃, with
        H = A Q_cc Aᵀ over the exposure's angles and the calibration — no point enters), at the
        solution ``x`` with ``S_inv`` the inverse of its reduced system. Returns per stellar group
        its attitudes' w (k,), None for a group not tested (a site's sequence tie)."""
        from pipeline.bundle.snooping import _w_of, quadratic_form
        inner, ext, pts, q = x
        out = []
        m = self.b.n_photos
        nc = 8 + 6 * m
        for i, st in enumerate(self.stellars):
            if not st.tested or st.photos.size == 0:
                out.append(None)
                continue
            k = len(self.passes) + i
            o = self.group_offsets[k]
            F, Ja, Jc = stellar_rows(st, ext, q[o:o + 3])
            Ja = Ja * self.fe[st.photos][:, None, :3]
            Jc = Jc * self.fq[o:o + 3]
            cols_e = 8 + 6 * st.photos[:, None] + np.arange(3)                      # (n, 3)
            cols_c = np.broadcast_to(nc + o + np.arange(3), cols_e.shape)
            cols = np.concatenate([cols_e, cols_c], 1)                             # (n, 6)
            A = np.concatenate([Ja, Jc], 2)                                        # (n, 3, 6)
            Q = S_inv[cols[:, :, None], cols[:, None, :]]                    # (n, 6, 6)
            T, dof = quadratic_form(np.eye(3) - np.einsum("nak,nkl,nbl->nab", A, Q, A), F, 1e-6)
            out.append(_w_of(T, dof))
        return out

    def _reduced(self, inner, ext, pts, lam, lin=None, biases=None):
        b = self.b
        F, Ji, Je, Jp, uz = lin if lin is not None else self.linearise(inner, ext, pts)
        w = np.sqrt(self.weight) / b.sigma_mm           # whitened in the kernel, fixed columns zeroed there
        _, gi, ge, gp = self.prior_terms(inner, ext, pts)
        pri = {"C0": self.Pi + np.diag(1.0 - self.fi), "g0": gi,
               "U0": self.Pe + np.einsum("ja,ab->jab", 1.0 - self.fe, np.eye(6)), "ge": ge,
               "V0": self.Pp + np.einsum("ja,ab->jab", 1.0 - self.fp, np.eye(3)), "gp": gp}
        if self.ranges is not None:                     # their rows are whitened already
            Fr, Jer, Jpr, _ = self.range_rows(ext, pts, biases)
            F, w = np.r_[F, Fr], np.r_[w, np.ones(Fr.shape[0])]
            Ji = np.r_[Ji, np.zeros((Fr.shape[0], 2, 8))]
            Je, Jp = np.r_[Je, Jer], np.r_[Jp, Jpr]
        return reduce_normals(F, Ji, Je, Jp, self.photo_all, self.point_all, self.structure, pri, lam,
                              self.dense, w, self.fi, self.fe, self.fp), uz


def _param_names(block):
    from pipeline.bundle.orbitbound import PASS
    names = [f"inner {n}" for n in INNER]
    names += [f"photo {p} {e}" for p in block.photo_ids for e in EXTERIOR]
    names += [f"pass {ps.name or k} {n}" for k, ps in enumerate(block.passes) for n in PASS]
    return names


def check_block(block):
    """Readings that cannot enter the adjustment, named (not a crash later).

    A point read on fewer than two photographs (and not observed a priori) cannot be intersected:
    its readings are dropped and the point reported. A photograph with no readings left is an
    error unless fixed or observed a priori. Non-finite readings are an error.
    """
    notes = []
    if not np.all(np.isfinite(block.xy_mm)) or not np.all(block.sigma_mm > 0) \
            or not np.all(np.isfinite(block.sigma_mm)):
        raise SolutionError("block", "readings must be finite with a positive σ")
    # what the compiled kernels take: finite, or they would carry NaN through every sum (issue 28)
    for name, v in (("inner cone", block.inner), ("exposures", block.exterior), ("points", block.points)):
        if not np.all(np.isfinite(v)):
            raise SolutionError("block", f"the starting {name} are not all finite; expected finite approximations")
    n = block.n_points
    pairs = np.unique(block.point * block.n_photos + block.photo)
    n_photos_of = np.bincount(pairs // block.n_photos, minlength=n)
    observed = (np.zeros(n, bool) if block.point_prior is None
                else np.einsum("jii->j", np.abs(block.point_prior.weight)) > 0) | block.point_fixed.all(1)
    if block.ranges is not None:          # one ray and an altimeter distance fix a point
        observed = observed | np.isin(np.arange(n), block.ranges.point)
    lonely = (n_photos_of < 2) & ~observed
    names = [block.point_ids[i] for i in np.flatnonzero(lonely & (n_photos_of > 0))]
    if names:
        notes.append(f"{len(names)} point(s) read on one photograph only, which cannot fix their three "
                     f"coordinates: dropped ({', '.join(names[:10])}{', …' if len(names) > 10 else ''})")
    # rays that do not intersect: every station of a point on one line through it (e.g. one station)
    d = block.points[block.point] - block.exterior[block.photo, 3:]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    s = segment_sum(block.point, d, n)
    cnt = np.maximum(np.bincount(block.point, minlength=n), 1)
    parallel = (1.0 - np.linalg.norm(s, axis=1) / cnt < 1e-10) & ~observed & ~lonely & (n_photos_of >= 2)
    if parallel.any():
        names = [block.point_ids[i] for i in np.flatnonzero(parallel)]
        notes.append(f"{len(names)} point(s) whose rays are parallel (photographs from one station) cannot be "
                     f"intersected: dropped ({', '.join(names[:10])}{', …' if len(names) > 10 else ''})")
    lonely = lonely | parallel
    keep = ~lonely[block.point]
    b = block.copy(photo=block.photo[keep], point=block.point[keep], xy_mm=block.xy_mm[keep],
                   sigma_mm=block.sigma_mm[keep], line=None if block.line is None else block.line[keep])
    b.point_fixed[lonely] = True          # no readings left: carried unchanged, out of the system
    counts = np.bincount(b.photo, minlength=b.n_photos)
    observed_e = (np.zeros(b.n_photos, bool) if b.exterior_prior is None
                  else np.einsum("jii->j", np.abs(b.exterior_prior.weight)) > 0) | b.exterior_fixed.all(1)
    empty = np.flatnonzero((counts == 0) & ~observed_e)
    if empty.size:
        raise SolutionError("block", f"photograph(s) {[b.photo_ids[i] for i in empty]} have no readings of points "
                            "seen on another photograph; expected each photograph to share points with the block")
    if b.n_obs == 0:
        raise SolutionError("block", "no reading of a point seen on two photographs")
    return b, keep, notes


def _apply_datum(block, opts):
    """Fix the minimal-constraint parameters (for ``minimal`` and ``inner``); notes what was fixed."""
    notes = []
    if block.passes and opts.datum != "none":
        raise SolutionError("datum", f"datum {opts.datum!r} with orbit-bound passes: the orbit fixes the origin "
                            "and scale, so minimal or inner constraints would over-constrain the block; expected "
                            "datum 'none' with an a-priori state of each pass (or ground control)")
    if opts.datum in ("minimal", "inner"):
        j, far, axis = minimal_constraints(block.exterior, opts.datum_photo)
        block.exterior_fixed[j] = True
        block.exterior_fixed[far, 3 + axis] = True
        notes.append(f"datum by minimal constraints: exposure {block.photo_ids[j]} fixed, and "
                     f"{EXTERIOR[3 + axis]} of exposure {block.photo_ids[far]} (the scale)"
                     + ("; then carried to the inner constraints over the points" if opts.datum == "inner" else ""))
    elif opts.datum == "none":
        has = (block.exterior_prior is not None and np.any(block.exterior_prior.weight)) or \
              (block.point_prior is not None and np.any(block.point_prior.weight)) or \
              block.point_fixed.any() or block.exterior_fixed.any() or \
              any(ps.prior is not None for ps in block.passes)
        if not has:
            raise SolutionError("datum", "the datum is undefined: no exposure or point is fixed or observed a "
                                "priori, so the block can move by a translation, rotation and scale (7 "
                                "degrees of freedom); choose datum 'minimal' or 'inner', or give control")
    else:
        raise SolutionError("datum", f"datum kind {opts.datum!r}: expected 'minimal', 'inner' or 'none'")
    return notes


def _robust_weights(Fw_norm, kind, k):
    s = np.median(Fw_norm) / CHI2_MEDIAN_2DOF
    e = Fw_norm / max(s, 1e-300)
    if kind == "huber":
        w = np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
    elif kind == "cauchy":
        w = 1.0 / (1.0 + (e / k) ** 2)
    else:
        raise SolutionError("robust", f"robust loss {kind!r}: expected 'huber' or 'cauchy'")
    return w, e


def _iterate(pb, x, opts, history):
    """LM iterations at fixed reading weights; returns (x, converged)."""
    inner, ext, pts, q = x
    if opts.max_iterations == 0:
        return (inner, ext, pts, q), True, ""
    # each trial point is linearised once: its F gives the cost, and if the step is taken its
    # Jacobians give the next normal equations (no separate cost evaluation)
    lin = pb.linearise(inner, ext, pts)
    cost, _ = pb.cost(inner, ext, pts, q, lin)
    red_n = max(pb.redundancy, 1)
    sigma0 = np.sqrt(cost / red_n)
    lam = opts.lam0
    nc = 8 + 6 * ext.shape[0]
    for it in range(opts.max_iterations):
        accepted = False
        for _ in range(12):
            red, _ = pb.reduced(inner, ext, pts, lam, q, lin)
            try:
                fac = Factor(red.S)
            except Singular:
                lam *= 10
                continue
            dc = fac.solve(red.rhs)
            dp = red.back_substitute(dc[:nc], dc[nc:])
            ni, ne, npt = inner + dc[:8], ext + dc[8:nc].reshape(-1, 6), pts + dp
            nq = q + dc[nc:]
            new_lin = pb.linearise(ni, ne, npt)
            new_cost, _ = pb.cost(ni, ne, npt, nq, new_lin)
            if np.isfinite(new_cost) and new_cost <= cost:
                accepted = True
                break
            lam *= 10
        if not accepted:
            return (inner, ext, pts, q), False, "the sum of squares would not decrease (damping exhausted)"
        inner, ext, pts, q = ni, ne, npt, nq
        lin = new_lin
        new_sigma0 = np.sqrt(new_cost / red_n)
        history.append({"iteration": len(history) + 1, "sigma0": float(new_sigma0), "lambda": float(lam)})
        change = abs(sigma0 - new_sigma0) / max(sigma0, 1e-300)
        cost, sigma0 = new_cost, new_sigma0
        lam = max(lam / 10, 1e-12)
        if change < opts.tol_sigma0:
            return (inner, ext, pts, q), True, ""
    return (inner, ext, pts, q), False, f"σ₀ still changing after {opts.max_iterations} iterations"


def adjust(block, opts=None):
    """Adjust a block; returns a :class:`Result`. Raises :class:`SolutionError` with a diagnosis.

    The numpy BLAS runs on one thread here: the products are many and small, and a second BLAS
    thread woken for each cost more than it gained on a shared machine (see :mod:`.cholesky`).

    References
    ----------
    Kenefick, Gyer & Harp (1971), NASA CR-115176, eqs. 6–8 and §2.2.
    """
    from pipeline.blas import one_blas_thread
    with one_blas_thread():
        return _adjust(block, opts)


def _check_options(opts):
    if opts.robust not in (None, "huber", "cauchy", "snooping"):
        raise SolutionError("robust", f"robust {opts.robust!r}: expected None, 'huber', 'cauchy' or 'snooping'")
    import numbers
    if not isinstance(opts.alpha, numbers.Real) or not (0.0 < opts.alpha < 0.5):
        raise SolutionError("alpha", f"alpha = {opts.alpha!r}: expected a significance between 0 and 0.5 "
                            "(Baarda's α₀ = 0.001 by default)")
    if not isinstance(opts.snoop_rounds, numbers.Integral) or opts.snoop_rounds < 1:
        raise SolutionError("snoop_rounds", f"snoop_rounds = {opts.snoop_rounds!r}: expected a whole number ≥ 1")


def _adjust(block, opts=None):
    from pipeline.bundle.diagnose import diagnose_singular, diagnose_weak
    opts = opts or Options()
    _check_options(opts)
    original = block
    block, keep, notes = check_block(block)
    notes = list(original.notes) + notes
    block = block.copy()
    notes += _apply_datum(block, opts)
    pb = _Problem(block, opts)
    if pb.n_bias and opts.datum == "inner":
        raise SolutionError("block", "inner constraints with altimeter biases are not supported; expected datum "
                            "'minimal' or 'none' (the orbit's a-priori observations)")
    pb.redundancy = 2 * block.n_obs + pb.n_prior_obs() - pb.n_unknowns()
    if pb.redundancy <= 0:
        raise SolutionError("block", f"{2 * block.n_obs} observations for {pb.n_unknowns()} unknowns: "
                            "no redundancy; expected more points or photographs")
    approx_points = block.points.copy()
    x = (block.inner.copy(), block.exterior.copy(), block.points.copy(), pb.group_values())
    history = []
    x, converged, why = _iterate(pb, x, opts, history)
    reason = np.full(pb.photo_all.size, None, object)      # why a reading is out: robust, w-test, inseparable, orphan
    w_at = np.full(pb.photo_all.size, np.nan)              # its w when the w-test rejected it
    controls_out = {}                                      # control points whose coordinates were rejected: w
    stellar_out = []                                       # stellar attitudes rejected: photo, line, w
    n_tot = 8 + 6 * block.n_photos + int(pb.group_offsets[-1])
    snoop = bool(opts.robust) and n_tot <= SNOOP_MAX
    if opts.robust == "snooping" and not snoop:
        raise SolutionError("robust", f"data snooping needs the inverse of the reduced system, of order {n_tot} "
                            f"here (at most {SNOOP_MAX}); expected robust 'huber' or 'cauchy' for a block this large")
    if opts.robust and opts.robust != "snooping":
        x, converged, why = _robust_rounds(pb, block, x, opts, history, reason, notes)
    if opts.robust and not snoop:
        notes.append(f"the w-test needs the inverse of the reduced system, of order {n_tot} here (at most "
                     f"{SNOOP_MAX}): readings rejected by their normalised residual alone (> {opts.reject_k:g})")
    n_rounds = 0
    if snoop:
        x, converged, why, n_rounds = _snoop(pb, block, x, opts, history, reason, notes, w_at, controls_out,
                                             stellar_out)
    if not converged:
        notes.append(f"not converged: {why}")
    inner, ext, pts, q = x
    lin = pb.linearise(inner, ext, pts)                 # one evaluation for σ₀ and the covariances
    cost, F = pb.cost(inner, ext, pts, q, lin)
    sigma0 = float(np.sqrt(cost / pb.redundancy))
    red, uz = pb.reduced(inner, ext, pts, 0.0, q, lin)
    behind = np.flatnonzero((uz > 0) & (pb.weight > 0))
    if behind.size:
        notes.append(f"{behind.size} reading(s) of points behind their camera after the adjustment; check the "
                     "a-priori orientation")
    try:
        fac = Factor(red.S)
    except Singular as e:
        raise SolutionError("block", diagnose_singular(red, e, block, _param_names(block))) from None
    tests = pb.tests((inner, ext, pts, q), red, fac.solve(np.eye(red.rhs.size)), lin) if snoop else None
    if tests is not None and pb.orphan.any():       # a point taken out is held at a stale value: no test
        gone = pb.orphan[pb.point_all]
        tests.w[gone], tests.T[gone], tests.p[gone], tests.redundancy[gone] = np.nan, np.nan, np.nan, np.nan
        tests.dof[gone] = -1
    if tests is not None:
        notes += _reliability_notes(tests, pb, block, opts)
    Fr = None if pb.ranges is None else pb.range_rows(ext, pts, pb.biases(q), weighted=False)[0][:, 0]
    rejected = _rejections(block, pb, keep, reason, F, Fr, tests, opts, w_at)
    _prior_rejections(block, controls_out, stellar_out, opts, rejected, notes)
    free_i = np.flatnonzero(block.inner_free)
    Q = np.zeros((8, 8))
    if free_i.size:
        Q[np.ix_(free_i, free_i)] = fac.inverse_diagonal_block(free_i)
    b = block.copy(inner=inner, exterior=ext, points=pts)
    group_cov = []
    for k, (o, g) in enumerate(zip(pb.group_offsets[:-1], pb.group_sizes)):
        idx = 8 + 6 * b.n_photos + o + np.arange(g)
        f = pb.fq[o:o + g]
        group_cov.append(sigma0 ** 2 * fac.inverse_diagonal_block(idx) * np.outer(f, f))
    for k, ps in enumerate(b.passes):
        ps.value = q[pb.group_offsets[k]:pb.group_offsets[k + 1]].copy()
    pass_cov = group_cov[:len(b.passes)]
    n_st = len(b.stellar_groups())
    for i, x in enumerate(b.stellar_groups()):
        k = len(b.passes) + i
        x.calibration = q[pb.group_offsets[k]:pb.group_offsets[k + 1]].copy()
    bias_sigma = None
    if pb.n_bias:
        b.ranges = replace(b.ranges, bias_km=pb.biases(q).copy())
        bias_sigma = np.sqrt(np.array([c[0, 0] for c in group_cov[len(b.passes) + n_st:]]))
    ext_cov, pt_cov = {}, {}
    for j in opts.covariance_photos:
        idx = 8 + 6 * int(j) + np.arange(6)
        ext_cov[int(j)] = sigma0 ** 2 * fac.inverse_diagonal_block(idx) * np.outer(pb.fe[j], pb.fe[j])
    if len(opts.covariance_points):
        qs = red.point_covariance(fac.solve, np.asarray(opts.covariance_points, int))
        for p, q in zip(opts.covariance_points, qs):
            pt_cov[int(p)] = sigma0 ** 2 * q * np.outer(pb.fp[p], pb.fp[p])
    if opts.datum == "inner":
        _inner_datum(b, approx_points, fac, red, pb, ext_cov, pt_cov, sigma0)
    used = np.zeros(original.n_obs, bool)
    used[np.flatnonzero(keep)[pb.weight > 0]] = True
    resid = np.full((original.n_obs, 2), np.nan)
    resid[np.flatnonzero(keep)] = F
    w = pb.weight > 0
    mean_error_um = float(np.sqrt(np.sum(F[w] ** 2) / max(2 * w.sum() - pb.n_unknowns() + pb.n_prior_obs(), 1)) * 1e3)
    res = Result(b, converged, sigma0, int(pb.redundancy), history, resid, used, rejected, Q,
                 sigma0 ** 2 * Q, ext_cov, pt_cov, fac, red, notes, mean_error_um)
    res.original = original
    res.tests = None if tests is None else tests.expanded(np.r_[np.flatnonzero(keep), original.n_obs + np.arange(
        tests.w.size - block.n_obs)], original.n_obs + tests.w.size - block.n_obs)
    res.ranges_used = None if pb.ranges is None else pb.range_weight > 0
    res.critical_w = critical_w(opts.alpha) if snoop else None
    res.snoop_rounds = n_rounds
    res.model = opts.model
    res.pass_covariance = pass_cov
    cal_cov = group_cov[len(b.passes):len(b.passes) + n_st]
    res.range_bias_sigma_km = bias_sigma
    res.calibration_covariance = (None if b.stellar is None else cal_cov if isinstance(b.stellar, (list, tuple))
                                  else cal_cov[0])
    res.diagnostics += diagnose_weak(res, pb)
    return res


def _robust_rounds(pb, block, x, opts, history, reason, notes):
    """Huber or Cauchy weights over eight rounds, then a first cut of the readings beyond
    ``opts.reject_k`` robust σ (each point keeping its two best), solved again."""
    for _ in range(8):
        cost, F = pb.cost(*x)
        norm = np.hypot(F[:, 0], F[:, 1]) / block.sigma_mm
        w, _ = _robust_weights(norm, opts.robust, opts.robust_k)
        pb.weight = w
        x, converged, why = _iterate(pb, x, opts, history)
    cost, F = pb.cost(*x)
    norm = np.hypot(F[:, 0], F[:, 1]) / block.sigma_mm
    _, e = _robust_weights(norm, opts.robust, opts.robust_k)
    # each point keeps its two best readings here: which of them is wrong is the w-test's to say
    order = np.lexsort((e, block.point))
    rank = np.empty(block.n_obs, int)
    start = np.searchsorted(block.point[order], block.point[order], side="left")
    rank[order] = np.arange(block.n_obs) - start
    bad = (e > opts.reject_k) & (rank >= 2)
    reason[:block.n_obs][bad] = "robust"
    _set_used(pb, block, ~bad, pb.range_weight > 0, reason, notes)
    return _iterate(pb, x, opts, history)


def _reliability_notes(tests, pb, block, opts):
    """What the tests cannot see: readings and distances of low redundancy, and untestable ones."""
    notes = []
    dims = np.r_[np.full(block.n_obs, 2.0), np.ones(pb.range_weight.size)]
    low = (tests.dof > 0) & (tests.redundancy / dims < 0.1) & pb.in_use()
    n_img, n_rng = int(low[:block.n_obs].sum()), int(low[block.n_obs:].sum())
    if n_img or n_rng:
        notes.append(f"{n_img} reading(s) and {n_rng} distance(s) have redundancy numbers below 0.1 per "
                     f"coordinate: a blunder there shows little in its residual and is found only above about "
                     f"{4.13 / np.sqrt(0.1):.0f} σ (δ₀/√r, 80 % power at α₀ = {opts.alpha:g}; a photograph read "
                     f"on few points, an altimeter distance to its own terminus) ({_named(block, pb, low, 8)})")
    un = np.flatnonzero((tests.dof == 0) & pb.in_use())
    if un.size:
        notes.append(f"{un.size} reading(s) cannot be tested: their redundancy number is 0, nothing else "
                     f"checks them, so a blunder in them passes unseen ({_named(block, pb, un, 8)})")
    return notes


def _prior_rejections(block, controls_out, stellar_out, opts, rejected, notes):
    """The control points' coordinates and stellar attitudes the w-test rejected, listed and noted."""
    w_crit = critical_w(opts.alpha)
    for p, wp in sorted(controls_out.items()):
        rejected.append({"kind": "control", "point_id": block.point_ids[p], "w": wp, "w_final": None,
                         "reason": f"w-test of its a-priori coordinates: w > {w_crit:.2f} (α₀ = {opts.alpha:g}), worse "
                                   "than any of its readings: the control value is wrong, not the readings; the "
                                   "point is kept as a pass point"})
        notes.append(f"control point {block.point_ids[p]}: its a-priori coordinates rejected by their w-test "
                     f"(w = {wp:.1f}); its readings kept")
    for so in stellar_out:
        rejected.append({"kind": "stellar", "photo_id": block.photo_ids[so["photo"]], "line": so["line"], "w": so["w"],
                         "w_final": None, "reason": f"w-test of the stellar attitude: w > {w_crit:.2f} (α₀ = "
                                                    f"{opts.alpha:g}), worse than any reading of its photograph"})
        notes.append(f"stellar attitude of {block.photo_ids[so['photo']]}"
                     + ("" if so["line"] is None else f" (line {so['line']})")
                     + f" rejected by its w-test (w = {so['w']:.1f}), not the photograph's readings")


def _set_used(pb, block, img_used, rng_used, reason, notes, revive=None):
    """Take the readings in ``img_used`` / ``rng_used`` (bool) into the adjustment, the others out
    (weight 0). A point left on fewer than two photographs (one with an altimeter distance) and not
    observed a priori first takes back its readings in ``revive`` (left out by the robust weights,
    e.g. the sound one of a pair whose blunder the weights preferred), and if still short is taken
    out with its readings (``reason`` "orphan"); the redundancy follows."""
    m, n = block.n_photos, block.n_points
    img_used, rng_used = img_used.copy(), rng_used.copy()
    ranged = np.zeros(n, bool)
    if pb.ranges is not None:
        ranged[pb.ranges.point[rng_used]] = True
    free = ~block.point_fixed.all(1) & (pb.Pp.reshape(n, -1) == 0).all(1)

    def short(used):
        pairs = np.unique(block.point[used] * m + block.photo[used])
        n_left = np.bincount(pairs // m, minlength=n)
        return free & (n_left < 2) & ~(ranged & (n_left == 1))

    orphan = short(img_used)
    if revive is not None and orphan.any():
        back = revive[:block.n_obs] & orphan[block.point] & ~img_used
        img_used |= back
        reason[:block.n_obs][back] = None
        revive[:block.n_obs][back] = False
        orphan = short(img_used)
    if orphan.any():
        notes.append(f"{int(orphan.sum())} point(s) left on fewer than two photographs by the rejections: "
                     f"taken out ({', '.join(block.point_ids[i] for i in np.flatnonzero(orphan)[:10])})")
        out = orphan[pb.point_all] & np.r_[img_used, rng_used]
        reason[out] = "orphan"
        img_used &= ~orphan[block.point]
        if pb.ranges is not None:
            rng_used &= ~orphan[pb.ranges.point]
        block.point_fixed[orphan] = True
        pb.fp[orphan] = 0.0
        pb.orphan |= orphan
    pb.weight = img_used.astype(float)
    pb.range_weight = rng_used.astype(float)
    pb.redundancy = 2 * int(img_used.sum()) + pb.n_prior_obs() - pb.n_unknowns()
    if pb.redundancy <= 0:
        raise SolutionError("block", f"no redundancy left after rejecting {int((~img_used).sum())} reading(s); "
                            "expected more readings per point")


def _control_points(pb, block):
    """Points observed a priori (control) and still in the adjustment: their coordinates are tested."""
    if block.point_prior is None:
        return np.zeros(0, np.int64)
    has = np.abs(pb.Pp).reshape(block.n_points, -1).max(1) > 0
    return np.flatnonzero(has & ~block.point_fixed.all(1) & ~pb.orphan)


def _snoop(pb, block, x, opts, history, reason, notes, w_at, controls_out, stellar_out):
    """Data snooping (:mod:`.snooping`): test, reject the worst readings over the critical w (one
    per point and photograph, with those that test alike), take back a rejected one now under it,
    re-adjust; until nothing changes. A round whose rejections would leave the system singular or
    without redundancy is undone and tried again without its inseparable readings, then with its
    worst reading alone; what it could not reject is kept and said (a thinly read photograph or
    point, where the test cannot locate the blunder). ``w_at`` gets each rejected reading's w when
    it was rejected. Returns (x, converged, why, rounds)."""
    from pipeline.errors import SolutionError
    w_crit = critical_w(opts.alpha)
    n_img = block.n_obs
    if block.point_prior is not None:              # its weights may change here: not the caller's arrays
        block.point_prior = Prior(block.point_prior.value, np.array(block.point_prior.weight, float))
    readmitted = np.zeros(reason.size, bool)
    converged, why = True, ""
    lin = pb.linearise(*x[:3])
    red, _ = pb.reduced(*x[:3], 0.0, x[3], lin)
    try:
        fac = Factor(red.S)
    except Singular:
        notes.append("data snooping not run: the reduced system is singular")
        return x, converged, why, 0
    unlocated = np.zeros(reason.size, bool)      # over the critical value, but which is wrong cannot be told
    for rnd in range(opts.snoop_rounds):
        S_inv = fac.solve(np.eye(red.rhs.size))
        t = pb.tests(x, red, S_inv, lin)
        used = pb.in_use()
        on_photo = np.bincount(pb.photo_all[used], minlength=block.n_photos)
        reject, alike, back = snoop_round(t, used, ~pb.orphan[pb.point_all] & ~unlocated, pb.point_all, pb.photo_all,
                                          w_crit, readmitted, on_photo)
        # a control point whose a-priori coordinates test worse than any of its readings: the
        # coordinates are rejected, not the readings (a wrong control value makes every reading
        # of its point test high) — the worst one per round, the others tested again after it
        ctl = _control_points(pb, block)
        ctl_out = []
        if ctl.size:
            _, _, wc = prior_tests(block.point_prior.value[ctl], x[2][ctl], pb.Pp[ctl],
                                   red.point_covariance(fac.solve, ctl))
            worst_of = np.array([float(np.max(np.where((pb.point_all == p) & used, t.w, 0.0), initial=0.0))
                                 for p in ctl])
            bad = np.flatnonzero((wc > w_crit) & (wc >= worst_of))
            if bad.size:
                k = bad[np.argmax(wc[bad])]
                ctl_out.append((int(ctl[k]), float(wc[k])))
                mine = pb.point_all == ctl[k]
                reject &= ~mine
                alike &= ~mine
        # a stellar attitude testing worse than any reading of its photograph: the attitude goes
        st_out = []
        for g, wg in enumerate(pb.stellar_tests(x, S_inv)):
            if wg is None:
                continue
            st = pb.stellars[g]
            i = int(np.argmax(wg))                           # one per group and round: the worst
            j = st.photos[i]
            mine = pb.photo_all == j
            worst = float(np.max(np.where(mine & used, t.w, 0.0), initial=0.0))
            if wg[i] > w_crit and wg[i] >= worst:
                st_out.append((g, i, int(j), float(wg[i])))
                reject &= ~mine
                alike &= ~mine
        if not (reject.any() or back.any() or ctl_out or st_out):
            break
        # the round as tested; if it leaves the block singular or without redundancy, again
        # without the inseparable readings (kept, as not locatable), then with the worst alone
        tries = [(reject, alike)]
        if alike.any():
            tries.append((reject & ~alike, np.zeros_like(alike)))
        if reject.sum() > 1:
            one = np.zeros_like(reject)
            cand = np.flatnonzero(reject & ~alike)
            if cand.size:
                one[cand[np.argmax(t.w[cand])]] = True
                tries.append((one, np.zeros_like(alike)))
        done = False
        for k, (rj, al) in enumerate(tries):
            saved = _snoop_state(pb, block, x, reason, readmitted, w_at, history, controls_out, stellar_out)
            try:
                x, converged, why, lin, red, fac = _apply_round(pb, block, x, opts, history, reason, notes, w_at, t,
                                                           rj, al, back, ctl_out, st_out, readmitted, controls_out,
                                                           stellar_out, n_img)
                done = True
            except (Singular, SolutionError):
                x = _restore_state(pb, block, reason, readmitted, w_at, history, controls_out, stellar_out, saved)
                continue
            if k > 0:                                   # what the first try would have rejected, kept
                held = reject & ~rj
                # with the other readings of their points: the unlocated blunder shows in them too
                unlocated |= held | np.isin(pb.point_all, pb.point_all[held])
                notes.append(f"{int(held.sum())} reading(s) test over the critical w, but rejecting them would leave "
                             "the block singular or without redundancy — a photograph or point too thinly read to "
                             f"tell which reading is wrong: kept, with the other readings of their points "
                             f"({_named(block, pb, held, 6)})")
            break
        if not done:
            notes.append(f"data snooping stopped after {rnd} round(s): rejecting the next {int(reject.sum())} "
                         f"reading(s) ({_named(block, pb, reject, 5)}) would leave the "
                         "block singular or without redundancy — a photograph or point too thinly read to tell "
                         "which reading is wrong; they are kept, and their w is in the tests")
            return x, converged, why, rnd
    else:
        notes.append(f"data snooping stopped after {opts.snoop_rounds} rounds with readings still changing")
        return x, converged, why, opts.snoop_rounds
    return x, converged, why, rnd


def _named(block, pb, which, k):
    """"photo/point, …" of the readings ``which`` (a mask or indices over the readings, then the
    distances), the first ``k``."""
    idx = np.flatnonzero(which) if np.asarray(which).dtype == bool else np.asarray(which)
    names = [f"{block.photo_ids[pb.photo_all[i]]}/{block.point_ids[pb.point_all[i]]}"
             + (" (distance)" if i >= block.n_obs else "") for i in idx[:k]]
    return ", ".join(names) + (", …" if idx.size > k else "")


def _snoop_state(pb, block, x, reason, readmitted, w_at, history, controls_out, stellar_out):
    """What a round of snooping changes, to undo it (:func:`_restore_state`)."""
    return (pb.weight.copy(), pb.range_weight.copy(), reason.copy(), pb.orphan.copy(), block.point_fixed.copy(),
            pb.fp.copy(), pb.redundancy, x, readmitted.copy(), w_at.copy(), len(history),
            pb.Pp.copy(), None if block.point_prior is None else block.point_prior.weight.copy(),
            dict(controls_out), list(pb.stellars), block.stellar, list(stellar_out))


def _restore_state(pb, block, reason, readmitted, w_at, history, controls_out, stellar_out, saved):
    """Undo a round (:func:`_snoop_state`); returns the solution as it was."""
    (pb.weight, pb.range_weight, reason[:], pb.orphan, block.point_fixed, pb.fp, pb.redundancy, x,
     readmitted[:], w_at[:], n_hist, pb.Pp, prior_w, ctl_saved, pb.stellars, block.stellar, st_saved) = saved
    stellar_out[:] = st_saved
    if prior_w is not None:
        block.point_prior.weight[...] = prior_w
    controls_out.clear()
    controls_out.update(ctl_saved)
    del history[n_hist:]
    return x


def _apply_round(pb, block, x, opts, history, reason, notes, w_at, t, reject, alike, back, ctl_out, st_out,
                 readmitted, controls_out, stellar_out, n_img):
    """Apply a round's rejections and take-backs, re-adjust and factor; raises Singular or
    SolutionError where the block cannot bear them. Returns (x, converged, why, lin, red, fac)."""
    for g, i, j, wg in st_out:
        st = pb.stellars[g]
        stellar_out.append({"photo": j, "line": None if st.line is None else int(np.asarray(st.line)[i]), "w": wg})
        pb.stellars[g] = st.without(i)
    if st_out:
        block.stellar = list(pb.stellars) if isinstance(block.stellar, (list, tuple)) else pb.stellars[0]
    for p, wp in ctl_out:
        pb.Pp[p] = 0.0
        block.point_prior.weight[p] = 0.0
        controls_out[p] = wp
    reason[reject] = "w-test"
    reason[alike] = "inseparable"
    w_at[reject] = t.w[reject]
    reason[back] = None
    readmitted |= back
    used = (pb.in_use() & ~reject) | back
    revive = (reason == "robust") & ~readmitted
    before = revive.copy()
    _set_used(pb, block, used[:n_img], used[n_img:], reason, notes, revive)
    readmitted |= before & ~revive                     # taken back to keep a point: once, as above
    x, converged, why = _iterate(pb, x, opts, history)
    lin = pb.linearise(*x[:3])
    red, _ = pb.reduced(*x[:3], 0.0, x[3], lin)
    return x, converged, why, lin, red, Factor(red.S)


def _rejections(block, pb, keep, reason, F, Fr, tests, opts, w_at):
    """The readings left out, each with its photograph, point, source line, residual, w and why
    (``Fr``: the distances' whitened residuals). Residuals are observed − predicted for both kinds
    (a reading's in µm on the photograph, a distance's in m). ``w`` is the test that rejected it
    (its value then) and ``w_final`` its test against the final adjustment (a reading left out:
    its misclosure in its cofactor I + H)."""
    out = []
    idx_kept = np.flatnonzero(keep)
    n_img = block.n_obs
    w_crit = critical_w(opts.alpha)
    why = {"robust": f"normalised residual > {opts.reject_k:g} after {opts.robust} weights, and its w-test not "
                     "passed since",
           "w-test": f"w-test: w > {w_crit:.2f} (α₀ = {opts.alpha:g})",
           "inseparable": f"w-test: w > {w_crit:.2f} (α₀ = {opts.alpha:g}), and another reading of its point or "
                          "photograph tests alike, so which of them is wrong cannot be told: both left out",
           "orphan": "its point was left on fewer than two photographs"}
    for o in np.flatnonzero(reason != None):                          # noqa: E711 (object array)
        w_final = None if tests is None or not np.isfinite(tests.w[o]) else float(tests.w[o])
        w = float(w_at[o]) if np.isfinite(w_at[o]) else w_final
        if o < n_img:
            e = float(np.hypot(*F[o]) / block.sigma_mm[o])
            out.append({"kind": "reading", "reading": int(idx_kept[o]), "photo_id": block.photo_ids[block.photo[o]],
                        "point_id": block.point_ids[block.point[o]],
                        "line": None if block.line is None else int(block.line[o]),
                        "normalised_residual": e, "w": w, "w_final": w_final, "reason": why[reason[o]],
                        "residual_um": [float(F[o, 0] * 1e3), float(F[o, 1] * 1e3)]})
        else:
            k = o - n_img
            rg = pb.ranges
            out.append({"kind": "distance", "distance": int(k), "photo_id": block.photo_ids[rg.photo[k]],
                        "point_id": block.point_ids[rg.point[k]],
                        "line": None if rg.line is None else int(rg.line[k]),
                        "normalised_residual": float(abs(Fr[k])), "w": w, "w_final": w_final,
                        "reason": why[reason[o]], "residual_m": float(-Fr[k] * rg.sigma_km[k] * 1e3)})
    return out


def _inner_datum(b, approx_points, fac, red, pb, ext_cov, pt_cov, sigma0):
    """Carry estimates and the chosen covariances from minimal constraints to the inner datum (S-transformation)."""
    ext, pts = to_inner_datum(b.exterior, b.points, approx_points)
    Ge, Gp = null_space(ext, pts)       # the whole G (fixed rows too: under the inner datum they vary)
    # Z = Σ_min E: solve the full normal system with right-hand sides E (the point rows of G)
    nc = red.rhs.size
    rc = -np.einsum("pka,pab,pbq->kq", red.Wi, red.Vinv, Gp)
    rc_e = -segment_sum(red.photo, np.einsum("nka,nab,nbq->nkq", red.We, red.Vinv[red.point], Gp[red.point]),
                        b.n_photos)
    Zc = fac.solve(np.r_[rc, rc_e.reshape(-1, 7)])
    # Z_p = V⁻¹ (E_p − N_cpᵀ Z_c)
    t = Gp - np.einsum("pka,kq->paq", red.Wi, Zc[:8])
    t -= segment_sum(red.point, np.einsum("nka,nkq->naq", red.We, Zc[8:].reshape(-1, 6, 7)[red.photo]), b.n_points)
    Zp = np.einsum("pab,pbq->paq", red.Vinv, t)
    H = np.linalg.inv(np.einsum("pak,paq->kq", Gp, Gp))          # (EᵀG)⁻¹ with E = G_p
    EZ = np.einsum("pak,paq->kq", Gp, Zp)
    Ze = Zc[8:].reshape(-1, 6, 7)
    for j in list(ext_cov):
        g, z = Ge[j], Ze[j]
        q = ext_cov[j] / sigma0 ** 2
        q = q - g @ H @ z.T - z @ H.T @ g.T + g @ H @ EZ @ H.T @ g.T
        ext_cov[j] = sigma0 ** 2 * q
    for p in list(pt_cov):
        g, z = Gp[p], Zp[p]
        q = pt_cov[p] / sigma0 ** 2
        q = q - g @ H @ z.T - z @ H.T @ g.T + g @ H @ EZ @ H.T @ g.T
        pt_cov[p] = sigma0 ** 2 * q
    b.exterior, b.points = ext, pts
