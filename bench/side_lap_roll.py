"""What limits a side-lapping site's mean radius with truncated times: the sequences' relative roll.

    python bench/side_lap_roll.py [--site IP-9.2] [--seed 1]

The site is simulated (truncated times), reduced by Jones' method, then adjusted by the bundle
(attitude per sequence, stations bound to the orbits) three times on the same readings: the rolls
as the data leave them (Jones solves them on a side-lapping site), held at Jones' estimate, and
held at the simulation's true rolls (what a perfect stellar camera would give; Lunar Orbiter had
none); then the rolls observed a priori to σ = 1″ … 60″ (σ_site only: what an attitude
observation of that σ would buy; Light 1972b's stellar camera gave 15–30″).
Printed: the features on both sequences, and for each case the site mean's error against the
truth surface at the features, its σ_site and the per-feature radius RMS (m). A relative roll δ of
two sequences a base B apart at height H moves the intersected heights by about H²/B·δ.
"""
import numpy as np

from pipeline.commands.adjust_site import site_block_of
from pipeline.bundle.siteblock import adjust_site, site_results
from truncated_site import arguments, reduced_site

ARCSEC_RAD = np.pi / (180 * 3600)


def main(argv=None):
    a = arguments(__doc__, argv)
    with reduced_site(a.site, a.seed) as (_, truth, red):
        pass                   # the reduction lives in memory: its directory is not needed after it
    fids = red.feature_ids[red.radii.feature]
    true_r = np.array([truth["features"][str(f)]["radius_km"] for f in fids])
    seq_of = red.site.sequence_of
    obs = red.observations
    seqs = {}
    for ph, fe in zip(obs.photo, obs.feature):
        seqs.setdefault(int(fe), set()).add(seq_of[red.photo_ids[ph]])
    both = sum(len(seqs.get(int(f), ())) > 1 for f in red.radii.feature)
    print(f"{a.site} seed {a.seed}, truncated times: {both} of {fids.size} features on more than one sequence; "
          f"rolls solved by Jones: {red.attitude.solved[:, 2].tolist()}")
    err_j = (red.radii.radius_km - true_r) * 1e3
    print(f"  Jones                        mean {err_j.mean():+7.1f} m  σ_site {red.radii.sigma_site_mean_m:5.1f} m  "
          f"rms {np.sqrt(np.mean(err_j ** 2)):5.1f} m")
    held = np.ones(len(red.site.sequences), bool)
    true_att = red.attitude.angles_rad.copy()
    true_att[:, 2] = [truth["attitude"][s]["roll_rad"] for s in red.site.sequences]
    for label, kw in (("bundle, rolls free", {}),
                      ("bundle, rolls held at Jones'", {"hold_roll": held}),
                      ("bundle, rolls held at truth", {"hold_roll": held, "attitude_rad": true_att})):
        sb = site_block_of(red, **kw)
        res = adjust_site(sb)
        sr = site_results(sb, res)
        err = (sr.radius_km - true_r) * 1e3
        print(f"  {label:28s} mean {err.mean():+7.1f} m  σ_site {sr.sigma_site_mean_m:5.1f} m  "
              f"rms {np.sqrt(np.mean(err ** 2)):5.1f} m  σ₀ {res.sigma0:.3f}")
    print("  rolls observed a priori to σ (the covariance only):")
    for arcsec in (1, 3, 5, 10, 15, 30, 60):
        sb = site_block_of(red, hold_roll=held, attitude_rad=true_att, roll_sigma_rad=arcsec * ARCSEC_RAD)
        sr = site_results(sb, adjust_site(sb))
        print(f"    σ_roll a priori {arcsec:3d}″: σ_site {sr.sigma_site_mean_m:5.1f} m, σ of the rolls after "
              + ", ".join(f"{x / ARCSEC_RAD:.1f}″" for x in sr.sigma_angles_rad[:, 2]))


if __name__ == "__main__":
    main()
