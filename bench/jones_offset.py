"""Why Jones' Moon came out 0.3 km small: his reduction of the six Lunar Orbiter I sites, simulated
over LOLA LDEM_4, with each of his error sources in turn (issue 31, item 4).

At the 14 points of Jones 1969 Table II, his photogrammetric radii are 309 m below LOLA LDEM_4 (sd
407 m: 109 m standard error), his V/H sensor radii at the same points 45 m above it. This script
asks which of the error sources of his reduction could put the photogrammetry 0.31 km low.

Method. For every site and seed a *base* simulation is made under Jones' conditions without random
error — exposure times truncated to 0.1 s and reduced as he reduced them (+0.05 s, his step 6 time
corrections), no pointing noise — and reduced (:func:`pipeline.jones.procedure.reduce_site`, Jones'
procedure). Then the same simulation (same seed: the same features, craters and truncation) is made
or reduced again with one source changed by ±1 unit; the change of the site-mean radius error
(reduced − true, over the features reduced) is the source's effect. From b(−1), b(0), b(+1) the
slope ∂r̄/∂source (per unit) and the curvature; the magnitude that would give −309 m solves
b(m) − b(0) = −309 m on that quadratic (the root nearest zero). Truncation and pointing noise are
on/off sources (against exact times; against no noise). Site means are combined weighted by the
site's Table II points (2, 3, 2, 2, 1, 4), since those are what is compared with LOLA.

Check at the needed magnitude: every source is applied at that magnitude under Jones' full
conditions (4 m pointing noise as well): the change it makes there (against the same run without
it) and χ²/n of the readings, ≈ 1 if they agree to their 4 m. That χ² speaks for readings good to
4 m only: Jones' own were noisier (his Fig. 9 puts about 30 % of IP-9.2's features at a standard
deviation of the mean ≤ 25 m; our simulation puts nearly all there, so the distribution, also
kept in the JSON, does not discriminate), and he reported no reading residuals.

What the V/H sensor shares: its radius is the spacecraft's radius less the V/H height, so an
orbit radial error moves it one for one; the camera's focal length, the film's magnification, the
lens distortion and the camera attitude do not enter it (Compton & Wells 1969, Jones 1969 ref. 5).

    python bench/jones_offset.py --seeds 1 2 --out out/jones-offset [--docs]

``--docs`` also writes the documentation's table and figure (``docs/guide/jones_offset_table.rst``,
``docs/guide/jones_offset.png``). About 7 minutes on two cores with two seeds.

References
----------
Jones, R. L. (1969). Lunar surface shape from Lunar Orbiter I photography. NASA TN D-5308 —
"Accuracy of analysis", Table I (attitudes), Table II (radii), Fig. 9.
"""
import argparse
import json
import re
import shutil
import tempfile
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, SolutionError
from pipeline.geometry.orbit import propagate_each
from pipeline.io.files import write_csv, write_toml
from pipeline.io.samples import sample_recipe, sample_sites
from pipeline.io.site import MEASUREMENT_COLUMNS, STATE_COLUMNS
from pipeline.io.text import csv_rows
from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate
from pipeline.synthetic.terrain import ldem4_radius_km

TARGET_M = -309.0            # Jones' Table II photogrammetric radii − LOLA LDEM_4 (table_ii below)
DEG_PER_H = np.radians(1.0) / 3600.0   # 1°/h in rad/s: the unit of a gyro's drift
NEGLIGIBLE_M = 1e-3          # a source moving no site by this much per unit needs no magnitude


# --- the reduction's inputs changed (the site directory edited in place) -------------------------

def _rows(path, columns):
    return [r for _, r in csv_rows(path, columns)]


def _camera_edit(site_dir, pattern, value):
    """Replace the value of the camera file's lines matching ``pattern`` (one group: the key) by
    ``value(old)``."""
    p = Path(site_dir) / "camera.toml"
    text, n = re.subn(pattern, lambda m: f"{m.group(1)} = {value(float(m.group(2)))!r}", p.read_text(),
                      flags=re.M)
    assert n, pattern
    p.write_text(text)


