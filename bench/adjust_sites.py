"""Issue 11's study: each sample site reduced both ways — Jones' reduction and the bundle adjustment
with the stations bound to each sequence's orbit (Light 1972b), the attitude per sequence or per
photograph (``lunarshape adjust``'s block, :mod:`pipeline.bundle.siteblock`).

    python bench/adjust_sites.py [--sites IP-5 …] [--times exact truncated] [--seeds 1 2]
                                 [--timing auto|independent|cycle] [--json F]

Per site and timing: the mean radius of the features against the truth surface at them and its σ
(both the error model's, not scaled by σ̂₀: Jones' propagated σ_site; the bundle's √(hᵀN⁻¹h) of the
mean radius, h its gradient in the points), the per-feature radius RMS against the truth, and χ²/n of the radius errors against each
method's full covariance (1 when the error model holds).
"""
import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from pipeline.commands.adjust_site import AdjustOptions, bundle_of
from pipeline.io.samples import sample_sites
from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate


def _scores(radii, true_r):
    err = (radii.radius_km - true_r) * 1e3
    return {"mean_error_m": float(err.mean()), "sigma_site_mean_m": float(radii.sigma_site_mean_m),
            "radius_rms_m": float(np.sqrt(np.mean(err ** 2))), "chi2_per_feature": float(radii.chi2(err) / err.size)}


def study(site, exact, seed, root, timing="auto"):
    d = simulate(site, Path(root) / f"{site}-{int(exact)}-{seed}", SimOptions(seed=seed, truncate_times=not exact))
    truth = json.loads((d / "truth.json").read_text())
    red = reduce_site(d, ReduceOptions(charts=False, progress=False))
    true_r = np.array([truth["features"][str(f)]["radius_km"] for f in red.feature_ids[red.radii.feature]])
    out = {"site": site, "exact_times": exact, "seed": seed, "features": int(true_r.size),
           "jones": _scores(red.radii, true_r)}
    for per in ("sequence", "photograph"):
        b = bundle_of(red, d, AdjustOptions(per=per, charts=False, progress=False, timing=timing))
        tb = np.array([truth["features"][str(f)]["radius_km"] for f in b.feature_ids])
        out[f"bundle_per_{per}"] = dict(_scores(b.radii, tb), converged=b.summary["converged"],
                                        sigma0=b.summary["sigma0"], iterations=b.summary["iterations"],
                                        clock_bias_s=[p["time_bias_s"] for p in b.document["passes"]],
                                        timing=[p["timing"] for p in b.document["passes"]])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sites", nargs="+", default=sample_sites())
    ap.add_argument("--times", nargs="+", choices=["exact", "truncated"], default=["exact", "truncated"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--timing", choices=("auto", "independent", "cycle"), default="auto",
                    help="the bundle's time model (lunarshape adjust --timing; auto: the camera cycle the "
                         "simulated sites declare)")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as root:
        for site in a.sites:
            for times in a.times:
                for seed in a.seeds:
                    r = study(site, times == "exact", seed, root, a.timing)
                    rows.append(r)
                    j = r["jones"]
                    line = (f"{site:7s} {times:9s} seed {seed}: Jones {j['mean_error_m']:+7.1f} m "
                            f"(σ {j['sigma_site_mean_m']:5.1f}) rms {j['radius_rms_m']:6.1f} χ² {j['chi2_per_feature']:.2f}")
                    for per in ("sequence", "photograph"):
                        b = r[f"bundle_per_{per}"]
                        line += (f" | bundle/{per[:5]} {b['mean_error_m']:+7.1f} m (σ {b['sigma_site_mean_m']:5.1f}) "
                                 f"rms {b['radius_rms_m']:6.1f} χ² {b['chi2_per_feature']:.2f} σ₀ {b['sigma0']:.2f}"
                                 f"{'' if b['converged'] else ' NOT CONVERGED'}")
                    print(line, flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
