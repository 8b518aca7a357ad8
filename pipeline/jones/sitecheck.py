"""Consistency of a site's states: the datum against its photograph's row, each sequence on one orbit.

A Lunar Orbiter sequence is a few minutes of one pass; over that time the spacecraft follows a
two-body orbit to well under a kilometre (mascon and J2 accelerations of ~10⁻⁶ km s⁻² move it by
≲ 0.1 km in 300 s), so a state that lies farther than ``tolerance_km`` from the orbit through the
other states of its sequence is a wrong row, not an orbit perturbation. Checked, each error naming
the file and line:

* exposure times increase along each sequence, in the order ``site.toml`` lists its photographs;
* the datum photograph's row agrees with ``[datum]``: its time within the declared truncation
  (plus 1 ms), its state on the orbit through the datum state;
* every state of the datum's sequence lies on the two-body orbit through ``[datum]``; every state
  of another sequence (another pass, e.g. the side-lapping B of IP-9.2) on the orbit through the
  state of that sequence with which most of the others agree.

Velocities are held to ``tolerance_km / 200 s`` (5 m/s for the default 1 km).
"""
import numpy as np

from pipeline.errors import InputError
from pipeline.geometry.orbit import propagate_each

DEFAULT_TOLERANCE_KM = 1.0


def _misfit(from_states, from_times_s, to_states, to_times_s):
    """Position (km) and velocity (km/s) misfit of each ``to`` state against the orbit through its
    ``from`` state (row by row, one integration for all)."""
    pred = propagate_each(from_states, to_times_s - from_times_s)
    return (np.linalg.norm(pred[:, :3] - to_states[:, :3], axis=1),
            np.linalg.norm(pred[:, 3:] - to_states[:, 3:], axis=1))


def check_site_states(site, states, tolerance_km=DEFAULT_TOLERANCE_KM):
    """Raise :class:`InputError` where the states of ``site`` are inconsistent (see module docstring)."""
    idx = states.index()
    path = states.path
    site_path = site.directory / "site.toml"
    v_tol = tolerance_km / 200.0
    for name, photos in site.sequences.items():
        rows = np.array([idx[p] for p in photos])
        t = states.time_s[rows]
        back = np.flatnonzero(np.diff(t) <= 0)
        if back.size:
            k = back[0] + 1
            raise InputError(path, f"photograph {photos[k]} at time_s {float(t[k])!r} is not later than {photos[k - 1]} "
                             f"({float(t[k - 1])!r}); expected times increasing along sequence {name} as site.toml "
                             "lists it", states.line[rows[k]])
        st = states.state[rows]
        if site.datum_photo in photos:
            j = idx[site.datum_photo]
            dt = states.time_s[j] - site.datum_time_s
            if abs(dt) > site.time_truncation_s + 1e-3:
                raise InputError(path, f"time_s of the datum photograph {site.datum_photo} differs from "
                                 f"site.toml [datum] time_s by {dt:+.4f} s; expected at most the declared "
                                 f"truncation ({site.time_truncation_s:g} s)", states.line[j])
            ref, t_ref, what = np.r_[site.datum_position_km, site.datum_velocity_km_s], site.datum_time_s, \
                f"the orbit through {site_path.name} [datum]"
        else:
            # the state most of the others agree with (a wrong row cannot pull the reference away)
            n = len(photos)
            ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
            i, j = ii.ravel(), jj.ravel()
            dp, _ = _misfit(st[i], t[i], st[j], t[j])
            k = int(np.argmin(np.median(dp.reshape(n, n), axis=1)))
            ref, t_ref, what = st[k], t[k], f"the orbit through the other states of sequence {name}"
        dp, dv = _misfit(np.repeat(ref[None, :], len(st), 0), np.full(len(t), t_ref), st, t)
        bad = np.flatnonzero((dp > tolerance_km) | (dv > v_tol))
        if bad.size:
            b = bad[np.argmax(dp[bad])]
            raise InputError(path, f"the state of photograph {photos[b]} lies {dp[b]:.3f} km "
                             f"({dv[b] * 1e3:.2f} m/s) from {what} at its time; expected within "
                             f"{tolerance_km:g} km ({v_tol * 1e3:g} m/s) — a wrong row, or a state of "
                             f"another orbit{'' if bad.size == 1 else f' ({bad.size} rows disagree)'}",
                             states.line[rows[b]])

