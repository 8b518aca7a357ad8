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

Check at the needed magnitude: every scalable source is applied at that magnitude under Jones' full
conditions (4 m pointing noise as well), and the reduction's internal figures are set beside Jones'
own: χ²/n of the readings (≈ 1 if the readings agree to their 4 m), and on IP-9.2 the distribution
of the standard deviations of the mean radii (Jones 1969 Fig. 9: better than 30 % at ≤ 25 m, 10 %
above 85 m). A source whose needed magnitude would have shown in those figures is ruled out by
Jones' own data, whatever its a-priori plausibility.

What the V/H sensor shares: its radius is the spacecraft's radius less the V/H height, so an
orbit radial error moves it one for one; the camera's focal length, the film's magnification, the
lens distortion and the camera attitude do not enter it (Compton & Wells 1969, Jones 1969 ref. 5).

    python bench/jones_offset.py --seeds 1 2 --out out/jones-offset [--docs]

``--docs`` also writes the documentation's table and figure (``docs/guide/jones_offset_table.rst``,
``docs/guide/jones_offset.png``). About 12 minutes on two cores with two seeds.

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
from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate
from pipeline.synthetic.terrain import ldem4_radius_km

TARGET_M = -309.0            # Jones' Table II photogrammetric radii − LOLA LDEM_4 (table_ii below)
DEG_PER_H = np.radians(1.0) / 3600.0   # 1°/h in rad/s: the unit of a gyro's drift


# --- the reduction's inputs changed (the site directory edited in place) -------------------------

def _rows(path):
    import csv
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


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


def magnification_off(site_dir, relative):
    """The readings scaled by 1 + ``relative``: the film's magnification (Jones' mission-averaged
    gray-scale separation) in error by −``relative``."""
    p = Path(site_dir) / "measurements.csv"
    rows = [(r["feature_id"], r["photo_id"], *(float(r[k]) * (1.0 + relative) for k in ("a_mm", "b_mm", "sigma_mm")))
            for r in _rows(p)]
    write_csv(p, MEASUREMENT_COLUMNS, rows)


def _edit_states(site_dir, change):
    """Every recorded state changed by ``change(times, states) → (times, states)``: the rows of
    states.csv and the datum state of site.toml alike (both are the tracked orbit's)."""
    p = Path(site_dir) / "states.csv"
    rows = _rows(p)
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
    sign_free: bool = False     # a magnitude of either sign is as plausible


