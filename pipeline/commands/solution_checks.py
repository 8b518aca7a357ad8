"""When a bundle adjustment's solution is published: one rule for ``calibrate``, ``adjust BLOCK`` and
``adjust SITE``.

A solution is refused (:class:`~pipeline.errors.SolutionError`, exit 2, nothing written) when

* it did not converge;
* σ₀ > :data:`MAX_SIGMA0`: the residuals are more than twice the σ the files state — a blunder, a
  wrong unit or sign convention, or σ far too small. A blunder in an a-priori observation (a control
  point 170 km off trusted to 1 mm: σ₀ 604; two altimeter distances from one station: σ₀ 6.0; an
  exposure time 1 s late: σ₀ 3.35, issue 28) is otherwise absorbed by the adjustment, which moves
  the stations and points to meet it;
* without ``--robust``, one observation's normalised residual exceeds :data:`BLUNDER_SIGMA` although
  σ₀ passed (one blunder among thousands of good readings barely moves σ₀: a 1.65 km distance
  blunder at ±2 m left it at 1.6).

Every refusal names the largest normalised residuals of each kind of observation, with file and
line where known, and says how to find the blunder: ``--robust snooping`` tests each reading and each
a-priori observation (Baarda's w-test at α₀ = 0.001) and rejects, names and reports those that fail.

References
----------
Baarda, W. (1968), A testing procedure for use in geodetic networks, §2 (the global test, the w-test).
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2 (σ₀ of a self-calibrating adjustment).
"""
import numpy as np

from pipeline.errors import SolutionError

#: σ₀ above which a solution is refused: its residuals are more than twice their stated σ
MAX_SIGMA0 = 2.0
#: a residual this many of its σ refuses a solution adjusted without --robust: Gaussian errors reach
#: it with probability e^(−18) ≈ 1.5e-8 per reading (its two coordinates), 2e-9 per distance
BLUNDER_SIGMA = 6.0


def worst_observations(res, n=3):
    """The largest normalised residuals of each kind of observation — readings, altimeter distances,
    stellar attitudes, stations off their orbit, control points, a-priori exposures — as (residual /
    σ, text naming the file and line where known), largest first. Observations the adjustment
    rejected are left out."""
    from pipeline.bundle.orbitbound import range_rows
    from pipeline.bundle.stellar import stellar_rows
    b, o = res.block, res.original

    def at(lines, k):
        return "" if lines is None else f":{int(lines[k])}"
    out = []                                                     # (normalised residual, text)
    e = np.where(res.used, np.hypot(res.residuals_mm[:, 0], res.residuals_mm[:, 1]) / o.sigma_mm, 0.0)
    out += [(e[k], f"measurements.csv{at(o.line, k)} ({o.point_ids[o.point[k]]} on {o.photo_ids[o.photo[k]]})")
            for k in np.argsort(-e)[:n]]
    if b.ranges is not None:
        F = np.abs(range_rows(b.ranges, b.exterior, b.points)[0][:, 0])
        if res.ranges_used is not None:
            F = np.where(res.ranges_used, F, 0.0)
        out += [(F[k], f"ranges.csv{at(b.ranges.line, k)} ({b.photo_ids[b.ranges.photo[k]]})")
                for k in np.argsort(-F)[:n]]
    for g in b.stellar_groups():
        F = np.linalg.norm(stellar_rows(g, b.exterior, g.calibration)[0], axis=1)
        out += [(F[k], f"stellar.csv{at(g.line, k)} ({b.photo_ids[g.photos[k]]})") for k in np.argsort(-F)[:n]]
    for ps in b.passes:
        X, _, _ = ps.stations()
        L = np.linalg.cholesky(np.linalg.inv(ps.station_cov_km2))
        F = np.linalg.norm(np.einsum("nba,nb->na", L, b.exterior[ps.photos, 3:] - X), axis=1)
        k = int(np.argmax(F))
        out.append((F[k], f"the station of {b.photo_ids[ps.photos[k]]} off pass {ps.name}'s orbit (its time_s in "
                          "photos.csv?)"))
    out += [(s, f"points.csv (control point {b.point_ids[k]})")
            for s, k in _prior_scores(b.point_prior, b.points, n)]
    out += [(s, f"photos.csv (the a-priori exterior of {b.photo_ids[k]})")
            for s, k in _prior_scores(b.exterior_prior, b.exterior, n)]
    return [(float(score), f"{text} {score:.1f}σ") for score, text in sorted(out, key=lambda x: -x[0])[:2 * n]]


def _prior_scores(prior, values, n):
    """(√(dᵀ W d), index) of the ``n`` a-priori observations farthest from ``values`` in their weight."""
    if prior is None:
        return []
    d = np.asarray(values, float) - np.asarray(prior.value, float)
    W = np.broadcast_to(np.asarray(prior.weight, float), d.shape + d.shape[-1:])
    s = np.sqrt(np.maximum(np.einsum("na,nab,nb->n", d, W, d), 0.0))
    s[~np.isfinite(s)] = 0.0
    return [(s[k], int(k)) for k in np.argsort(-s)[:n] if s[k] > 0]


def check_solution(res, where, robust, what="the adjustment"):
    """Refuse ``res`` (:class:`~pipeline.bundle.solver.Result`) as the module docstring says, naming
    ``where`` (the directory of the user's files); else return its worst observations
    (:func:`worst_observations`) for the notes."""
    scored = worst_observations(res)
    worst = "; ".join(t for _, t in scored)
    hint = ("; adjust again with --robust snooping to test every reading and a-priori observation "
            "(w-test) and reject those that fail, or correct them" if robust is None else "")
    if not res.converged:
        raise SolutionError(where, f"{what} did not converge: " + "; ".join(res.diagnostics[-1:])
                            + "; largest normalised residuals: " + worst)
    if res.sigma0 > MAX_SIGMA0:
        raise SolutionError(where, f"σ₀ = {res.sigma0:.3g}: the observations' residuals are {res.sigma0:.3g}× "
                            "their stated σ — a blunder, a wrong unit or convention, or σ far too small; largest "
                            "normalised residuals: " + worst + hint)
    if robust is None and scored and scored[0][0] > BLUNDER_SIGMA:
        raise SolutionError(where, f"a residual of {scored[0][0]:.1f}σ although σ₀ is {res.sigma0:.2f}: a "
                            f"blunder (Gaussian errors reach {BLUNDER_SIGMA:g}σ once in 10⁸); largest normalised "
                            "residuals: " + worst + hint)
    return scored
