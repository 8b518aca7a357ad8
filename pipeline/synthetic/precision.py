"""The convergent-photography precision simulator (Kenefick 1971 §4, Figure 3, Tables 9–10).

A design (:class:`Design`, read from a CONFIG file by :mod:`.config`) is turned into a block of
photographs with exact readings (:func:`build_block`): ``passes`` parallel, consecutive passes at
``altitude_km`` above a flat reference plane, ``cross_track_km`` apart (consecutive lunar orbits
are about 33 km apart at the equator: 1.1° of lunar rotation per two-hour orbit); on each pass
``exposures_per_pass`` frames whose optical axes all pass through the target — the ground beneath
the centre frame of the middle pass — the end frames of a pass ``convergence_deg`` apart (a pitch
manoeuvre: the stations at ±H·tan(convergence/2) along the track; frames between them at equal
steps of the pitch angle); κ advanced by ``kappa_step_deg`` at each successive exposure over the
whole block (0: all at one κ, as the Apollo 14 frames). Points: ``count`` pass points, equally many
per photograph, each placed by a ray through a uniformly drawn position on that photograph's format
to a height uniform in ±relief/2 — so every format is covered to its edges, Kenefick's
"supplemental passpoints" in the "dead areas" (§3.1) — and kept if it is read on at least two
photographs. Readings within the format only; distortion applied by the inverse of eq. 1.

:func:`precision` gives the a-priori covariance of the inner cone (σ₀ = 1: readings of
``sigma_image_um`` per coordinate), no adjustment needed; :func:`monte_carlo` adjusts the block
``trials`` times with fresh noise and returns the scatter of the same quantities.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §4 (Figure 3, Tables 9 and 10), §3.1 (Figure 1).
"""
from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry.camera import Distortion
from pipeline.bundle.block import Block, free_set
from pipeline.bundle.calibration import design_sigmas_um, design_values_mm
from pipeline.bundle.collinearity import INNER
from pipeline.bundle.rotation import looking_at, orientation
from pipeline.bundle.solver import Options, adjust

KEYS = ("xp", "yp", "c_balanced", "delta_balanced_corner", "P_corner")


@dataclass
class Design:
    """A photographic design; see the module docstring and ``samples/calibrate/*.toml``."""

    focal_mm: float
    format_mm: tuple
    balance_radius_mm: float
    free: tuple = INNER
    passes: int = 3
    altitude_km: float = 108.5
    cross_track_km: float = 33.0
    exposures_per_pass: int = 3
    convergence_deg: float = 80.0
    kappa_step_deg: float = 90.0
    count: int = 215
    relief_km: float = 1.0
    sigma_image_um: float = 15.0
    datum: str = "minimal"
    trials: int = 0
    seed: int = 1
    inner_truth: tuple = field(default=None)

    @property
    def corner_mm(self):
        return float(np.hypot(self.format_mm[0] / 2, self.format_mm[1] / 2))

    def truth(self):
        return np.asarray(self.inner_truth if self.inner_truth is not None else
                          (0, 0, self.focal_mm, 0, 0, 0, 0, 0), float)


def stations(d):
    """Exterior orientations (m, 6) of the design: φ, ω, κ, X^c, Y^c, Z^c."""
    half = np.radians(d.convergence_deg) / 2
    pitch = np.linspace(-half, half, d.exposures_per_pass) if d.exposures_per_pass > 1 else np.zeros(1)
    ys = (np.arange(d.passes) - (d.passes - 1) / 2) * d.cross_track_km
    X = np.tile(d.altitude_km * np.tan(pitch), d.passes)
    Y = np.repeat(ys, d.exposures_per_pass)
    st = np.stack([X, Y, np.full(X.size, d.altitude_km)], -1)
    kappa = np.radians(d.kappa_step_deg) * np.arange(X.size)
    T = looking_at(st, np.zeros((X.size, 3)), kappa)
    from pipeline.bundle.rotation import angles_of
    return np.c_[angles_of(T), st]


