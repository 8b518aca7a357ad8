"""``lunarshape calibrate``: the precision simulator and calibration from readings.

    lunarshape calibrate --simulate CONFIG.toml --out DIR     → DIR/precision.json (+ profile)
    lunarshape calibrate MEASUREMENTS_DIR --out DIR            → DIR/camera.toml, calibration.json, …

Registered into the ``lunarshape`` command by :func:`register` (``pipeline/cli.py``'s hook).
Bad input (CONFIG keys, measurement files) stops with the file, key or line, exit 2, and nothing
written; outputs are published whole (:class:`pipeline.io.publish.OutputSet`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2–§4.
"""
import logging
from pathlib import Path
from pipeline.commands.argtypes import nonneg_int, positive_float
from pipeline.errors import InputError


log = logging.getLogger("lunarshape.calibrate")


def register(subparsers):
    s = subparsers.add_parser(
        "calibrate", help="self-calibrating bundle adjustment (Kenefick 1971) and its precision simulator",
        description="With --simulate CONFIG.toml: the precision with which a convergent photographic design "
                    "calibrates the inner cone (precision.json; keys documented in pipeline/synthetic/config.py). "
                    "With MEASUREMENTS_DIR (camera.toml, photos.csv, measurements.csv[, points.csv]): the "
                    "self-calibrating bundle adjustment of the block; writes the calibrated camera.toml, "
                    "calibration.json (σ₀, constants, balanced distortion, c′, P(r), φ₀ with σ), distortion.csv, "
                    "distortion.png, exterior.csv, points.csv and residuals.csv.")
    s.add_argument("meas_dir", nargs="?", help="directory of the block's files (omit with --simulate)")
    s.add_argument("--simulate", metavar="CONFIG",
                   help="run the precision simulator on this CONFIG.toml, or on a sample design by name "
                        "(e.g. kenefick-hasselblad-80mm; the names are listed when one is not found)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    s.add_argument("--free", nargs="+", default=["xp", "yp", "c", "k1", "k2", "p1", "p2"],
                   help="inner-cone parameters carried (default: all but k3)")
    s.add_argument("--datum", choices=["minimal", "inner", "none"], default="minimal",
                   help="minimal constraints, inner constraints, or none (a-priori observations fix it)")
    s.add_argument("--balance-radius-mm", type=positive_float, default=None,
                   help="radius where δ′ is zero (default 0.77 of the half-diagonal: 30 mm on 55 × 55 mm)")
    s.add_argument("--robust", choices=["huber", "cauchy", "snooping"],
                   help="huber / cauchy: robust weights and a first cut at 4 robust σ, then Baarda's data snooping "
                        "(w-test of every reading at α₀ = 0.001, rejected ones taken back when they pass); "
                        "snooping: the w-test alone. Rejected readings are listed with their line and w")
    s.add_argument("--trials", type=nonneg_int, help="Monte Carlo trials (overrides the CONFIG's [montecarlo] trials)")
    s.add_argument("--model", choices=["forward", "kenefick"], default="forward",
                   help="observation equations: each reading predicted through the inverse of the distortion "
                        "(forward, default: unbiased), or Kenefick's eq. 1 with the distortion at the measured "
                        "coordinates (biases k1, k2 and c′; kept to reproduce the paper)")
    s.set_defaults(func=_cmd_calibrate)




def _cmd_calibrate(a):
    if a.simulate and a.meas_dir:
        raise InputError(a.meas_dir, "give either MEASUREMENTS_DIR or --simulate CONFIG, not both")
    if a.simulate:
        if a.robust:
            raise InputError("--robust", "applies to a block of readings (MEASUREMENTS_DIR), not to --simulate, "
                             "whose precision is that of its design (its readings have no blunders)")
        return _simulate(a)
    if not a.meas_dir:
        raise InputError("calibrate", "expected MEASUREMENTS_DIR or --simulate CONFIG.toml")
    return _from_readings(a)


