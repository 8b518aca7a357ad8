"""Benchmark: Jones' attitude fit and radii on IP-9.2 (the largest site) at ×1, ×4, ×16 features.

Every scale runs in its own process (so that its peak memory is its own), three times; medians are
reported. Beside it, in the same process at ×1, the same condition equations minimised by
scipy.optimize.least_squares with a finite-difference Jacobian — the baseline that analytic
partials and the normal-equation assembly are measured against.

    python bench/bench_attitude.py --out out/bench [--scales 1 4 16] [--repeats 3]
"""
import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def child(scale, repeats, with_baseline):
    from pipeline.jones.attitude import (build_combinations, condition_terms, jones_weights, normal_coordinates,
                                   solve_attitude)
    from pipeline.jones.radii import feature_coordinates
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    from pipeline.synthetic.simulate import SimOptions, simulate
    with tempfile.TemporaryDirectory() as tmp:
        d = simulate("IP-9.2", Path(tmp) / "site", SimOptions(seed=1, truncate_times=False, feature_scale=scale))
        red = reduce_site(d, ReduceOptions(charts=False, screen_passes=0))
    obs, geom = red.observations, red.geometry
    n_seq = len(red.sequences)
    times_fit, times_radii = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = solve_attitude(obs, geom, n_seq, solve_roll=True)
        t1 = time.perf_counter()
        feature_coordinates(obs, geom, res.angles_rad, red.site.datum_position_km, red.M,
                            (res.sensitivity_readings, res.sensitivity_times))
        t2 = time.perf_counter()
        times_fit.append(t1 - t0)
        times_radii.append(t2 - t1)
    out = {"scale": scale, "n_features": int(red.radii.radius_km.size), "n_readings": int(obs.a_mm.size),
           "n_condition_equations": res.n_equations, "iterations": len(res.history),
           "fit_s_median": float(np.median(times_fit)), "radii_s_median": float(np.median(times_radii)),
           "fit_s_all": times_fit, "radii_s_all": times_radii}
    if with_baseline:
        from scipy.optimize import least_squares
        comb = build_combinations(obs, geom)

        def fun(x):
            q, _, _ = normal_coordinates(obs, x.reshape(n_seq, 3), geom, derivatives=False)
            t = condition_terms(q, comb, obs, geom.position_km)
            w = np.sqrt(jones_weights(obs, comb, geom, t.H))
            return (t.e * w).ravel()
        tb = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sol = least_squares(fun, np.zeros(3 * n_seq), method="trf", x_scale=1e-3, xtol=1e-12, ftol=1e-12)
            tb.append(time.perf_counter() - t0)
        out["baseline_least_squares_fd_s_median"] = float(np.median(tb))
        out["baseline_max_angle_difference_rad"] = float(np.abs(sol.x.reshape(n_seq, 3) - res.angles_rad).max())
        out["baseline_nfev"] = int(sol.nfev)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--scales", type=float, nargs="+", default=[1, 4, 16])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--child", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        return child(a.child, a.repeats, a.baseline)
    rows = []
    for s in a.scales:
        cmd = [sys.executable, __file__, "--child", str(s), "--repeats", str(a.repeats)]
        if s == a.scales[0]:
            cmd.append("--baseline")
        p = subprocess.run(cmd, capture_output=True, text=True, check=True)
        rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"×{s:g}: {r['n_features']} features, {r['n_readings']} readings, "
              f"{r['n_condition_equations']} condition equations, {r['iterations']} iterations: "
              f"fit {r['fit_s_median']:.2f} s, radii {r['radii_s_median']:.3f} s (medians of {a.repeats}), "
              f"{1e6 * r['fit_s_median'] / r['n_condition_equations']:.2f} µs per equation, "
              f"peak RSS {r['peak_rss_mb']:.0f} MB", flush=True)
    base = rows[0]
    for r in rows:
        r["equations_ratio"] = r["n_condition_equations"] / base["n_condition_equations"]
        r["fit_time_ratio"] = r["fit_s_median"] / base["fit_s_median"]
    print("scaling (time ratio / equation ratio, 1 = linear): " +
          ", ".join(f"×{r['scale']:g}: {r['fit_time_ratio'] / r['equations_ratio']:.2f}" for r in rows))
    if "baseline_least_squares_fd_s_median" in base:
        print(f"baseline at ×{base['scale']:g}: scipy least_squares (finite-difference Jacobian) "
              f"{base['baseline_least_squares_fd_s_median']:.2f} s vs ours {base['fit_s_median']:.2f} s "
              f"(ratio {base['baseline_least_squares_fd_s_median'] / base['fit_s_median']:.1f}; ours also gives "
              f"the sandwich covariance); angles agree to {base['baseline_max_angle_difference_rad']:.1e} rad")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_attitude.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out / 'bench_attitude.json'}")


if __name__ == "__main__":
    main()