def project(inner, ext, pts, photo, point, limit_mm=None):
    """Measured readings (mm) of exact geometry: ideal projection, then distortion (inverse of eq. 1)."""
    T = orientation(ext[photo, 0], ext[photo, 1], ext[photo, 2])
    U = np.einsum("nij,nj->ni", T, pts[point] - ext[photo, 3:])
    ideal = -inner[2] * U[:, :2] / U[:, 2:3]
    limit = 10 * inner[2] if limit_mm is None else limit_mm
    far = ~(np.abs(ideal).max(1) < limit)              # far outside the format: not distorted
    ideal[far] = np.nan
    dist = Distortion(*inner[3:8])
    with np.errstate(invalid="ignore"):
        x, y = dist.distort(ideal[:, 0], ideal[:, 1], iterations=30)
    return np.stack([x + inner[0], y + inner[1]], -1), U[:, 2]


def build_block(d, rng):
    """A block of the design with exact readings (a :class:`~.block.Block`) and the true inner cone."""
    inner = d.truth()
    ext = stations(d)
    m = ext.shape[0]
    w, h = d.format_mm[0] / 2, d.format_mm[1] / 2
    pts_all = []
    need = d.count
    for _ in range(50):                  # rounds of candidate points (vectorised within a round)
        k = max(need, 1) * 3
        j = rng.integers(0, m, k)
        xy = np.stack([rng.uniform(-w, w, k), rng.uniform(-h, h, k)], -1) * 0.98
        T = orientation(ext[j, 0], ext[j, 1], ext[j, 2])
        ray = np.einsum("nji,nj->ni", T, np.c_[xy, np.full(k, -inner[2])])
        hgt = rng.uniform(-d.relief_km / 2, d.relief_km / 2, k)
        t = (hgt - ext[j, 5]) / ray[:, 2]
        cand = ext[j, 3:] + t[:, None] * ray
        seen = _visible(inner, ext, cand, w, h).sum(1)
        pts_all.append(cand[seen >= 2])
        if sum(len(p) for p in pts_all) >= d.count:
            break
        need = d.count - sum(len(p) for p in pts_all)
    pts = np.concatenate(pts_all)[: d.count]
    vis = _visible(inner, ext, pts, w, h)
    point, photo = np.nonzero(vis)
    xy, _ = project(inner, ext, pts, photo, point)
    b = Block(photo, point, xy, np.full(photo.size, d.sigma_image_um * 1e-3), inner, ext, pts,
              inner_free=free_set(list(d.free)),
              photo_ids=[f"P{k // d.exposures_per_pass + 1}E{k % d.exposures_per_pass + 1}" for k in range(m)],
              point_ids=[f"Q{i + 1}" for i in range(len(pts))])
    return b


def _visible(inner, ext, pts, w, h):
    """(n_points, m) bool: in front of the camera and inside the format."""
    n, m = len(pts), len(ext)
    photo = np.tile(np.arange(m), n)
    point = np.repeat(np.arange(n), m)
    xy, uz = project(inner, ext, pts, photo, point, 1.5 * max(w, h))
    with np.errstate(invalid="ignore"):
        ok = (uz < 0) & (np.abs(xy[:, 0]) <= w) & (np.abs(xy[:, 1]) <= h)
    return ok.reshape(n, m)


def precision(d, block=None):
    """σ (µm) of the design's quantities, the weak parameters, and the adjustment of the exact block.

    The exact readings give σ₀ = 0; the a-priori covariance is the cofactor matrix Q of the reduced
    system built with the readings' σ (σ₀ = 1), Kenefick's "posteriori standard deviations" of a
    simulation. A quantity resting on a weak parameter (``res.weak``, :func:`weak_quantities`)
    keeps its σ; None only for one whose parameters are all fixed.
    """
    if block is None:
        block = build_block(d, np.random.default_rng(d.seed))
    res = adjust(block, Options(datum=d.datum, max_iterations=0))
    Q = res.inner_cofactor
    s = design_sigmas_um(block.inner, Q, d.balance_radius_mm, d.corner_mm)
    # a quantity resting on a weak parameter keeps its σ — what a designer asks is how well it would
    # be determined, and a weak one's answer is "badly", in numbers — and is named in res.weak
    sig = {k: float(s[k]) for k in KEYS}
    for k in KEYS:                         # a quantity whose parameters are all fixed is not recovered
        if not any(block.inner_free[INNER.index(p)] for p in DEPENDS[k]):
            sig[k] = None
    return sig, res, block


