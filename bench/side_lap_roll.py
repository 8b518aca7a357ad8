"""What limits a side-lapping site's mean radius with truncated times: the sequences' relative roll.

    python bench/side_lap_roll.py [--site IP-9.2] [--seed 1]

The site is simulated (truncated times), reduced by Jones' method, then adjusted by the bundle
(attitude per sequence, stations bound to the orbits) twice on the same readings: the rolls as
the data leave them (Jones solves them on a side-lapping site), and held at Jones' estimate.
Printed: the features on both sequences, and for each case the site mean's error against the
truth surface at the features, its σ_site and the per-feature radius RMS (m). A relative roll δ of
two sequences a base B apart at height H moves the intersected heights by about H²/B·δ.
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from pipeline.bundle.siteblock import adjust_site, site_block, site_results  # noqa: E402
from truncated_site import arguments, reduced_site  # noqa: E402


def main(argv=None):
    a = arguments(__doc__, argv)
    with reduced_site(a.site, a.seed) as (_, truth, red):
        pass                   # the reduction lives in memory: its directory is not needed after it
    obs, rad = red.observations, red.radii
    row_of = -np.ones(int(obs.feature.max()) + 1, int)
    row_of[rad.feature] = np.arange(rad.feature.size)
    keep = row_of[obs.feature] >= 0
    fids = red.feature_ids[rad.feature]
    true_r = np.array([truth["features"][str(f)]["radius_km"] for f in fids])
    seq_of = {p: s for s, ps in red.site.sequences.items() for p in ps}
    seqs = {}
    for ph, fe in zip(obs.photo[keep], row_of[obs.feature[keep]]):
        seqs.setdefault(int(fe), set()).add(seq_of[red.photo_ids[ph]])
    both = sum(len(v) > 1 for v in seqs.values())
    print(f"{a.site} seed {a.seed}, truncated times: {both} of {len(seqs)} features on more than one sequence; "
          f"rolls solved by Jones: {red.attitude.solved[:, 2].tolist()}")
    err_j = (rad.radius_km - true_r) * 1e3
    print(f"  Jones                        mean {err_j.mean():+7.1f} m  σ_site {rad.sigma_site_mean_m:5.1f} m  "
          f"rms {np.sqrt(np.mean(err_j ** 2)):5.1f} m")
    for label, hold in (("bundle, rolls free", ~red.attitude.solved[:, 2]),
                        ("bundle, rolls held at Jones'", np.ones(len(red.site.sequences), bool))):
        sb = site_block(red.site, red.states, red.M, obs.photo[keep], row_of[obs.feature[keep]], obs.a_mm[keep],
                        obs.b_mm[keep], obs.sigma_mm[keep], red.attitude.angles_rad, rad.xyz_km, red.photo_ids,
                        fids, per="sequence", hold_roll=hold, line=red.observation_line[keep])
        res = adjust_site(sb)
        sr = site_results(sb, res)
        err = (sr.radius_km - true_r) * 1e3
        print(f"  {label:28s} mean {err.mean():+7.1f} m  σ_site {sr.sigma_site_mean_m:5.1f} m  "
              f"rms {np.sqrt(np.mean(err ** 2)):5.1f} m  σ₀ {res.sigma0:.3f}")


if __name__ == "__main__":
    main()
