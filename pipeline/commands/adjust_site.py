"""``lunarshape adjust``: a Lunar Orbiter site by the bundle adjustment with its stations bound to
the orbit (Light 1972b), beside Jones' reduction of the same readings; and the simulated Apollo
15-like strip (``--simulate``).

    lunarshape adjust SITE_DIR --out DIR [--attitude sequence|photograph] [--robust huber|cauchy|snooping]
    lunarshape adjust --simulate apollo15-strip --out DIR

For a site: Jones' reduction runs first (its screening and its attitude and radii are the
bundle's start), then the block of :mod:`pipeline.bundle.siteblock` is adjusted. ``DIR`` holds the
bundle's set — ``features.csv``, ``summary.json`` (the keys ``reduce`` writes), ``attitude.json``
(the contract's form, with ``--attitude sequence``), ``adjustment.json`` (every photograph's
orientation and station, the passes' clock biases, σ₀, the iterations, rejected readings),
``screening.csv``, the contour chart (PNG, SVG, GeoTIFF), plots and ``report.html`` comparing both
reductions side by side — and ``DIR/jones/``, Jones' complete set of the same readings.

References
----------
Jones 1969 (the reduction and its Table I states); Light 1972b eq. 5c (stations on the orbit);
Kenefick, Gyer & Harp 1971 §2.2 (the bundle's reduced normal equations).
"""
import logging
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np
from pipeline.jones.attitude import Observations
from pipeline.geometry.camera import JONES_ANGLES
from pipeline.errors import SolutionError
from pipeline.moon import JONES_REFERENCE_SPHERE_KM
from pipeline.io.files import write_json
from pipeline.jones.radii import FeatureRadii
from pipeline.jones.procedure import ReduceOptions, radii_summary, reduce_site
from pipeline.commands.site_outputs import write_outputs, write_pictures, write_tables


log = logging.getLogger("lunarshape.adjust")


@dataclass
class AdjustOptions:
    per: str = "sequence"           # one attitude per sequence (as Jones) or per photograph
    robust: str = None              # None | "huber" | "cauchy" | "snooping" (solver.Options.robust)
    reference_km: float = JONES_REFERENCE_SPHERE_KM
    charts: bool = True
    progress: bool = True
    orbit_tolerance_km: float = 1.0
    timing: str = "auto"            # "auto" (the site's [timing] constant_cycle) | "independent" | "cycle"


@dataclass
class BundleReduction:
    """The bundle's result of a site in the shape the charts, plots and tables read."""

    site: object
    feature_ids: np.ndarray
    radii: FeatureRadii
    observations: Observations      # the readings used, distortion removed
    residual_mm: np.ndarray         # (n, 2) measured − predicted
    photo_ids: list
    sequences: list
    screened: list
    history: list
    document: dict = field(default_factory=dict)     # adjustment.json
    summary: dict = field(default_factory=dict)


def adjust_site_dir(site_dir, options=AdjustOptions()):
    """Jones' reduction and the bundle adjustment of one site directory; returns (bundle, jones).

    Raises :class:`InputError` for bad input and :class:`SolutionError` when either solution fails.
    """
    jones = reduce_site(site_dir, ReduceOptions(charts=options.charts, progress=options.progress,
                                                reference_km=options.reference_km,
                                                orbit_tolerance_km=options.orbit_tolerance_km))
    return bundle_of(jones, site_dir, options), jones


def timing_model(site, timing="auto"):
    """The bundle's time model for ``site``: ``timing``, or with "auto" "cycle" where the site
    declares its sequences exposed on one constant interval (``[timing] constant_cycle``)."""
    if timing == "auto":
        return "cycle" if site.constant_cycle else "independent"
    return timing


