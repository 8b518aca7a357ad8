"""The features' closure: every reading tested by forward intersection of its feature (χ²₂ at a
significance α), the blunder screen built on it, and the readings' error model fitted to it."""
import logging
import math

import numpy as np

from pipeline.geometry.site_geometry import intersect_many, photo_corrections
from pipeline.measuring.options import MATCH_FLOOR_PX, SCREEN_ALPHA

log = logging.getLogger("lunarshape.measure")


def closure(geom, features, min_photos=3):
    """Forward intersection of every feature on ≥ ``min_photos`` photographs, and the 2-D test
    statistic of each accepted reading, with a correction per photograph solved alongside.

    What the attitude and the station get wrong is nearly common to all features of a photograph
    (a truncated exposure time moves a station up to 95 m along the track; a start attitude 0.03 rad
    off turns and tilts the whole bundle of rays); it is a base error for the reduction (Jones 1969,
    step 6), not a bad reading. Each photograph's small rotation and time correction (its station
    moved along its velocity: a shift of the image with a parallax that follows each feature's
    height, held to its a-priori size) are therefore solved with the ground points
    (:func:`pipeline.geometry.site_geometry.photo_corrections`, robust); then every feature is
    intersected with the corrected geometry and its readings tested. Sets ``f.X_km`` and each
    reading's ``test`` and ``residual_mm``; returns [(feature, photo ids, statistics, residuals
    (mm), redundancy numbers)].
    """
    return _closure(geom, features, min_photos)[1]


def _closure(geom, features, min_photos):
    """:func:`closure`, also returning the corrected geometry."""
    feats = [f for f in features if len(f.accepted()) >= min_photos]
    if not feats:
        return geom, []
    pids, fidx, ab, cov = [], [], [], []
    for i, f in enumerate(feats):
        for p, r in f.accepted().items():
            pids.append(p)
            fidx.append(i)
            ab.append(r.ab_mm)
            cov.append(r.cov_mm)
    X0 = np.array([f.X_km for f in feats], float)
    dt, rot, X = photo_corrections(geom, pids, fidx, np.array(ab), np.array(cov), X0)
    for f, Xf in zip(feats, X):
        f.X_km = Xf
    geom = geom.corrected(dt, rot)
    return geom, _test(geom, feats)


def _test(geom, feats):
    """Intersect each feature with the (corrected) geometry and test its readings (see :func:`closure`),
    all features at once (:func:`~pipeline.geometry.site_geometry.intersect_many`)."""
    if not feats:
        return []
    accs = [f.accepted() for f in feats]
    pss = [list(a) for a in accs]
    pids = [p for ps in pss for p in ps]
    fidx = np.repeat(np.arange(len(feats)), [len(ps) for ps in pss])
    ab = np.array([a[p].ab_mm for a, ps in zip(accs, pss) for p in ps])
    cov = np.array([a[p].cov_mm for a, ps in zip(accs, pss) for p in ps])
    X, v, T, red, ok = intersect_many(geom, pids, fidx, ab, cov, np.array([f.X_km for f in feats], float))
    out = []
    ends = np.cumsum([len(ps) for ps in pss])
    for i, (f, ps) in enumerate(zip(feats, pss)):
        if not ok[i]:
            continue
        sl = slice(ends[i] - len(ps), ends[i])
        f.X_km = X[i]
        tests = [float(np.nan_to_num(t, nan=0.0)) for t in T[sl]]
        for p, t, vi in zip(ps, tests, v[sl]):
            f.readings[p].test, f.readings[p].residual_mm = t, vi
        out.append((f, ps, tests, v[sl], red[sl]))
    return out


