"""Exposure times on one camera cycle, bounded by their truncation: the posterior of the cycle.

Where a camera exposes a sequence on a fixed cycle, a constant interval (the project's simulation
does; a site declares it with ``[timing] constant_cycle = true``, since neither Jones nor Table I
says how Lunar Orbiter I's exposures were spaced), the k-th exposure happened at

    τ_k = τ₀ + τ₁ k,           k = 0, 1, … (the exposure's place in the sequence),

and a time recorded truncated to a step Δ (Jones 1969, "Timing": 0.1 s) says r_k ≤ τ_k < r_k + Δ.
Those 2N half-planes bound a convex polygon in (τ₀, τ₁); with a flat prior on the phase and the
interval the posterior is uniform over it (:func:`cycle_posterior`: its centroid and covariance,
exact for the polygon). Treated instead as N independent errors of σ Δ/√12 each (Jones' +Δ/2),
the slope of the errors along a sequence is understated where the interval is near a multiple of
Δ: the errors then step by a near-constant amount from one photograph to the next, a ramp along
the sequence, and the bases' scale is wrong by that ramp (measured on IP-7, interval 3.1955 s:
site means at 2.46 σ RMS over eight seeds with independent errors, 1.29 with the polygon).

Units: s. The polygon is computed about (r₀, the median recorded interval) to keep it well scaled.

References
----------
Jones 1969, "Accuracy of Analysis" (times truncated to 0.1 s; 0.05 s added to each).
Light 1972b, eq. 5c (stations on the orbit at their times; a clock bias and rate per pass).
"""
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

#: a cycle is refused where the polygon's inscribed radius is below this (s): the recorded times
#: are then not those of one constant interval (or only just, by rounding)
MIN_INSCRIBED_S = 1e-9


@dataclass
class CyclePosterior:
    """The cycle τ_k = τ₀ + τ₁ k of one sequence given its truncated times."""

    index: np.ndarray           # k of each exposure
    tau0_s: float               # centroid of the polygon
    tau1_s: float
    covariance_s2: np.ndarray   # (2, 2) of (τ₀, τ₁), uniform over the polygon
    vertices_s: np.ndarray      # (m, 2) the polygon, (τ₀, τ₁)

    @property
    def times_s(self):
        """The exposures' times at the centroid, τ₀ + τ₁ k."""
        return self.tau0_s + self.tau1_s * self.index

    def bias_rate_covariance(self, epoch_s):
        """The covariance (2, 2) of a pass's clock bias β and rate ρ (:mod:`.orbitbound`: τ = t + β +
        ρ (t − t₀)) about the centroid's times t̂ = τ₀ + τ₁ k: τ − t̂ = δτ₀ + δτ₁ k = β + ρ (t̂ − t₀),
        so ρ = δτ₁/τ₁ and β = δτ₀ − ρ (τ₀ − t₀)."""
        J = np.array([[1.0, -(self.tau0_s - epoch_s) / self.tau1_s], [0.0, 1.0 / self.tau1_s]])
        return J @ self.covariance_s2 @ J.T


def _moments(V):
    """Area, centroid and covariance (second central moments) of a convex polygon, vertices in order."""
    c = V.mean(axis=0)
    P, Q = V - c, np.roll(V, -1, axis=0) - c
    a = 0.5 * np.abs(P[:, 0] * Q[:, 1] - P[:, 1] * Q[:, 0])       # triangle (c, p, q) areas
    area = a.sum()
    m1 = (a[:, None] * (P + Q)).sum(axis=0) / 3.0
    S = P + Q
    m2 = np.einsum("n,ni,nj->ij", a, P, P) + np.einsum("n,ni,nj->ij", a, Q, Q) + np.einsum("n,ni,nj->ij", a, S, S)
    mu = m1 / area
    return area, c + mu, m2 / (12.0 * area) - np.outer(mu, mu)


def cycle_posterior(recorded_s, truncation_s):
    """The posterior of the cycle (τ₀, τ₁) of exposures recorded truncated to ``truncation_s``.

    Parameters
    ----------
    recorded_s : array_like (n,), n ≥ 2
        Recorded times of one sequence's exposures, in its order; an exposure missing between two
        others is allowed (its place k is the recorded gap over the median interval, rounded).
    truncation_s : float
        Δ > 0: each true time lies in [r, r + Δ).

    Returns
    -------
    :class:`CyclePosterior`, or None where no constant interval fits every bound (the times are
    not those of one cycle) — the caller then treats the errors as independent.
    """
    r = np.asarray(recorded_s, float)
    D = float(truncation_s)
    if r.ndim != 1 or r.size < 2 or not D > 0 or not np.all(np.isfinite(r)):
        raise ValueError("expected at least two finite recorded times and a truncation step > 0")
    steps = np.diff(r)
    if np.any(steps <= 0):
        return None
    dt = float(np.median(steps))
    k = np.round((r - r[0]) / dt)
    # x = (τ₀ − r₀, τ₁ − dt); the bounds as A x + b ≤ 0
    c = r - r[0] - dt * k
    H = np.r_[np.c_[-np.ones_like(k), -k, c], np.c_[np.ones_like(k), k, -c - D]]
    norm = np.linalg.norm(H[:, :2], axis=1)
    lp = linprog([0.0, 0.0, -1.0], A_ub=np.c_[H[:, :2], norm], b_ub=-H[:, 2],
                 bounds=[(None, None), (None, None), (0.0, None)])   # the Chebyshev centre
    if lp.status != 0 or lp.x[2] < MIN_INSCRIBED_S:
        return None
    pts = HalfspaceIntersection(H, lp.x[:2]).intersections
    V = pts[ConvexHull(pts).vertices]
    _, centre, cov = _moments(V)
    return CyclePosterior(k.astype(np.int64), r[0] + centre[0], dt + centre[1], cov, V + [r[0], dt])
