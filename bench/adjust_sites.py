"""Issue 11's study: each sample site reduced both ways — Jones' reduction and the bundle adjustment
with the stations bound to each sequence's orbit (Light 1972b) and an attitude per photograph.

    python bench/adjust_sites.py [--sites IP-5 …] [--times exact truncated] [--seeds 1 2] [--json F]

Per site and timing: the mean radius of the features against the truth surface at them and its σ
(Jones: the error model's σ_site; bundle: σ₀² hᵀN⁻¹h of the mean radius, h its gradient in the
points), and the per-feature radius RMS against the truth, both ways.

The bundle's block: the readings as Jones' reduction corrected them for distortion (so the inner
cone is the camera's focal length, fixed); the stations from the site's states at the centred
exposure times; each sequence one pass — its state at the first exposure given (Table I, as
Jones takes it), a clock bias adjusted (observed to Δ/√12: the common part of the truncation
error, Jones' step 6), each station
within its own time error of the orbit (in track: v·Δ/√12, or v·5 ms for exact times; 1 m across);
the attitude either one per sequence as Jones (a group every photograph is held to within 1e-6 rad)
or one per photograph, started from Jones' attitude of its sequence; the points started from
Jones' radii. The block is adjusted in the site's local level frame (z up at the features'
centroid, about the Moon's centre), where φ, ω, κ are far from their gimbal lock.
"""
import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from pipeline.bundle.block import Block, Prior  # noqa: E402
from pipeline.bundle.orbitbound import Pass, covariance_from_orbit_terms  # noqa: E402
from pipeline.bundle.rotation import angles_of  # noqa: E402
from pipeline.bundle.solver import Options, adjust  # noqa: E402
from pipeline.io import read_site, read_states, sample_sites  # noqa: E402
from pipeline.measure_geometry import SiteGeometry  # noqa: E402
from pipeline.orbit import at_exposure  # noqa: E402
from pipeline.reduce import ReduceOptions, reduce_site  # noqa: E402
from pipeline.simulate import SimOptions, simulate  # noqa: E402


def local_frame(centre_km):
    z = centre_km / np.linalg.norm(centre_km)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])            # rows: east, north, up


def bundle_site(site_dir, red, per="sequence"):
    site = read_site(site_dir)
    states = read_states(Path(site_dir) / "states.csv", site)
    att = {s: tuple(red.attitude.angles_rad[i]) for i, s in enumerate(red.sequences)}
    g = SiteGeometry.of(site, states, att)
    pids = list(red.photo_ids)
    obs = red.observations
    rad = red.radii
    row_of = -np.ones(int(obs.feature.max()) + 1, int)
    row_of[rad.feature] = np.arange(rad.feature.size)
    keep = row_of[obs.feature] >= 0
    Rl = local_frame(rad.xyz_km.mean(0))
    T = np.array([g.rotations[p].T @ g.M @ Rl.T for p in pids])           # local → camera
    st = np.array([g.stations_km[p] for p in pids])
    ext = np.c_[angles_of(T), st @ Rl.T]
    pts = rad.xyz_km @ Rl.T
    b = Block(obs.photo[keep], row_of[obs.feature[keep]], np.c_[obs.a_mm[keep], obs.b_mm[keep]], obs.sigma_mm[keep],
              [0, 0, site.camera.focal_mm, 0, 0, 0, 0, 0], ext, pts, inner_free=np.zeros(8, bool),
              photo_ids=pids, point_ids=[str(red.feature_ids[f]) for f in rad.feature])
    stt, t, _ = at_exposure(states.state, states.time_s, site.time_truncation_s)
    index = {p: i for i, p in enumerate(states.photo_id)}
    sig_t = max(float(site.time_truncation_s or 0.0) / np.sqrt(12.0), 0.005)
    for name, ps in site.sequences.items():
        ps = [p for p in ps if p in pids]
        k = [pids.index(p) for p in ps]
        i0 = index[ps[0]]
        speed = np.linalg.norm(stt[i0, 3:])
        cov = covariance_from_orbit_terms(np.diag([(speed * sig_t) ** 2, 1e-3 ** 2, 1e-3 ** 2]),
                                          stt[i0, :3] @ Rl.T, stt[i0, 3:] @ Rl.T)
        value = np.r_[stt[i0], 0.0, 0.0]
        # the Table I state as Jones takes it (given); the clock's bias free, observed to Δ/√12
        prior_cov = np.diag([1.0] * 6 + [sig_t ** 2, 1.0])
        b.passes.append(Pass(k, [t[index[p]] for p in ps], t[i0], value, free=np.r_[np.zeros(6, bool), True, False],
                             prior=Prior.from_covariance(value, prior_cov), station_cov_km2=cov, frame=Rl,
                             name=name))
    if per == "sequence":
        # Jones' one attitude per sequence, as a parameter group: every photograph of the sequence
        # held to it (T_i = C · I ± 1e-6 rad), C started from the first photograph's
        from pipeline.bundle.stellar import StellarAttitudes
        groups = []
        for name, ps in site.sequences.items():
            k = np.array([pids.index(p) for p in ps if p in pids])
            groups.append(StellarAttitudes(k, np.repeat(np.eye(3)[None], k.size, 0), 1e-6, ext[k[0], :3]))
        b.stellar = groups
    res = adjust(b, Options(datum="none"))
    P = res.block.points
    r = np.linalg.norm(P, axis=1)
    h = P / r[:, None] / len(r)                                           # ∂(mean radius)/∂points
    var = res.reduced.functional_variance(res.factor.solve, h, b.n_photos)
    return {"converged": bool(res.converged), "sigma0": float(res.sigma0), "iterations": len(res.history),
            "mean_radius_km": float(r.mean()), "sigma_site_mean_m": float(res.sigma0 * np.sqrt(var) * 1e3),
            "radius_km": r, "clock_bias_s": [float(ps.value[6]) for ps in res.block.passes]}