def chi2_2_bound(alpha):
    """The value a χ²₂ variate exceeds with probability ``alpha``: −2 ln α (its survival
    function is exp(−x/2)); 13.82 at 0.1 %, 9.21 at 1 %."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"a significance level is in (0, 1), not {alpha!r}")
    return -2.0 * math.log(alpha)


def screen(geom, features, robust, pass_no, min_photos=3, resolve_fraction=0.02, alpha=SCREEN_ALPHA):
    """Reject readings by forward intersection, worst first, over features on ≥ ``min_photos`` photographs.

    Each feature's accepted readings are intersected and tested (:func:`closure`); the reading
    with the largest 2-D statistic is rejected when it exceeds the χ²₂ bound at ``alpha``
    (:data:`SCREEN_ALPHA`; times the median statistic / its expectation when ``robust``, for a
    start attitude that may be wrong), and the feature is intersected again (data snooping,
    Baarda 1968). The reference reading defines the feature and is never rejected. Readings get
    ``test`` (the statistic) and, when rejected, ``status`` and ``reason``.
    The photographs' corrections are solved again once the readings rejected since their last
    solution exceed ``resolve_fraction`` of all; until then only the features that lost a reading
    are intersected again (a few blunders barely move a photograph's correction, which rests on
    all of its readings).
    """
    bound = chi2_2_bound(alpha)
    geom_c, res = _closure(geom, features, min_photos)
    n_all = sum(len(ps) for _, ps, *_ in res)
    since = 0
    # one reading per feature per round, until none is rejected: a feature carried to the wrong
    # crater on many photographs (a look-alike pair) loses them one by one — a fixed number of
    # rounds would leave the rest accepted (IP-9.2: features on up to 14 photographs)
    latest = {id(item[0]): item for item in res}
    for _ in range(max((len(f.readings) for f in features), default=0)):
        stats = [t for _, _, ts, _, _ in latest.values() for t in ts]
        if not stats:
            return
        scale = max(1.0, float(np.median(stats)) / 1.386) if robust else 1.0
        changed = []
        for f, pids, *_ in latest.values():
            cand = [(f.readings[p].test, p) for p in pids if f.readings[p].status == "accepted"
                    and p != f.ref_photo and np.isfinite(f.readings[p].test)]
            if not cand:
                continue
            t, p = max(cand)
            if t > bound * scale:
                r = f.readings[p]
                r.status, r.pass_no = "rejected", pass_no
                r.reason = (f"forward intersection: residual statistic {t:.1f} > {bound * scale:.1f} "
                            f"(χ²₂ {alpha * 100:g} %{f', × {scale:.1f} robust scale' if scale > 1 else ''}) over "
                            f"{len(pids)} photographs")
                changed.append(f)
        if not changed:
            return
        since += len(changed)
        if since > resolve_fraction * n_all:
            geom_c, res = _closure(geom, features, min_photos)
            latest = {id(item[0]): item for item in res}
            since = 0
        else:
            for f in changed:
                latest.pop(id(f), None)
            res = _test(geom_c, [f for f in changed if len(f.accepted()) >= min_photos])
            latest.update({id(item[0]): item for item in res})


def matching_noise(me, features, min_photos=3, bins=6, rounds=2):
    """The matching's error model from the features' closure: σ² = k·σ²_LSM + σ²_floor (+ film).

    Gruen's covariance σ0²·N⁻¹ (scaled by the residuals' correlation area) follows the texture of
    the window, but the real error has also a part no window shows — the relief and lighting that
    differ between two views, the resampling. With the solved attitude, each accepted reading's
    closure residual (:func:`closure`, photograph offsets removed) has E|v|² = 2·r·σ² (r its
    redundancy). The readings are binned by their LSM variance; in each bin the robust variance
    median(``|v|²/r``)/1.386 less the film's part is fitted, non-negatively, by k·σ²_LSM + σ²_floor
    (a MINQUE-like variance component estimate, Förstner 1979). Two rounds, since the weights
    change the redundancies. Sets ``me.noise`` = (k, σ²_floor mm²); returns (k, σ_floor in px).
    """
    from scipy.optimize import nnls
    floor_px = me.opt.floor_px if me.opt.floor_px is not None else me.opt.px(me.s, MATCH_FLOOR_PX, 0.0)
    floor2_min = (floor_px * me.px_mm) ** 2
    for _ in range(rounds):
        items, y = [], []
        for f, pids, _, v, red in closure(me.geom, features, min_photos):
            for p, vi, ri in zip(pids, v, red):
                r = f.readings[p]
                if p == f.ref_photo or ri < 0.2 or r.cov_match_px is None:
                    continue
                items.append((p, r.framelet, r.uv_px, r.cov_match_px))
                y.append(float(vi @ vi) / ri)
        if len(items) < 20 * bins:        # too few to fit: the a-priori floor alone
            me.set_noise(me.noise[0], max(me.noise[1], floor2_min), features)
            break
        _, Cm, Cf = me.reading_parts(items)
        x, film = (0.5 * np.trace(C, axis1=1, axis2=2) for C in (Cm, Cf))
        y = np.array(y)
        edges = np.quantile(x, np.linspace(0, 1, bins + 1))
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
        xb = np.array([np.median(x[idx == b]) for b in range(bins)])
        yb = np.array([np.median(y[idx == b]) / 1.386 - np.median(film[idx == b]) for b in range(bins)])
        (k, floor2), _ = nnls(np.stack([xb, np.ones(bins)], 1), yb)
        log.debug("error model bins: σ²_LSM %s, closure σ² %s (mm²)", np.array2string(xb, precision=3), np.array2string(yb, precision=3))
        # never below Gruen's own, nor below the floor the closure cannot see (MATCH_FLOOR_PX)
        me.set_noise(max(float(k), 1.0), max(float(floor2), floor2_min), features)
    return me.noise[0], np.sqrt(me.noise[1]) / me.px_mm