#: the inner-cone parameters each quantity of the design rests on
DEPENDS = {"xp": {"xp"}, "yp": {"yp"}, "c_balanced": {"c", "k1", "k2", "k3"},
           "delta_balanced_corner": {"c", "k1", "k2", "k3"}, "P_corner": {"p1", "p2"}}


def weak_quantities(res):
    """The design's quantities resting on a weak parameter: {quantity: [its weak parameters]}."""
    weak = set(res.weak)
    return {k: sorted(DEPENDS[k] & weak) for k in KEYS if DEPENDS[k] & weak}


def weak_parameters(res):
    """Each weak parameter's multiple correlation and σ (µm; σ₀ = 1): {"xp": {"R": …, "sigma_um": …}}."""
    sd = np.sqrt(np.maximum(np.diag(res.inner_cofactor), 0.0)) * 1e3
    R = getattr(res, "inner_multiple_correlation", {})
    return {n: {"R": R.get(n), "sigma_um": float(sd[INNER.index(n)])} for n in res.weak}


def monte_carlo(d, trials, seed, block=None, model="forward"):
    """Adjust the design's block ``trials`` times with fresh N(0, σ²) reading noise.

    The adjustment starts from the truth perturbed (exposures by 1 mrad and 100 m, points by 100 m,
    c by 0.5 %) and runs to convergence; returns the scatter (µm) of the quantities of
    :func:`precision`, the per-parameter scatter and mean error of the inner cone, and the trials'
    estimates. ``model`` is the observation equations' form (:class:`~.solver.Options`); with
    ``"kenefick"`` the bias of eq. 1 at measured coordinates shows in ``bias_um``.
    """
    rng = np.random.default_rng(seed)
    if block is None:
        block = build_block(d, np.random.default_rng(d.seed))
    truth = block.inner.copy()
    sig = block.sigma_mm
    est = np.empty((trials, 8))
    vals = {k: [] for k in ("xp", "yp", "c_balanced", "delta_balanced_corner")}
    ps = []
    for t in range(trials):                 # one adjustment per trial (the trials are the Monte Carlo)
        noisy = block.xy_mm + rng.normal(0, 1, block.xy_mm.shape) * sig[:, None]
        start = block.copy(xy_mm=noisy)
        start.exterior[:, :3] += rng.normal(0, 1e-3, start.exterior[:, :3].shape)
        start.exterior[:, 3:] += rng.normal(0, 0.1, start.exterior[:, 3:].shape)
        start.points += rng.normal(0, 0.1, start.points.shape)
        start.inner[2] *= 1.0 + 0.005 * rng.standard_normal()
        res = adjust(start, Options(datum=d.datum, model=model))
        est[t] = res.block.inner
        v = design_values_mm(res.block.inner, d.balance_radius_mm, d.corner_mm)
        for k in vals:
            vals[k].append(v[k])
        ps.append(v["p"])
    vals = {k: np.asarray(v) for k, v in vals.items()}
    ps = np.asarray(ps)
    scatter = {k: float(np.std(v, ddof=1)) * 1e3 for k, v in vals.items()}
    Cp = np.cov(ps.T)
    scatter["P_corner"] = float(np.sqrt(max(np.linalg.eigvalsh(Cp)[-1], 0))) * d.corner_mm ** 2 * 1e3
    tv = design_values_mm(truth, d.balance_radius_mm, d.corner_mm)
    bias = {k: float(np.mean(vals[k]) - tv[k]) * 1e3 for k in vals}
    return {"trials": trials, "scatter_um": scatter, "bias_um": bias,
            "inner_scatter": dict(zip(INNER, np.std(est, 0, ddof=1).tolist())),
            "inner_mean_error": dict(zip(INNER, (est.mean(0) - truth).tolist())), "estimates": est}
