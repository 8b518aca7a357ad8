"""Writing a calibration: ``calibration.json``, ``distortion.csv``, ``distortion.png``, the calibrated
``camera.toml``, adjusted exposures and points, and every reading's residual.

The tables are Kenefick's Tables 1–2 (constants with σ; δ′(r), σδ′, P(r), σP against r) and
Table 8 (phase angle); the definitions of balancing and of c′ are written into the JSON and the
plot (:data:`~.calibration.DEFINITIONS`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, Tables 1–2, 8; Figure 2.
"""
import numpy as np
from pipeline.io.files import finite, write_csv, write_json, write_toml  # noqa: F401 (finite: callers')
from pipeline.bundle.calibration import report as calibration_report
from pipeline.bundle.collinearity import EXTERIOR, INNER, MODELS
from contour.distortion_plot import plot_distortion


def table_radii(corner_mm, step_mm=5.0):
    r = np.arange(0.0, corner_mm, step_mm)
    return r


def calibration_document(res, r0_mm, corner_mm):
    rep = calibration_report(res.block.inner, res.inner_covariance, r0_mm, table_radii(corner_mm), corner_mm)
    weak = list(getattr(res, "weak", []))
    R = getattr(res, "inner_multiple_correlation", {})
    for n in weak:                    # a weak constant keeps its σ, flagged with its multiple correlation
        rep["constants"][n]["weak"] = True
        rep["constants"][n]["multiple_correlation"] = R.get(n)
    rep.update({
        "sigma0": res.sigma0,
        "mean_error_um": res.mean_error_um,
        "redundancy": res.redundancy,
        "converged": res.converged,
        "iterations": res.history,
        "n_readings": int(res.used.sum()),
        "n_rejected": len(res.rejected),
        "rejected": with_files(res.rejected),
        "free": res.block.free_inner_names(),
        "weak": weak,
        "weak_details": getattr(res, "weak_details", []),
        "multiple_correlation": getattr(res, "inner_multiple_correlation", {}),
        "diagnostics": res.diagnostics,
        "inner_covariance": res.inner_covariance.tolist(),
        "inner_order": list(INNER),
        "observation_equations": MODELS[res.model],
    })
    return finite(rep)


def reliability_cells(res, n_readings):
    """Each reading's redundancy number and w (the readings as given, then the distances) as CSV
    cells: empty where there are no tests (no robust estimation) or the reading was dropped, and w
    "untestable" where nothing else checks the reading (redundancy number ≈ 0)."""
    n = n_readings + (0 if getattr(res, "ranges_used", None) is None else res.ranges_used.size)
    if res.tests is None:
        return [""] * n, [""] * n
    t = res.tests
    red = ["" if not np.isfinite(x) else f"{max(x, 0.0):.4f}" for x in t.redundancy]
    w = ["" if not np.isfinite(x) or d < 0 else ("untestable" if d == 0 else f"{x:.4f}") for x, d in zip(t.w, t.dof)]
    return red, w


#: the input file each kind of rejected observation was read from
REJECTION_FILES = {"reading": "measurements.csv", "distance": "ranges.csv", "stellar": "stellar.csv",
                   "control": "points.csv"}


def with_files(rejected):
    """The rejection entries (:attr:`Result.rejected`) each with the ``file`` it was read from."""
    return [dict(r, file=REJECTION_FILES[r.get("kind", "reading")]) for r in rejected]


def rejected_counts(rejected):
    """"3 readings, 1 distance, 1 control point rejected"-style summary of a rejection list."""
    names = {"reading": ("reading", "readings"), "distance": ("distance", "distances"),
             "control": ("control point", "control points"), "stellar": ("stellar attitude", "stellar attitudes")}
    n = {k: sum(r.get("kind", "reading") == k for r in rejected) for k in names}
    parts = [f"{v} {names[k][v != 1]}" for k, v in n.items() if v or k == "reading"]
    return ", ".join(parts) + " rejected"


def write_calibration(stage, res, camera, r0_mm):
    """All outputs of ``lunarshape calibrate MEASUREMENTS_DIR`` into ``stage``."""
    corner = float(np.hypot(*np.asarray(camera.format_mm) / 2))
    doc = calibration_document(res, r0_mm, corner)
    write_json(stage / "calibration.json", doc)
    write_csv(stage / "distortion.csv", ["r_mm", "delta_um", "sigma_delta_um", "P_um", "sigma_P_um"],
              [[x[k] for k in ("r_mm", "delta_um", "sigma_delta_um", "P_um", "sigma_P_um")]
               for x in doc["table"] + [doc["corner"]]])
    plot_distortion(doc, stage / "distortion.png", f"calibration of {camera.name}")
    inner = res.block.inner
    raw = {k: v for k, v in camera.raw.items() if k not in ("calibration",)}
    raw.update({"name": f"{camera.name}-calibrated", "focal_mm": float(inner[2]),
                "principal_point_mm": [float(inner[0]), float(inner[1])], "format_mm": list(camera.format_mm)})
    raw["distortion"] = {**camera.raw.get("distortion", {}), "model": "brown",
                         **{k: float(v) for k, v in zip(INNER[3:], inner[3:])}}
    sig = {f"sigma_{n}": (None if v is None else float(v)) for n, v in
           ((n, doc["constants"][n]["sigma"]) for n in INNER)}
    raw["calibration"] = {"method": "self-calibrating bundle adjustment (Kenefick 1971)",
                          "sigma0": float(res.sigma0), "balance_radius_mm": float(r0_mm),
                          "c_balanced_mm": doc["c_balanced_mm"]["value"],
                          "sigma_c_balanced_mm": doc["c_balanced_mm"]["sigma"],
                          **{k: v for k, v in sig.items() if v is not None},
                          "weak": doc["weak"], "free": doc["free"]}
    write_toml(stage / "camera.toml", raw, "# calibrated by lunarshape calibrate (Kenefick 1971 eq. 1 convention)\n")
    b = res.block
    o = res.original
    write_csv(stage / "exterior.csv", ["photo_id"] + [f"{e}_{'rad' if i < 3 else 'km'}" for i, e in enumerate(EXTERIOR)],
              [[p] + list(map(float, row)) for p, row in zip(b.photo_ids, b.exterior)])
    write_csv(stage / "points.csv", ["feature_id", "x_km", "y_km", "z_km"],
              [[p] + list(map(float, row)) for p, row in zip(b.point_ids, b.points)])
    v = res.residuals_mm * 1e3
    red_num, w = reliability_cells(res, o.n_obs)
    write_csv(stage / "residuals.csv", ["photo_id", "feature_id", "line", "vx_um", "vy_um", "used", "redundancy", "w"],
              zip([o.photo_ids[j] for j in o.photo], [o.point_ids[i] for i in o.point],
                  o.line if o.line is not None else range(o.n_obs), v[:, 0], v[:, 1], res.used.astype(int),
                  red_num, w))
    return doc