def _simulate(a):
    import numpy as np
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import resolve_sample
    from pipeline.io.files import write_csv, write_json
    from pipeline.bundle.calibration import DEFINITIONS
    from pipeline.synthetic.config import read_design
    from pipeline.io.files import finite
    from pipeline.bundle.collinearity import INNER
    from pipeline.synthetic.precision import KEYS, monte_carlo, precision, weak_parameters, weak_quantities
    a.simulate = str(resolve_sample(a.simulate, "calibrate"))
    d = read_design(a.simulate)
    if d.passes * d.exposures_per_pass < 2:
        raise InputError(a.simulate, "the design has one photograph; expected at least two (passes × exposures_per_pass)")
    trials = d.trials if a.trials is None else a.trials
    with OutputSet(a.out, "calibrate", inputs=[a.simulate]) as stage:
        sig, res, block = precision(d)
        raw = _raw_sigmas(res, d)
        weak_q = weak_quantities(res)
        doc = {"config": str(a.simulate), "sigma_um": sig, "sigma_um_unscreened": raw, "weak": res.weak,
               "weak_parameters": weak_parameters(res), "weak_quantities": weak_q,
               "weak_details": res.weak_details, "multiple_correlation": res.inner_multiple_correlation,
               "design": {"photos": block.n_photos, "points": block.n_points, "readings": block.n_obs,
                          "corner_mm": d.corner_mm, "balance_radius_mm": d.balance_radius_mm,
                          "free": list(d.free), "datum": d.datum},
               "diagnostics": res.diagnostics, "definitions": DEFINITIONS,
               "montecarlo": {"trials": 0, "scatter_um": None}}
        if trials:
            mc = monte_carlo(d, trials, d.seed + 1, block, model=a.model)
            doc["montecarlo"] = {"trials": trials, "model": a.model, "scatter_um": {k: mc["scatter_um"][k] for k in KEYS},
                                 "bias_um": mc["bias_um"],
                                 "scatter_over_sigma": {k: (mc["scatter_um"][k] / raw[k] if raw[k] else None)
                                                        for k in KEYS},
                                 "bias_in_sigma_of_mean": {k: (mc["bias_um"][k] / (raw[k] / np.sqrt(trials))
                                                               if raw.get(k) else None) for k in mc["bias_um"]},
                                 "inner_scatter": mc["inner_scatter"],
                                 "inner_predicted_sigma": dict(zip(INNER, np.sqrt(np.diag(res.inner_cofactor)).tolist())),
                                 "inner_scatter_over_sigma": {n: (mc["inner_scatter"][n] / s if s > 0 else None)
                                                              for n, s in zip(INNER, np.sqrt(np.diag(res.inner_cofactor)))},
                                 "inner_mean_error": mc["inner_mean_error"],
                                 "inner_mean_error_in_sigma_of_mean": {
                                     n: (mc["inner_mean_error"][n] / (s / np.sqrt(trials)) if s > 0 else None)
                                     for n, s in zip(INNER, np.sqrt(np.diag(res.inner_cofactor)))}}
        write_json(stage / "precision.json", finite(doc))
        # the design's block with noisy readings, as files: `lunarshape calibrate OUT/block` calibrates it
        from pipeline.bundle.readings import write_block
        write_block(block, stage / "block", Path(a.simulate).stem, d.format_mm, np.random.default_rng(d.seed + 2))
        r = np.linspace(0, d.corner_mm, 9)
        from pipeline.bundle.calibration import balanced, decentering
        _, _, _, g = balanced(block.inner, d.balance_radius_mm, r)
        Q = res.inner_cofactor
        sd = np.sqrt(np.maximum(np.einsum("ri,ij,rj->r", g, Q, g), 0)) * 1e3
        _, sP, _, _ = decentering(np.r_[block.inner[:6], 0, 0], Q, r)
        write_csv(stage / "precision_profile.csv", ["r_mm", "sigma_delta_um", "sigma_P_um"],
                  zip(r, sd, sP * 1e3))
    print(f"precision of {Path(a.simulate).name}: " + ", ".join(
        f"σ {k} " + ("not recovered (fixed)" if v is None else f"weak (σ {v:.2f} µm)" if k in weak_q else f"{v:.2f} µm")
        for k, v in sig.items()))
    if res.weak:
        print("  weak: " + ", ".join(f"{n} (R {p['R']:.7f}, σ {p['sigma_um']:.1f} µm)"
                                     for n, p in weak_parameters(res).items()))
    print(f"  {Path(a.out) / 'precision.json'}\n  {Path(a.out) / 'block'}/ (its block as files: "
          f"lunarshape calibrate {Path(a.out) / 'block'} --out CAL)")


def _raw_sigmas(res, d):
    from pipeline.bundle.calibration import design_sigmas_um
    return design_sigmas_um(res.block.inner, res.inner_cofactor, d.balance_radius_mm, d.corner_mm)


def _from_readings(a):
    import numpy as np
    from pipeline.errors import SolutionError
    from pipeline.io.publish import OutputSet
    from pipeline.bundle.block import free_set
    from pipeline.commands.calibration_output import rejected_counts, write_calibration
    from pipeline.commands.solution_checks import check_solution
    from pipeline.bundle.solver import Options, adjust
    try:
        free = free_set(a.free)
    except ValueError as e:
        raise InputError("--free", str(e)) from None
    meas = Path(a.meas_dir)
    out = OutputSet(a.out, "calibrate", inputs=[meas])
    try:
        from pipeline.bundle.readings import read_block
        block, camera = read_block(meas, free)
        corner = float(np.hypot(*np.asarray(camera.format_mm) / 2))
        r0 = a.balance_radius_mm if a.balance_radius_mm is not None else round(0.77 * corner, 1)
        if not 0 < r0 <= corner:
            raise InputError("--balance-radius-mm", f"= {r0}: expected a radius in (0, {corner:.1f}] mm (the corner)")
        try:
            res = adjust(block, Options(datum=a.datum, robust=a.robust, model=a.model))
        except SolutionError as e:                 # the solver names "block": here it is a directory
            raise SolutionError(meas, e.message) from None
        check_solution(res, meas, a.robust)
        doc = write_calibration(out.stage, res, camera, r0)
    except BaseException:
        out.abort()
        raise
    out.publish()
    c = doc["c_balanced_mm"]
    print(f"calibrated {camera.name}: σ₀ {res.sigma0:.3f}, mean error {res.mean_error_um:.1f} µm, "
          f"c′ {c['value']:.4f} ± {c['sigma']:.4f} mm (r₀ = {r0:g} mm), {rejected_counts(res.rejected)}")
    for n in res.diagnostics:
        print(f"  {n}")
    print(f"  {Path(a.out) / 'camera.toml'}\n  {Path(a.out) / 'calibration.json'}")
