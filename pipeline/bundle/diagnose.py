"""Weak geometry diagnosed from the reduced system (Kenefick 1971 §2.3), not printed as numbers.

For each carried inner-cone parameter i the multiple correlation with the exterior elements and
the points (the projective compensation of Kenefick §2.3) is

    R_i = √(1 − S_ii / N_ii),

N_ii the diagonal of the unreduced normal matrix (the information on i were every exposure and
point known) and S_ii the diagonal of the inner cone's system after exposures and points are
eliminated, S = (Q_inner)⁻¹ (what is left of it). The correlations of the inner-cone parameters
among themselves (k₁, k₂, k₃ are always correlated above 0.99: they are terms of one polynomial)
do not enter. A parameter with R_i above :data:`WEAK_CORRELATION` (0.99999: less than 0.002 %
of its information survives the compensation; the Apollo 14 c of Kenefick's Table 1, recovered
to ±2 mm, has 0.99990 in our simulation of that geometry, its x_p and y_p 0.99999998) is *weak*:
it is named with its multiple correlation, its σ is still reported (large: what a designer asks is
how badly it would be determined), and the user is told what the geometry lacks — the projective compensations of Kenefick eqs. 9–13:

- x_p, y_p with the station's X^c, Y^c for near-vertical photographs (eqs. 10–11) and with the
  attitude φ, ω when every frame has the same κ (eqs. 12–13), worst for narrow fields;
- c with the stations' Z^c (the flying height) unless the photographs converge;
- the radial terms with each other and with c; the decentering terms with x_p, y_p.

Pairs of inner-cone parameters correlated above 0.999, and (for a block factored densely) the
exterior elements each weak parameter is most correlated with, are named too. A singular system
is explained by its null vectors (:func:`diagnose_singular`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.3, eqs. 9–13.
"""
import numpy as np

from pipeline.bundle.collinearity import EXTERIOR, INNER

WEAK_CORRELATION = 0.99999

ADVICE = {
    "xp": "x_p compensates the exposures' attitude (φ) and station (X^c) (Kenefick eqs. 9–13): expose the "
          "frames at different κ (rotate the camera about its axis, e.g. 90° steps), converge them, use a "
          "wider field, or constrain the attitude (stellar camera) — else fix x_p",
    "yp": "y_p compensates the exposures' attitude (ω) and station (Y^c) (Kenefick eqs. 9–13): expose the "
          "frames at different κ, converge them, use a wider field, or constrain the attitude — else fix y_p",
    "c": "c compensates the stations' heights Z^c (Kenefick §2.3): converge the photographs, photograph more "
         "relief, or constrain the stations (orbit, altimeter) — else fix c",
    "k1": "k₁ is not separable from c and the other radial terms: spread the points to the edge of the format, "
          "or carry fewer radial terms",
    "k2": "k₂ is not separable from k₁ and k₃: carry fewer radial terms (fix k₂ = 0) or spread the points to "
          "the corners",
    "k3": "k₃ is not separable from k₁ and k₂: carry fewer radial terms (fix k₃ = 0)",
    "p1": "p₁ compensates x_p: recover x_p first (κ steps, convergence) or fix the decentering terms",
    "p2": "p₂ compensates y_p: recover y_p first (κ steps, convergence) or fix the decentering terms",
}


def multiple_correlation(n_ii, Q):
    """R_i = √(1 − S_ii/N_ii), S = Q⁻¹ (the free inner-cone block); 1 where Q is not invertible."""
    try:
        s_ii = np.diag(np.linalg.inv(Q))
    except np.linalg.LinAlgError:
        return np.ones(len(n_ii))
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = 1.0 - s_ii / np.asarray(n_ii)
    return np.sqrt(np.clip(np.where(np.isfinite(r2), r2, 1.0), 0.0, 1.0))


def diagnose_weak(res, pb):
    """Weak inner-cone parameters of an adjusted block: a list of dicts, and ``res.weak`` set to their names."""
    block = res.block
    Q = res.inner_cofactor
    n = res.reduced.diag_full[:8]
    free = np.flatnonzero(block.inner_free)
    R = multiple_correlation(n[free], Q[np.ix_(free, free)])
    out, weak = [], []
    sd = np.sqrt(np.maximum(np.diag(Q), 1e-300))
    corr = Q / np.outer(sd, sd)
    A = res.factor.dense_scaled()
    full = None
    if A is not None and A.shape[0] <= 3000:
        full = np.linalg.inv(A)                     # small blocks only (order ≤ 3000): the whole inverse
    for i, r in zip(free, R):
        if r <= WEAK_CORRELATION:
            continue
        name = INNER[i]
        weak.append(name)
        pairs = [f"{INNER[k]} ({corr[i, k]:+.4f})" for k in free if k != i and abs(corr[i, k]) > WEAK_CORRELATION]
        d = {"parameter": name, "multiple_correlation": float(r), "correlated_inner": pairs,
             "advice": ADVICE[name]}
        if full is not None:
            s = np.sqrt(np.diag(full))
            c = full[i, 8:] / (s[i] * s[8:])
            top = np.argsort(-np.abs(c))[:3]
            d["correlated_exterior"] = [f"{block.photo_ids[k // 6]} {EXTERIOR[k % 6]} ({c[k]:+.4f})" for k in top
                                        if abs(c[k]) > 0.5]
        out.append(d)
    res.weak = weak
    res.weak_details = out
    res.inner_multiple_correlation = {INNER[i]: float(r) for i, r in zip(free, R)}
    return [f"weak: {d['parameter']} (multiple correlation {d['multiple_correlation']:.6f} with the "
            f"exposures and points) — {d['advice']}" for d in out]


def diagnose_singular(red, err, block, names):
    """A sentence naming the parameters of the null space of a singular reduced system."""
    S = red.S.toarray() if hasattr(red.S, "toarray") else np.asarray(red.S)
    d = np.diag(S).copy()
    zero = np.flatnonzero(~(d > 0))
    if zero.size:
        return (f"the normal equations are singular: {', '.join(names[i] for i in zero[:6])} "
                "have no information (no reading depends on them); fix them or add readings")
    if S.shape[0] > 3000:
        i = err.index
        return (f"the normal equations are singular at {names[i] if 0 <= i < len(names) else 'an unknown parameter'}: "
                "the geometry or the datum does not fix it; fix or constrain it, or choose datum 'minimal'")
    s = 1.0 / np.sqrt(d)
    A = S * s[:, None] * s[None, :]
    w, v = np.linalg.eigh(A)
    null = v[:, w < 1e-10 * w.max()]
    if null.shape[1] == 0:
        null = v[:, :1]
    parts = []
    for k in range(min(null.shape[1], 3)):
        top = np.argsort(-np.abs(null[:, k]))[:4]
        parts.append(" + ".join(f"{null[t, k]:+.2f}·{names[t]}" for t in top))
    exterior_share = float(np.sum(null[8:] ** 2) / max(np.sum(null ** 2), 1e-300))
    kind = ("the datum is not fixed (the block can move as a whole): fix an exposure and a scale "
            "(datum 'minimal'), choose 'inner', or observe exposures or points a priori"
            if exterior_share > 0.9 and null.shape[1] >= 1 else
            "these parameters cannot be separated by this geometry: fix one of each group or improve the "
            "geometry (convergence, κ steps, wider field)")
    return (f"the normal equations are singular ({null.shape[1]} null direction(s); smallest pivot at "
            f"{names[err.index] if 0 <= err.index < len(names) else '?'}): {'; '.join(parts)} — {kind}")