def site_block_of(jones, per="sequence", hold_roll=None, attitude_rad=None, roll_sigma_rad=None, timing="auto"):
    """The bundle block (:func:`pipeline.bundle.siteblock.site_block`) of the readings and features
    Jones' reduction kept, started from its attitude and radii.

    ``hold_roll`` (one bool per sequence) defaults to where Jones holds the roll (one sequence
    cannot observe it); ``attitude_rad`` (n_sequences, 3) replaces Jones' attitude as the start,
    and as the value of a held roll, held to ``roll_sigma_rad`` (default: held fast); ``timing``
    see :func:`timing_model`."""
    from pipeline.bundle.siteblock import site_block
    obs, rad = jones.observations, jones.radii
    row_of = -np.ones(int(obs.feature.max()) + 1, int)
    row_of[rad.feature] = np.arange(rad.feature.size)
    keep = row_of[obs.feature] >= 0
    return site_block(jones.site, jones.states, jones.M, obs.photo[keep], row_of[obs.feature[keep]],
                      obs.a_mm[keep], obs.b_mm[keep], obs.sigma_mm[keep],
                      jones.attitude.angles_rad if attitude_rad is None else attitude_rad, rad.xyz_km,
                      jones.photo_ids, jones.feature_ids[rad.feature], per=per,
                      hold_roll=~jones.attitude.solved[:, 2] if hold_roll is None else hold_roll,
                      line=jones.observation_line[keep], roll_sigma_rad=roll_sigma_rad,
                      timing=timing_model(jones.site, timing))


def bundle_of(jones, site_dir, options=AdjustOptions()):
    """The bundle adjustment of a site started from, and on the readings of, Jones' reduction."""
    from pipeline.bundle.siteblock import adjust_site, site_results
    fids = jones.feature_ids[jones.radii.feature]
    sb = site_block_of(jones, per=options.per, timing=options.timing)
    if (Path(site_dir) / "film_covariance.npz").exists():
        log.warning("%s: the bundle weights each reading by its own σ; the film reduction's correlations "
                    "within a photograph (film_covariance.npz), which Jones' reduction carries, are not carried",
                    jones.site.name)
    log.info("%s: bundle of %d photographs, %d features, %d readings; %d passes bound to the Table I states; "
             "attitude per %s; exposure times: %s", jones.site.name, sb.block.n_photos, sb.block.n_points,
             sb.block.n_obs, len(sb.block.passes), options.per, ", ".join(sorted(set(sb.timing))) or "none")
    try:
        res = adjust_site(sb, robust=options.robust)
    except SolutionError as e:                     # the solver names "block": here it is the site
        raise SolutionError(site_dir, f"the bundle adjustment: {e.message}") from None
    from pipeline.commands.solution_checks import check_solution
    check_solution(res, site_dir, options.robust, "the bundle adjustment")
    sr = site_results(sb, res)
    rolls_known = _sigma_site_rolls_known(jones, sb, sr, options)
    n = sr.radius_km.size
    radii = FeatureRadii(np.arange(n), sr.n_photos, sr.xyz_km, sr.lat_deg, sr.lon_deg, sr.radius_km,
                         sr.sigma_radius_m, np.full(n, np.nan), None, sr.sigma_site_mean_m, sr.sigma_own_m,
                         sr.common_m, sr.common_q)
    b = res.original
    used = res.used
    screened = list(jones.screened)
    for r in res.rejected:
        screened.append({"feature_id": r["point_id"], "photo_id": r["photo_id"], "line": r["line"],
                         "reason": f"rejected by the bundle adjustment ({r['reason']}): normalised residual "
                                   f"{r['normalised_residual']:.1f}" + ("" if r["w"] is None else f", w {r['w']:.2f}")})
    ob = Observations(b.point[used], b.photo[used], b.xy_mm[used, 0], b.xy_mm[used, 1], b.sigma_mm[used])
    red = BundleReduction(jones.site, fids, radii, ob, res.residuals_mm[used], list(jones.photo_ids),
                          list(jones.site.sequences), screened, res.history)
    red.document = _document(red, sb, res, sr)
    red.summary = _summary(red, jones, sb, res, sr)
    red.summary["sigma_site_mean_rolls_known_m"] = rolls_known
    if rolls_known is not None:
        log.info("%s: σ of the site mean %.1f m; %.1f m were the sequences' rolls known: the difference is "
                 "their solved rolls', which an attitude observation (a stellar camera) would reduce",
                 jones.site.name, sr.sigma_site_mean_m, rolls_known)
    log.info("%s: bundle σ₀ %.3f in %d iterations; mean radius %.4f km ± %.1f m (Jones %.4f km ± %.1f m)",
             jones.site.name, res.sigma0, len(res.history), red.summary["mean_radius_km"],
             red.summary["sigma_site_mean_m"], jones.summary["mean_radius_km"], jones.summary["sigma_site_mean_m"])
    return red