def focal_off(site_dir, delta_mm):
    """The reduction uses a focal length ``delta_mm`` longer than the camera's."""
    _camera_edit(site_dir, r"^(focal_mm) = ([-+0-9.eE]+)", lambda f: f + delta_mm)


def distortion_left(site_dir, fraction):
    """The reduction removes (1 − ``fraction``) of the lens's distortion (1: none removed)."""
    _camera_edit(site_dir, r"^(k1|k2|k3|p1|p2) = ([-+0-9.eE]+)", lambda k: k * (1.0 - fraction))


def image_scale_off(site_dir, relative):
    """The readings scaled by 1 + ``relative`` about the principal point: the photograph's image
    larger than the reduction takes it (e.g. the film changing size between the edge data's
    pre-exposure and the photograph). To the rays the same as a focal length f/(1 + relative)."""
    p = Path(site_dir) / "measurements.csv"
    rows = [(r["feature_id"], r["photo_id"], *(float(r[k]) * (1.0 + relative) for k in ("a_mm", "b_mm")),
             float(r["sigma_mm"])) for r in _rows(p, MEASUREMENT_COLUMNS)]
    write_csv(p, MEASUREMENT_COLUMNS, rows)


def magnification_off(site_dir, relative):
    """Jones' magnification factor (the mission-averaged gray-scale separation) too small by
    ``relative`` (to first order), applied as he applied it ("Film reading procedures"): a feature's
    comparator coordinates, measured from its framelet's gray-scale reference and divided by the
    factor, come out 1 + ``relative`` too large; across the film (a) from the 44th sawtooth, whose
    mission-average comparator value fixes the principal point's, along it (b) only within the
    edge-data unit, since the gray scales' numbers carry b from unit to unit at the master's pitch."""
    cam = tomllib.loads((Path(site_dir) / "camera.toml").read_text())
    tooth = {int(r[0]): r for r in cam["sawteeth"]["table"]}[44]
    a44, b44 = float(tooth[1]), float(tooth[3])
    unit = float(cam["edge_data"]["unit_pitch_mm"])
    p = Path(site_dir) / "measurements.csv"
    rows = []
    for r in _rows(p, MEASUREMENT_COLUMNS):
        a, b = float(r["a_mm"]), float(r["b_mm"])
        b_ref = b44 + unit * np.floor((b - b44) / unit)
        rows.append((r["feature_id"], r["photo_id"], a44 + (a - a44) * (1.0 + relative),
                     b_ref + (b - b_ref) * (1.0 + relative), float(r["sigma_mm"])))
    write_csv(p, MEASUREMENT_COLUMNS, rows)


def _edit_states(site_dir, change):
    """Every recorded state changed by ``change(times, states) → (times, states)``: the rows of
    states.csv and the datum state of site.toml alike (both are the tracked orbit's)."""
    p = Path(site_dir) / "states.csv"
    rows = _rows(p, STATE_COLUMNS)
    t = np.array([float(r["time_s"]) for r in rows])
    st = np.array([[float(r[k]) for k in STATE_COLUMNS[3:]] for r in rows])
    t, st = change(t, st)
    write_csv(p, STATE_COLUMNS, [(r["photo_id"], r["sequence"], float(ti), *map(float, s))
                                 for r, ti, s in zip(rows, t, st)])
    q = Path(site_dir) / "site.toml"
    doc = tomllib.loads(q.read_text())
    dat = doc["datum"]
    t0, st0 = change(np.array([dat["time_s"]]), np.array([dat["position_km"] + dat["velocity_km_s"]]))
    dat["time_s"], dat["position_km"], dat["velocity_km_s"] = float(t0[0]), [*map(float, st0[0, :3])], \
        [*map(float, st0[0, 3:])]
    write_toml(q, doc)


def orbit_radius_off(site_dir, delta_km):
    """The tracked orbit ``delta_km`` higher than the true one (positions moved radially)."""
    def change(t, st):
        r = st[:, :3]
        st = st.copy()
        st[:, :3] = r * (1.0 + delta_km / np.linalg.norm(r, axis=1))[:, None]
        return t, st
    _edit_states(site_dir, change)