SOURCES = (
    Source("focal", "focal length used too long", 0.1, "0.1 mm", edit=focal_off,
           plausible="+0.10 … +0.17 mm if Jones used the nominal 80 mm: LO III–V moderate cameras "
                     "79.833 / 79.895 / 79.842 mm (ALE lunarOrbiterAddendum002.ti); LO I's is unpublished",
           plausible_units=1.67),
    Source("magnification", "readings scaled up (magnification factor too small)", 1e-3, "0.1 %", edit=magnification_off,
           plausible="no source gives its error; one gray-scale separation (2.06 mm on the spacecraft film) "
                     "averaged over the mission (Jones, 'Edge data')", sign_free=True),
    Source("distortion", "lens distortion left in", 1.0, "the lens model", edit=distortion_left,
           plausible="Jones removed it (step 3); the model's size is ours (a few tens of µm at the corners)",
           plausible_units=1.0, sign_free=True),
    Source("tilt_rate", "tilt drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (0.0, m, 0.0)},
           plausible="'the resulting change in attitude was insignificant' (Jones, 'Assumptions')", sign_free=True),
    Source("roll_rate", "roll drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (0.0, 0.0, m)}, plausible="as tilt", sign_free=True),
    Source("swing_rate", "swing drifting (gyro)", DEG_PER_H, "1°/h",
           sim=lambda m: {"attitude_rate_rad_s": (m, 0.0, 0.0)}, plausible="as tilt", sign_free=True),
    Source("roll", "roll not 0 (held at 0 on one sequence)", 1e-3, "1 mrad",
           sim=lambda m: {"attitude_offset_rad": (0.0, 0.0, m)},
           plausible="IP-9.2's solved rolls 2.9 and 0.14 mrad (Jones Table I)", plausible_units=2.9, sign_free=True),
    Source("orbit_radius", "orbit radius too high", 0.1, "100 m", edit=orbit_radius_off,
           plausible="'bias errors relatively insignificant in the spacecraft radius' (Jones ref. 3); shared "
                     "one for one by the V/H radii", sign_free=True),
    Source("clock", "clock late (systematic time)", 1.0, "1 s", edit=clock_off,
           plausible="'the absolute photographic time … a bias in latitude and longitude' (Jones, "
                     "'Accuracy of analysis'); no magnitude given", sign_free=True),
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
        summary[s.key] = {"slope_m": float(w @ slope), "curvature_m": float(w @ curv),
                          "slope_by_site_m": {k: float(np.mean(v)) for k, v in by_site.items()},
                          "needed_units": needed_magnitude(float(w @ slope), float(w @ curv))}
    for k in ("truncation_m", "pointing_m"):
        v = np.array([r[k] for r in results])
        summary[k] = {"mean": float(w @ v), "sd": float(v.std(ddof=1)) if v.size > 1 else None, "n": int(v.size)}
    return summary


def _fit(A, y):
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ x
    s2 = float(r @ r / (y.size - A.shape[1]))
    return x, np.sqrt(np.diag(s2 * np.linalg.inv(A.T @ A))), np.sqrt(s2)


def pattern_fit(summary, t2):
    """Each source's site pattern fitted to Table II: the 14 points' offsets from LOLA,
    d_j = m · s(site_j) (s: the source's slope on the point's site), alone and beside a constant
    c (only where the pattern varies over the sites: a uniform one is the constant). For the
    photogrammetric radii, the V/H radii and their difference. Returns per source and column
    {units, sigma_units, rms_m, and with a constant: units_c, sigma_units_c, constant_m,
    sigma_constant_m, rms_c_m} (σ from the fit's residual scatter); ``"mean"`` per column."""
    cols = {"photo": np.array([r[2] for r in t2]), "vh": np.array([r[3] for r in t2])}
    cols["photo_minus_vh"] = cols["photo"] - cols["vh"]
    out = {"mean": {k: {"mean_m": float(y.mean()), "rms_m": float(y.std(ddof=1))} for k, y in cols.items()}}
    for src in SOURCES:
        by = summary[src.key]["slope_by_site_m"]
        sv = np.array([by.get(r[0], np.nan) for r in t2])
        if not np.all(np.isfinite(sv)) or not np.any(sv):
            continue
        varies = np.std(list(by.values())) > 0.2 * abs(np.mean(list(by.values())))
        out[src.key] = {"varies_over_sites": bool(varies)}
        for k, y in cols.items():
            x, sx, rms = _fit(sv[:, None], y)
            f = {"units": float(x[0]), "sigma_units": float(sx[0]), "rms_m": float(rms)}
            if varies:
                x, sx, rms = _fit(np.column_stack([sv, np.ones_like(sv)]), y)
                f |= {"units_c": float(x[0]), "sigma_units_c": float(sx[0]), "constant_m": float(x[1]),
                      "sigma_constant_m": float(sx[1]), "rms_c_m": float(rms)}
            out[src.key][k] = f
    return out


# --- writing -------------------------------------------------------------------------------------

def _fmt_units(x, s):
    return "—" if not np.isfinite(x) else f"{x:+.3g} × {s.unit_label}"


def _fit_cell(pat, key, col="photo"):
    f = pat.get(key, {}).get(col)
    if not f:
        return "—"
    text = f"{f['units']:+.3g} ± {f['sigma_units']:.2g} (rms {f['rms_m']:.0f} m)"
    if "units_c" in f:
        text += (f"; beside a constant {f['constant_m']:+.0f} ± {f['sigma_constant_m']:.0f} m: "
                 f"{f['units_c']:+.3g} ± {f['sigma_units_c']:.2g} (rms {f['rms_c_m']:.0f} m)")
    return text


def rst_table(summary, checks, t2, pat):
    """The documentation's table (reStructuredText list-table)."""
    d = np.array([r[2] for r in t2])
    v = np.array([r[3] for r in t2])
    lines = [f".. Written by `python bench/jones_offset.py --docs`; do not edit.", "",
             f"Table II against LOLA LDEM_4 ({len(t2)} points): photogrammetric {d.mean():+.0f} m (sd {d.std(ddof=1):.0f} m, "
             f"standard error {d.std(ddof=1) / np.sqrt(d.size):.0f} m); V/H sensor {v.mean():+.0f} m (sd {v.std(ddof=1):.0f} m); "
             f"photogrammetric − V/H {(d - v).mean():+.0f} m.", "",
             ".. list-table:: Site-mean radius change per unit of each source (Table II weights), the "
             "magnitude that gives −309 m, and what Jones' own figures would have shown at it",
             "   :header-rows: 1", "   :widths: 20 8 11 11 14 9 20 24", "",
             "   * - source", "     - unit", "     - ∂r̄/∂source (m per unit)", "     - curvature (m per unit²)",
             "     - magnitude for −309 m", "     - χ²/n there",
             "     - its site pattern fitted to Table II (units)",
             "     - 1967 magnitude (source)"]
    none = checks["none"]
    lines += ["   * - none (Jones' conditions: truncated times, 4 m)", "     - —", "     - —", "     - —",
              "     - —", f"     - {none['chi2']:.2f}",
              f"     - the mean alone: rms {pat['mean']['photo']['rms_m']:.0f} m", "     - —"]
    for k, label, plaus in (("truncation_m", "times truncated to 0.1 s (+0.05 s, step 6)",
                             "0.1 s (Jones, 'Accuracy of analysis')"),
                            ("pointing_m", "pointing noise 4 m", "4 m (SPEC error budget)")):
        t = summary[k]
        lines += [f"   * - {label}", "     - on", f"     - {t['mean']:+.1f} (sd {t['sd'] or float('nan'):.1f}, {t['n']} runs)",
                  "     - —", "     - —", "     - —", "     - —", f"     - {plaus}"]
    for s in SOURCES:
        x = summary[s.key]
        c = checks.get(s.key, {})
        lines += [f"   * - {s.label}", f"     - {s.unit_label}", f"     - {x['slope_m']:+.2f}",
                  f"     - {x['curvature_m']:+.2f}", f"     - {_fmt_units(x['needed_units'], s)}",
                  (f"     - {c['chi2']:.2f}" if "chi2" in c else "     - —")
                  + (f" (refused on {len(c['refused'])} sites)" if c.get("refused") else ""),
                  f"     - {_fit_cell(pat, s.key)}",
                  f"     - {s.plausible}"]
    c = pat.get("clock")
    if c:
        lines += ["", ".. list-table:: Table II's offsets from LOLA fitted by the clock's site pattern (the spacecraft's "
                  "radial velocity) beside a constant", "   :header-rows: 1", "",
                  "   * - radii", "     - mean alone (m)", "     - clock pattern: s per unit (s)", "     - constant (m)",
                  "     - rms (m), mean alone → with the pattern"]
        for col, label in (("photo", "photogrammetric − LOLA"), ("vh", "V/H sensor − LOLA"),
                           ("photo_minus_vh", "photogrammetric − V/H")):
            f, m = c[col], pat["mean"][col]
            lines += [f"   * - {label}", f"     - {m['mean_m']:+.0f}", f"     - {f['units_c']:+.2f} ± {f['sigma_units_c']:.2f}",
                      f"     - {f['constant_m']:+.0f} ± {f['sigma_constant_m']:.0f}", f"     - {m['rms_m']:.0f} → {f['rms_c_m']:.0f}"]
    return "\n".join(lines) + "\n"


def figure(summary, t2, path):
    """Left: Table II against LOLA; right: the magnitude each source needs, in units of its 1967 one."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    x = np.arange(len(t2))
    a1.axhline(0, color="0.6", lw=0.8)
    a1.plot(x, [r[2] for r in t2], "o", label="photogrammetric (Jones) − LOLA")
    a1.plot(x, [r[3] for r in t2], "s", mfc="none", label="V/H sensor − LOLA")
    a1.axhline(np.mean([r[2] for r in t2]), color="C0", ls="--", lw=1)
    a1.axhline(np.mean([r[3] for r in t2]), color="C1", ls="--", lw=1)
    a1.set_xticks(x, [f"{r[0]}·{r[1]}" for r in t2], rotation=70, fontsize=7)
    a1.set_ylabel("radius − LOLA LDEM_4 (m)")
    a1.set_title("Jones 1969 Table II against LOLA")
    a1.legend(fontsize=8)
    rows = [(s.label, abs(summary[s.key]["needed_units"]) / s.plausible_units) for s in SOURCES
            if s.plausible_units and np.isfinite(summary[s.key]["needed_units"])]
    rows += [(f"{s.label} [{s.unit_label}]", abs(summary[s.key]["needed_units"])) for s in SOURCES
             if not s.plausible_units and np.isfinite(summary[s.key]["needed_units"])]
    y = np.arange(len(rows))
    a2.barh(y, [r[1] for r in rows], color=["C2" if i < sum(1 for s in SOURCES if s.plausible_units) else "0.6"
                                              for i in range(len(rows))])
    a2.set_xscale("log")
    a2.axvline(1.0, color="k", lw=0.8)
    a2.set_yticks(y, [r[0] for r in rows], fontsize=8)
    a2.invert_yaxis()
    a2.set_xlabel("magnitude for −309 m")
    a2.set_title("What each source would need\n(green: × its 1967 magnitude; gray: in the unit named)", fontsize=10)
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
        print(f"{s.key:14s} slope {x['slope_m']:+8.2f} m/({s.unit_label})  curvature {x['curvature_m']:+7.2f}  "
              f"needed {_fmt_units(x['needed_units'], s):>18s}  at it: change {c.get('change_m', np.nan):+7.1f} m, "
              f"χ²/n {c.get('chi2', np.nan):.2f}, IP-9.2 σ≤25 m {c.get('sd25', np.nan):.0f} %, >85 m {c.get('sd85', np.nan):.0f} %"
              + (f"; refused on {', '.join(c['refused'])}" if c.get("refused") else ""))
    n = combined["none"]
    print(f"none (Jones' conditions): bias {n['bias_m']:+.1f} m, χ²/n {n['chi2']:.2f}, "
          f"IP-9.2 σ≤25 m {n.get('sd25', np.nan):.0f} %, >85 m {n.get('sd85', np.nan):.0f} %")
    pat = pattern_fit(summary, t2)
    for k in pat:
        if k != "mean":
            for col in ("photo", "vh", "photo_minus_vh"):
                print(f"{k:14s} {col:15s} Table II fitted by its site pattern: {_fit_cell(pat, k, col)}  "
                      f"(the mean alone: {pat['mean'][col]['mean_m']:+.0f} m, rms {pat['mean'][col]['rms_m']:.0f} m)")
    doc = {"pattern_fit": pat, "table_ii": t2, "weights": weights, "runs": results, "summary": summary, "checks": checks,
           "checks_combined": combined}
    (out / "jones_offset.json").write_text(json.dumps(doc, indent=1, default=float) + "\n")
    figure(summary, t2, out / "jones_offset.png")
    (out / "jones_offset_table.rst").write_text(rst_table(summary, combined, t2, pat))
    if a.docs:
        guide = Path(__file__).resolve().parents[1] / "docs" / "guide"
        shutil.copyfile(out / "jones_offset.png", guide / "jones_offset.png")
        shutil.copyfile(out / "jones_offset_table.rst", guide / "jones_offset_table.rst")
    print(f"wrote {out}/jones_offset.json, .png, _table.rst")


if __name__ == "__main__":
    main()