def _sigma_site_rolls_known(jones, sb, sr, options):
    """σ of the site mean (m) were the rolls the bundle solved known exactly, or None where it solved
    none (one sequence: held, as Jones): the block adjusted again (as robustly) with them held at
    the solution.

    On a side-lapping site the sequences' relative roll δ and the site's height trade off (δ moves
    the intersected heights by about H²/B·δ): the difference to ``sigma_site_mean_m`` is what an
    independent attitude observation (a stellar camera) could remove."""
    from pipeline.bundle.siteblock import adjust_site, site_results
    if sb.per != "sequence" or sb.held_roll.all():
        return None
    sb2 = site_block_of(jones, hold_roll=np.ones(len(sb.sequences), bool), attitude_rad=sr.angles_rad,
                        timing=options.timing)
    try:
        res = adjust_site(sb2, robust=options.robust)
    except SolutionError as e:
        res = None
        why = e.message
    if res is None or not res.converged:            # a diagnostic: the site's result stands without it
        log.warning("%s: the adjustment with the rolls held failed (%s): no sigma_site_mean_rolls_known_m",
                    jones.site.name, why if res is None else "did not converge")
        return None
    return float(site_results(sb2, res).sigma_site_mean_m)


def _ground_rms_m(res):
    """RMS of the readings' residuals at the ground (per coordinate): mm × range / focal."""
    b = res.block
    o = res.original
    used = res.used
    d = np.linalg.norm(b.points[o.point[used]] - b.exterior[o.photo[used], 3:], axis=1)
    g = res.residuals_mm[used] / b.inner[2] * d[:, None] * 1e3
    return float(np.sqrt(np.mean(g ** 2)))


def _summary(red, jones, sb, res, sr):
    r = red.radii
    n = r.radius_km.size
    bias = {s: float(v) for s, v in zip(sb.sequences, sr.time_bias_s)}
    seq_of = red.site.sequence_of
    return {
        "site": red.site.name,
        "method": "bundle",
        "attitude_per": sb.per,
        "n_features": int(n),
        "n_readings": int(res.used.sum()),
        # the collinearity equations, two per reading (reduce: Jones' condition equations)
        "n_condition_equations": int(2 * res.used.sum()),
        "iterations": len(res.history),
        "converged": bool(res.converged),
        "weighted_rms_m": _ground_rms_m(res),
        **radii_summary(r),
        # the clock bias of each pass (Jones' step 6 as a common correction of the sequence)
        "time_correction": True,
        "timing_model": {ps.name: m for ps, m in zip(sb.block.passes, sb.timing)},
        "time_shift_added_s": jones.time_shift_s,
        "time_corrections_s": {p: bias[seq_of[p]] for p in red.photo_ids},
        "max_distortion_correction_um": jones.summary["max_distortion_correction_um"],
        "n_screened": len(red.screened),
        "chi2_per_dof": float(res.sigma0 ** 2),
        "sigma0": float(res.sigma0),
        "redundancy": int(res.redundancy),
        "jones_mean_radius_km": jones.summary["mean_radius_km"],
        "jones_sigma_site_mean_m": jones.summary["sigma_site_mean_m"],
        "provenance": jones.summary["provenance"],
    }