def clock_off(site_dir, delta_s):
    """Every recorded time ``delta_s`` late, its state taken from the (right) orbit at that time."""
    _edit_states(site_dir, lambda t, st: (t + delta_s, propagate_each(st, np.full(t.size, delta_s))))


# --- the sources ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Source:
    key: str
    label: str
    unit: float                 # one unit of the source, in the quantity's own units
    unit_label: str
    sim: object = None          # magnitude → SimOptions changes
    edit: object = None         # (site directory, magnitude) → None
    plausible: str = ""         # the 1967 magnitude, with its source
    plausible_units: float = None   # that magnitude in units (None: none is known)


SOURCES = (
    Source("focal", "focal length used too long", 0.1, "0.1 mm", edit=focal_off,
           plausible="Jones used 'the calibrated camera focal length' (not given). Only if he had used the "
                     "nominal 80 mm: +0.10 … +0.17 mm against LO III–V's calibrated 79.833 / 79.895 / 79.842 mm "
                     "(ALE lunarOrbiterAddendum002.ti); LO I's is unpublished",
           plausible_units=1.67),
    Source("magnification", "magnification factor too small, as Jones applied it", 1e-3, "0.1 %",
           edit=magnification_off,
           plausible="no source gives its error; the gray-scale separation averaged over the mission "
                     "(Jones, 'Film reading procedures')"),
    Source("image_scale", "image scale about the principal point (e.g. the film's size changing)", 1e-3, "0.1 %",
           edit=image_scale_off, plausible="no source at hand; to the rays the same as the focal length"),
    Source("distortion", "lens distortion left in", 1.0, "the lens model", edit=distortion_left,
           plausible="Jones removed it (step 3); the model's size is ours (a few tens of µm at the corners)",
           plausible_units=1.0),
    Source("tilt_rate", "tilt drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (0.0, m, 0.0)},
           plausible="'the resulting change in attitude was insignificant' (Jones, 'Assumptions')"),
    Source("roll_rate", "roll drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (0.0, 0.0, m)}, plausible="as tilt"),
    Source("swing_rate", "swing drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (m, 0.0, 0.0)}, plausible="as tilt"),
    Source("roll", "roll not 0 (held at 0 on one sequence)", 1e-3, "1 mrad",
           sim=lambda m: {"attitude_offset_rad": (0.0, 0.0, m)},
           plausible="IP-9.2's solved rolls 2.9 and 0.14 mrad (Jones Table I)", plausible_units=2.9),
    Source("orbit_radius", "orbit radius too high", 0.1, "100 m", edit=orbit_radius_off,
           plausible="'bias errors relatively insignificant in the spacecraft radius' (Jones ref. 3); shared "
                     "one for one by the V/H radii"),
    Source("clock", "clock late (systematic time)", 1.0, "1 s", edit=clock_off,
           plausible="'the absolute photographic time … a bias in latitude and longitude' (Jones, "
                     "'Accuracy of analysis'); no magnitude given"),
)


# --- one site, one seed --------------------------------------------------------------------------

def _bias(site_dir, with_sample_sd=False):
    """The reduction's site-mean radius error (m) against the simulation's truth, its χ²/n, and
    (optionally) the features' Jones standard deviations of the mean (m)."""
    truth = json.loads((Path(site_dir) / "truth.json").read_text())
    # no χ² refusal: how far the residuals exceed their σ is what the check at the needed magnitude asks
    red = reduce_site(site_dir, ReduceOptions(charts=False, progress=False, max_chi2=np.inf))
    rt = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
    out = {"bias_m": float((red.radii.radius_km - rt).mean() * 1e3), "chi2": float(red.summary["chi2_per_dof"])}
    if with_sample_sd:
        out["sigma_sample_m"] = [float(x) for x in red.radii.sigma_sample_m]
    return out


@dataclass
class _Runs:
    root: Path
    site: str
    seed: int
    cache: dict = field(default_factory=dict)

    def simulated(self, **changes):
        key = tuple(sorted(changes.items()))
        if key not in self.cache:
            opts = dict(seed=self.seed, truncate_times=True, pointing_m=0.0) | changes
            self.cache[key] = simulate(self.site, self.root / f"sim{len(self.cache)}", SimOptions(**opts))
        return self.cache[key]

    def reduced(self, source=None, magnitude=0.0, with_sample_sd=False, **sim_changes):
        """Reduce the site with ``source`` at ``magnitude`` units (None: none)."""
        changes = dict(sim_changes)
        if source is not None and source.sim is not None:
            changes |= source.sim(magnitude * source.unit)
        d = self.simulated(**changes)
        if source is not None and source.edit is not None:
            work = self.root / "edited"
            shutil.rmtree(work, ignore_errors=True)
            shutil.copytree(d, work)
            source.edit(work, magnitude * source.unit)
            d = work
        return _bias(d, with_sample_sd)


def site_sensitivities(site, seed):
    """Every source's effect on the site-mean radius of ``site`` (one seed): a dict of results."""
    with tempfile.TemporaryDirectory() as tmp:
        runs = _Runs(Path(tmp), site, seed)
        base = runs.reduced()
        out = {"site": site, "seed": seed, "base": base,
               "truncation_m": base["bias_m"] - runs.reduced(truncate_times=False)["bias_m"],
               "pointing_m": runs.reduced(pointing_m=4.0)["bias_m"] - base["bias_m"], "sources": {}}
        for s in SOURCES:
            lo, hi = (runs.reduced(s, m)["bias_m"] - base["bias_m"] for m in (-1.0, 1.0))
            out["sources"][s.key] = {"minus": lo, "plus": hi}
    return out


def site_check(site, seed, magnitudes):
    """Jones' full conditions (4 m pointing noise too) with each source at its needed magnitude:
    the bias, χ²/n and (IP-9.2) the standard deviations of the mean radii."""
    sd = site == "IP-9.2"
    with tempfile.TemporaryDirectory() as tmp:
        runs = _Runs(Path(tmp), site, seed)
        out = {"site": site, "none": runs.reduced(pointing_m=4.0, with_sample_sd=sd)}
        for s in SOURCES:
            if np.isfinite(magnitudes.get(s.key, np.nan)):
                try:
                    out[s.key] = runs.reduced(s, magnitudes[s.key], with_sample_sd=sd, pointing_m=4.0)
                except (SolutionError, InputError) as e:   # the reduction itself refuses: say so
                    out[s.key] = {"refused": str(e).split(": ", 1)[-1]}
    return out


# --- combining -----------------------------------------------------------------------------------

def table_ii():
    """Jones' Table II against LOLA LDEM_4: per point (site, point, photo − LOLA, V/H − LOLA in m)."""
    rows = []
    for site in sample_sites():
        for c in sample_recipe(site).get("comparison", []):
            lola = float(ldem4_radius_km(c["lat_deg"], c["lon_deg"]))
            rows.append((site, c["point"], (c["photo_radius_km"] - lola) * 1e3, (c["vh_radius_km"] - lola) * 1e3))
    return rows


def needed_magnitude(slope, curvature, target=TARGET_M):
    """The magnitude m (units) nearest zero with slope·m + curvature·m² = target; NaN if none."""
    if abs(curvature) < 1e-9 * max(abs(slope), 1e-12):
        return target / slope if slope else np.nan
    roots = np.roots([curvature, slope, -target])
    real = roots[np.abs(roots.imag) < 1e-9].real
    return float(real[np.argmin(np.abs(real))]) if real.size else np.nan


def combine(results, weights):
    """Site-weighted slopes, curvatures and needed magnitudes of every source; on/off sources."""
    w = np.array([weights[r["site"]] for r in results], float)
    w /= w.sum()
    summary = {}
    for s in SOURCES:
        lo = np.array([r["sources"][s.key]["minus"] for r in results])
        hi = np.array([r["sources"][s.key]["plus"] for r in results])
        slope, curv = (hi - lo) / 2.0, (hi + lo) / 2.0
        by_site = {}
        for r, sl in zip(results, slope):
            by_site.setdefault(r["site"], []).append(float(sl))
        per_site = {k: float(np.mean(v)) for k, v in by_site.items()}
        # nothing at all at ±1 unit: no magnitude is sought (a small effect is extrapolated, and the
        # check at the magnitude found says whether it holds there)
        negligible = max(abs(x) for x in per_site.values()) < NEGLIGIBLE_M and abs(w @ curv) < NEGLIGIBLE_M
        summary[s.key] = {"slope_m": float(w @ slope), "curvature_m": float(w @ curv),
                          "slope_by_site_m": per_site, "negligible": bool(negligible),
                          "sign_differs_by_site": bool(min(per_site.values()) < 0 < max(per_site.values())),
                          "needed_units": np.nan if negligible else needed_magnitude(float(w @ slope), float(w @ curv))}
    for k in ("truncation_m", "pointing_m"):
        v = np.array([r[k] for r in results])
        summary[k] = {"mean": float(w @ v), "sd": float(v.std(ddof=1)) if v.size > 1 else None, "n": int(v.size)}
    return summary


def site_means(t2):
    """Table II by site: {site: (n points, photo − LOLA, V/H − LOLA, photo − V/H)} (m, site means)."""
    out = {}
    for site in dict.fromkeys(r[0] for r in t2):
        rows = [r for r in t2 if r[0] == site]
        d, v = np.mean([r[2] for r in rows]), np.mean([r[3] for r in rows])
        out[site] = (len(rows), float(d), float(v), float(d - v))
    return out


def table_ii_stats(t2):
    """The offsets' means with two standard errors: over the 14 points as if independent, and over
    the six site means (points on one site share its attitude, its times and its chart: the honest
    one). Per column: mean, sd, se and Student's t and two-sided p over the sites."""
    from scipy.stats import t as student
    sm = site_means(t2)
    cols = {"photo": ([r[2] for r in t2], [v[1] for v in sm.values()]),
            "vh": ([r[3] for r in t2], [v[2] for v in sm.values()]),
            "photo_minus_vh": ([r[2] - r[3] for r in t2], [v[3] for v in sm.values()])}
    out = {}
    for k, (pts, sites) in cols.items():
        pts, sites = np.array(pts), np.array(sites)
        se_s = sites.std(ddof=1) / np.sqrt(sites.size)
        tv = sites.mean() / se_s
        out[k] = {"points_mean_m": float(pts.mean()), "points_sd_m": float(pts.std(ddof=1)),
                  "points_se_m": float(pts.std(ddof=1) / np.sqrt(pts.size)), "n_points": int(pts.size),
                  "sites_mean_m": float(sites.mean()), "sites_sd_m": float(sites.std(ddof=1)),
                  "sites_se_m": float(se_s), "n_sites": int(sites.size), "t": float(tv),
                  "p_two_sided": float(2 * student.sf(abs(tv), sites.size - 1))}
    return out


def _fit(A, y):
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ x
    s2 = float(r @ r / (y.size - A.shape[1]))
    return x, np.sqrt(np.diag(s2 * np.linalg.inv(A.T @ A))), np.sqrt(s2)


def pattern_fit(summary, t2):
    """The site pattern of each source whose effect varies over the sites (the clock's: the
    spacecraft's radial velocity), fitted beside a constant to Table II's six site means, for the
    photogrammetric radii, the V/H radii and their difference: d_site = m · s(site) + c. σ from the
    residual scatter (4 degrees of freedom). Not tested here: a time error also moves the points
    along the track, where LOLA differs (the relocation term), and several patterns were tried.
    Returns per source and column {units, sigma_units, constant_m, sigma_constant_m, rms_m} and,
    under ``"mean"``, each column's mean and rms over the sites."""
    sm = site_means(t2)
    sites = list(sm)
    cols = {k: np.array([sm[q][i] for q in sites]) for i, k in ((1, "photo"), (2, "vh"), (3, "photo_minus_vh"))}
    out = {"mean": {k: {"mean_m": float(y.mean()), "rms_m": float(y.std(ddof=1))} for k, y in cols.items()}}
    for src in SOURCES:
        x = summary[src.key]
        if x["negligible"]:
            continue
        sv = np.array([x["slope_by_site_m"].get(q, np.nan) for q in sites])
        if not np.all(np.isfinite(sv)) or np.std(sv) <= 0.2 * abs(np.mean(sv)):
            continue             # uniform over the sites: it is the constant
        out[src.key] = {}
        for k, y in cols.items():
            m, sm_, rms = _fit(np.column_stack([sv, np.ones_like(sv)]), y)
            out[src.key][k] = {"units": float(m[0]), "sigma_units": float(sm_[0]), "constant_m": float(m[1]),
                               "sigma_constant_m": float(sm_[1]), "rms_m": float(rms)}
    return out


# --- writing -------------------------------------------------------------------------------------

def _fmt_units(x, s):
    return "—" if not np.isfinite(x) else f"{x:+.3g} × {s.unit_label}"


def _slope_cell(x):
    by = x["slope_by_site_m"].values()
    if x["negligible"]:
        return f"{x['slope_m']:+.2f} (nothing on any site)"
    text = f"{x['slope_m']:+.2f} ({min(by):+.1f} … {max(by):+.1f})"
    return text + ("; **sign differs by site**" if x["sign_differs_by_site"] else "")


def rst_table(summary, checks, t2, pat, stats):
    """The documentation's tables (reStructuredText list-tables)."""
    ph, vh, dv = stats["photo"], stats["vh"], stats["photo_minus_vh"]

    def line(label, c):
        return (f"{label} {c['points_mean_m']:+.0f} m over the {c['n_points']} points (sd {c['points_sd_m']:.0f} m, "
                f"standard error {c['points_se_m']:.0f} m as if independent); {c['sites_mean_m']:+.0f} ± "
                f"{c['sites_se_m']:.0f} m over the {c['n_sites']} site means (t = {c['t']:+.2f}, p = {c['p_two_sided']:.2f})")
    lines = [".. Written by `python bench/jones_offset.py --docs`; do not edit.", "",
             f"Table II against LOLA LDEM_4: {line('photogrammetric', ph)}; {line('V/H sensor', vh)}; "
             f"{line('photogrammetric − V/H', dv)}.", "",
             ".. list-table:: The site-mean radius's change per unit of each source (Table II weights; by site in "
             "brackets), the magnitude that would give −309 m, the change found there under Jones' full conditions "
             "and χ²/n of the readings there (simulated at 4 m)",
             "   :header-rows: 1", "   :widths: 20 8 20 12 9 9 30", "",
             "   * - source", "     - unit", "     - ∂r̄/∂source (m per unit)", "     - magnitude for −309 m",
             "     - change there (m)", "     - χ²/n there", "     - 1967 magnitude (source)"]
    none = checks["none"]
    lines += ["   * - none (Jones' conditions: truncated times, 4 m)", "     - —", "     - —", "     - —",
              f"     - {none['bias_m']:+.1f} (site mean − truth)", f"     - {none['chi2']:.2f}", "     - —"]
    for k, label, plaus in (("truncation_m", "times truncated to 0.1 s (+0.05 s, step 6)",
                             "0.1 s (Jones, 'Accuracy of analysis'); the two seeds barely change the truncation's phase"),
                            ("pointing_m", "pointing noise 4 m", "4 m (Jones, 'Feature selection and size')")):
        t = summary[k]
        lines += [f"   * - {label}", "     - on", f"     - {t['mean']:+.1f} (sd {t['sd'] or float('nan'):.1f} over {t['n']} runs)",
                  "     - —", "     - —", "     - —", f"     - {plaus}"]
    for s in SOURCES:
        x = summary[s.key]
        c = checks.get(s.key, {})
        refused = f" (refused on {len(c['refused'])} sites)" if c.get("refused") else ""
        far = abs(x["needed_units"]) > 10 if np.isfinite(x["needed_units"]) else False
        reached = "change_m" in c and abs(c["change_m"] - TARGET_M) < 0.2 * abs(TARGET_M)
        lines += [f"   * - {s.label}", f"     - {s.unit_label}", f"     - {_slope_cell(x)}",
                  f"     - {_fmt_units(x['needed_units'], s)}" + (" (extrapolated from ±1)" if far else ""),
                  (f"     - {c['change_m']:+.0f}" + ("" if reached else ": **not reached**") if "change_m" in c
                   else "     - —") + refused,
                  f"     - {c['chi2']:.2f}" if "chi2" in c else "     - —", f"     - {s.plausible}"]
    c = pat.get("clock")
    if c:
        lines += ["", ".. list-table:: Table II's six site means fitted by the clock's site pattern (the spacecraft's "
                  "radial velocity) beside a constant; the relocation of the points along the track is not modelled",
                  "   :header-rows: 1", "",
                  "   * - radii", "     - mean of the site means (m)", "     - clock (s)", "     - constant (m)",
                  "     - rms over the sites (m): mean alone → with the pattern"]
        for col, label in (("photo", "photogrammetric − LOLA"), ("vh", "V/H sensor − LOLA"),
                           ("photo_minus_vh", "photogrammetric − V/H")):
            f, m = c[col], pat["mean"][col]
            lines += [f"   * - {label}", f"     - {m['mean_m']:+.0f}", f"     - {f['units']:+.1f} ± {f['sigma_units']:.1f}",
                      f"     - {f['constant_m']:+.0f} ± {f['sigma_constant_m']:.0f}", f"     - {m['rms_m']:.0f} → {f['rms_m']:.0f}"]
    return "\n".join(lines) + "\n"


def figure(summary, t2, path):
    """Left: Table II against LOLA; right: the magnitude each source with a known 1967 magnitude
    would need, in units of that magnitude."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.6), layout="constrained", width_ratios=(1.2, 1))
    x = np.arange(len(t2))
    a1.axhline(0, color="0.6", lw=0.8)
    a1.plot(x, [r[2] for r in t2], "o", label="photogrammetric (Jones) − LOLA")
    a1.plot(x, [r[3] for r in t2], "s", mfc="none", label="V/H sensor − LOLA")
    a1.axhline(np.mean([r[2] for r in t2]), color="C0", ls="--", lw=1)
    a1.axhline(np.mean([r[3] for r in t2]), color="C1", ls="--", lw=1)
    a1.set_xticks(x, [f"{r[0]}·{r[1]}" for r in t2], rotation=70, fontsize=7)
    a1.set_ylabel("radius − LOLA LDEM_4 (m)")
    a1.set_title("Jones 1969 Table II against LOLA (dashed: means)", fontsize=10)
    a1.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 1.0), ncol=2, framealpha=0.9)
    a1.set_ylim(-1250, 1100)
    rows = [(s.label, abs(summary[s.key]["needed_units"]) / s.plausible_units) for s in SOURCES
            if s.plausible_units and np.isfinite(summary[s.key]["needed_units"])]
    y = np.arange(len(rows))
    a2.barh(y, [r[1] for r in rows], color="C2")
    a2.set_xscale("log")
    a2.axvline(1.0, color="k", lw=0.8)
    a2.set_yticks(y, [r[0] for r in rows], fontsize=8)
    a2.invert_yaxis()
    a2.set_xlabel("magnitude for −309 m ÷ its 1967 magnitude")
    a2.set_title("Sources with a known 1967 magnitude\n(focal length: if Jones used 80.0 mm)", fontsize=10)
    a2.set_xlim(0.5, 2 * max(r[1] for r in rows))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _sd_fractions(check):
    for c in check.values():
        if "sigma_sample_m" in c:
            s = np.array(c.pop("sigma_sample_m"))
            s = s[np.isfinite(s)]
            c["sd25"], c["sd85"] = 100 * float(np.mean(s <= 25)), 100 * float(np.mean(s > 85))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--sites", nargs="+", default=sample_sites())
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/jones-offset")
    ap.add_argument("--docs", action="store_true", help="write the documentation's table and figure")
    ap.add_argument("--reuse", action="store_true", help="reuse OUT/sensitivities.json of the same sites and seeds")
    a = ap.parse_args(argv)
    t2 = table_ii()
    weights = {s: sum(1 for r in t2 if r[0] == s) or 1 for s in a.sites}
    jobs = [(s, k) for k in a.seeds for s in a.sites]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    stage1 = out / "sensitivities.json"
    with ProcessPoolExecutor(a.workers) as ex:
        if a.reuse and stage1.exists() and json.loads(stage1.read_text())["jobs"] == [list(j) for j in jobs]:
            results = json.loads(stage1.read_text())["runs"]
        else:
            results = list(ex.map(site_sensitivities, *zip(*jobs)))
            stage1.write_text(json.dumps({"jobs": jobs, "runs": results}, indent=1) + "\n")
        for r in results:
            print(f"{r['site']:7s} seed {r['seed']}  truncation {r['truncation_m']:+7.1f} m  pointing {r['pointing_m']:+6.1f} m  "
                  + "  ".join(f"{k} {(v['plus'] - v['minus']) / 2:+.1f}" for k, v in r["sources"].items()), flush=True)
        summary = combine(results, weights)
        mags = {k: summary[k]["needed_units"] for k in (s.key for s in SOURCES)}
        checks = list(ex.map(site_check, a.sites, [a.seeds[0]] * len(a.sites), [mags] * len(a.sites)))
    for c in checks:
        _sd_fractions(c)
    combined = {}
    for k in ["none"] + [s.key for s in SOURCES]:
        have = [c for c in checks if k in c and "refused" not in c[k]]
        refused = {c["site"]: c[k]["refused"] for c in checks if k in c and "refused" in c[k]}
        if have or refused:
            combined[k] = {"refused": refused}
        if have:
            combined[k] |= {"bias_m": float(np.average([c[k]["bias_m"] for c in have],
                                                       weights=[weights[c["site"]] for c in have])),
                            # against the same site's run without the source (its noise realised alike)
                            "change_m": float(np.average([c[k]["bias_m"] - c["none"]["bias_m"] for c in have],
                                                         weights=[weights[c["site"]] for c in have])),
                            "chi2": float(np.median([c[k]["chi2"] for c in have])),
                            **{q: c[k][q] for c in have if c["site"] == "IP-9.2" for q in ("sd25", "sd85")}}
    for s in SOURCES:
        x = summary[s.key]
        c = combined.get(s.key, {})
        print(f"{s.key:14s} slope {_slope_cell(x)} m/({s.unit_label})  curvature {x['curvature_m']:+7.2f}  "
              f"needed {_fmt_units(x['needed_units'], s):>18s}  at it: change {c.get('change_m', np.nan):+7.1f} m, "
              f"χ²/n {c.get('chi2', np.nan):.2f}"
              + (f"; refused on {', '.join(c['refused'])}" if c.get("refused") else ""))
    n = combined["none"]
    print(f"none (Jones' conditions): bias {n['bias_m']:+.1f} m, χ²/n {n['chi2']:.2f}")
    pat = pattern_fit(summary, t2)
    stats = table_ii_stats(t2)
    for k, c in stats.items():
        print(f"Table II {k:15s} points {c['points_mean_m']:+.0f} ± {c['points_se_m']:.0f} m; sites "
              f"{c['sites_mean_m']:+.0f} ± {c['sites_se_m']:.0f} m (t {c['t']:+.2f}, p {c['p_two_sided']:.3f})")
    for k in pat:
        if k != "mean":
            for col, f in pat[k].items():
                print(f"{k:14s} {col:15s} Table II's site means fitted by its site pattern: {f['units']:+.2f} ± "
                      f"{f['sigma_units']:.2f} units beside {f['constant_m']:+.0f} ± {f['sigma_constant_m']:.0f} m; rms "
                      f"{pat['mean'][col]['rms_m']:.0f} → {f['rms_m']:.0f} m")
    doc = {"table_ii_stats": stats, "pattern_fit": pat, "table_ii": t2, "weights": weights, "runs": results, "summary": summary, "checks": checks,
           "checks_combined": combined}
    (out / "jones_offset.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    figure(summary, t2, out / "jones_offset.png")
    (out / "jones_offset_table.rst").write_text(rst_table(summary, combined, t2, pat, stats))
    if a.docs:
        guide = Path(__file__).resolve().parents[1] / "docs" / "guide"
        shutil.copyfile(out / "jones_offset.png", guide / "jones_offset.png")
        shutil.copyfile(out / "jones_offset_table.rst", guide / "jones_offset_table.rst")
    print(f"wrote {out}/jones_offset.json, .png, _table.rst")


if __name__ == "__main__":
    main()
