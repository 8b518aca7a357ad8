"""Each photograph's time correction against the truth, Jones' reduction and the bundle side by side.

    python bench/time_corrections.py [--site IP-9.2] [--seed 1]

The site is simulated with truncated times. Jones' correction is his step 6 (``attitude.dt_s``).
The bundle's is its station's offset from the site's state along the velocity, divided by the
speed. The truth is the true exposure time less the centred recorded one. A trend of the error
along a sequence is a scale error of its bases; it is what separates the two reductions' site
means on IP-9.2 (issue 11's note).
"""
import numpy as np

from pipeline.commands.adjust_site import AdjustOptions, bundle_of
from pipeline.geometry.orbit import at_exposure
from truncated_site import arguments, reduced_site


def main(argv=None):
    a = arguments(__doc__, argv)
    with reduced_site(a.site, a.seed) as (d, truth, jones):
        b = bundle_of(jones, d, AdjustOptions(charts=False, progress=False))
    states = jones.states
    st, t, _ = at_exposure(states.state, states.time_s, jones.site.time_truncation_s)
    print(f"{'photo':6s} {'true (s)':>9s} {'Jones − true':>13s} {'bundle − true':>14s}")
    for i, p in enumerate(states.photo_id):
        v = st[i, 3:]
        X = np.array(b.document["photographs"][p]["station_selenographic_km"])
        true = truth["photos"][p]["time_true_s"] - t[i]
        print(f"{p:6s} {true:+9.4f} {jones.attitude.dt_s[i] - true:+13.4f} {(X - st[i, :3]) @ v / (v @ v) - true:+14.4f}")


if __name__ == "__main__":
    main()