def _document(red, sb, res, sr):
    """adjustment.json: the bundle's orientation, stations, passes, iterations and rejections."""
    from pipeline.commands.calibration_output import with_files
    b = res.block
    photos = {}
    for j, p in enumerate(red.photo_ids):
        sig = sr.sigma_exterior[j]
        st_sel = b.exterior[j, 3:] @ sb.frame
        photos[p] = {"phi_omega_kappa_local_rad": b.exterior[j, :3].tolist(),
                     "sigma_phi_omega_kappa_rad": sig[:3].tolist(),
                     "station_selenographic_km": st_sel.tolist(),
                     "sigma_station_local_m": (sig[3:] * 1e3).tolist()}
        if sb.per == "photograph":
            photos[p].update({f"{a}_rad": float(sr.angles_rad[j, k]) for k, a in enumerate(JONES_ANGLES)})
            photos[p].update({f"sigma_{a}_rad": float(sr.sigma_angles_rad[j, k]) for k, a in enumerate(JONES_ANGLES)})
    def rate(x):                                   # the clock rate is adjusted only on a camera cycle
        return None if np.isnan(x) else float(x)
    passes = [{"sequence": ps.name, "photos": [red.photo_ids[k] for k in ps.photos], "timing": sb.timing[n],
               "time_bias_s": float(sr.time_bias_s[i]), "sigma_time_bias_s": float(sr.sigma_time_bias_s[i]),
               "time_rate": rate(sr.time_rate[i]), "sigma_time_rate": rate(sr.sigma_time_rate[i]),
               "state_km_km_s": ps.value[:6].tolist()}
              for n, (i, ps) in enumerate(zip([sb.sequences.index(ps.name) for ps in b.passes], b.passes))]
    doc = {"site": red.site.name, "method": "bundle adjustment, stations bound to each sequence's orbit "
           "(Light 1972b eq. 5c), points free", "attitude_per": sb.per,
           "frame": {"name": "local level (east, north, up) about the Moon's centre",
                     "rows_selenographic": sb.frame.tolist()},
           "sigma0": float(res.sigma0), "redundancy": int(res.redundancy), "converged": bool(res.converged),
           "sigmas": "from the error model (the readings' stated σ), as Jones' reduction states them; "
                     "not scaled by sigma0",
           "iterations": res.history, "passes": passes, "photographs": photos,
           "rejected": with_files(res.rejected), "notes": list(res.diagnostics),
           "time_sigma_s": sb.time_sigma_s}
    if sb.per == "sequence":
        doc["sequences"] = _sequences(red, sr, sb.held_roll)
    return doc


def _sequences(red, sr, held_roll):
    """Swing, tilt, roll of each sequence in the contract's form of attitude.json (a roll held at
    Jones' 0 has no σ: null, and ``roll_held``)."""
    seqs = {}
    for i, name in enumerate(red.sequences):
        d = {f"{a}_rad": float(sr.angles_rad[i, k]) for k, a in enumerate(JONES_ANGLES)}
        d.update({f"sigma_{a}_rad": float(sr.sigma_angles_rad[i, k]) for k, a in enumerate(JONES_ANGLES)})
        d["roll_held"] = bool(held_roll[i])
        if held_roll[i]:
            d["sigma_roll_rad"] = None
        d["iterations"] = [{"iteration": h["iteration"], "sigma0": h["sigma0"]} for h in red.history]
        d["photos"] = red.site.sequences[name]
        seqs[name] = d
    return seqs


def write_adjustment(red, jones, out_dir, options=AdjustOptions()):
    """The bundle's set in ``out_dir`` and Jones' in ``out_dir/jones`` (see the module docstring)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_outputs(jones, out / "jones", ReduceOptions(charts=options.charts, reference_km=options.reference_km),
                  manifest="../.lunarshape.json")
    write_tables(red, out)
    write_json(out / "adjustment.json", red.document)
    if "sequences" in red.document:
        d = red.document
        write_json(out / "attitude.json", {"site": red.site.name, "method": "bundle", "sequences": d["sequences"],
                                           "converged": d["converged"], "sigma0": d["sigma0"]})
    if options.charts:
        from contour import plots
        from contour import compare
        plots.sigma0_history(red, out / "convergence.png")
        dm = write_pictures(red, out, options.reference_km)
        plots.radius_differences(red, jones, out / "bundle_minus_jones.png")
        compare.adjust_report(red, jones, out, dm)
    return out