def study(site, exact, seed, root):
    d = simulate(site, Path(root) / f"{site}-{int(exact)}-{seed}", SimOptions(seed=seed, truncate_times=not exact))
    truth = json.loads((d / "truth.json").read_text())
    red = reduce_site(d, ReduceOptions(charts=False, progress=False))
    true_r = np.array([truth["features"][str(f)]["radius_km"] for f in red.feature_ids[red.radii.feature]])
    jr = red.radii.radius_km
    out = {"site": site, "exact_times": exact, "seed": seed, "features": int(jr.size),
           "jones": {"mean_error_m": float((jr.mean() - true_r.mean()) * 1e3),
                     "sigma_site_mean_m": float(red.radii.sigma_site_mean_m),
                     "radius_rms_m": float(np.sqrt(np.mean((jr - true_r) ** 2)) * 1e3)}}
    for per in ("sequence", "photograph"):
        bd = bundle_site(d, red, per)
        br = bd.pop("radius_km")
        bd.update(mean_error_m=float((br.mean() - true_r.mean()) * 1e3),
                  radius_rms_m=float(np.sqrt(np.mean((br - true_r) ** 2)) * 1e3))
        out[f"bundle_per_{per}"] = bd
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sites", nargs="+", default=sample_sites())
    ap.add_argument("--times", nargs="+", choices=["exact", "truncated"], default=["exact", "truncated"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as root:
        for site in a.sites:
            for times in a.times:
                for seed in a.seeds:
                    r = study(site, times == "exact", seed, root)
                    rows.append(r)
                    j = r["jones"]
                    line = (f"{site:7s} {times:9s} seed {seed}: Jones {j['mean_error_m']:+7.1f} m "
                            f"(σ {j['sigma_site_mean_m']:5.1f}) rms {j['radius_rms_m']:6.1f}")
                    for per in ("sequence", "photograph"):
                        b = r[f"bundle_per_{per}"]
                        line += (f" | bundle/{per[:5]} {b['mean_error_m']:+7.1f} m (σ {b['sigma_site_mean_m']:5.1f}) "
                                 f"rms {b['radius_rms_m']:6.1f} σ₀ {b['sigma0']:.2f}"
                                 f"{'' if b['converged'] else ' NOT CONVERGED'}")
                    print(line, flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
