"""A Lunar Orbiter site as a bundle block: stations bound to each sequence's orbit, attitude per
sequence (as Jones) or per photograph, points free — and the block's results in Jones' terms.

The block (:func:`site_block`) is built from the site's files and a start (an attitude per
sequence and a ground point per feature, e.g. Jones' reduction of the same readings):

* **Frame.** The site's local level frame (:func:`local_frame`: rows east, north, up at the
  features' centroid, about the Moon's centre), so radii are unchanged and φ, ω, κ of a
  near-vertical camera are far from their gimbal lock (φ = ±90°, which a nadir camera near 0°
  longitude reaches in the Moon-centred frame).
* **Readings.** (a, b) mm with the lens distortion already removed (the inner cone is the
  camera's focal length, fixed): the readings Jones' reduction corrected.
  The camera frame is the bundle's (Kenefick 1971 eq. 1, x = −c·U/W); Jones' image vector
  (a, b, −f) is the same frame, so the orientation of a photograph is T = Rᵀ M L ᵀ
  (local → selenographic → moon-stabilized → camera; R of Jones 1969 eq. 9, M the
  moon-stabilized matrix, L the local frame).
* **Stations.** Each sequence is one pass (:class:`~.orbitbound.Pass`): its state at the first
  exposure given (Table I, as Jones takes it), a clock bias β adjusted and observed a priori to
  Δ/√(12 N) (the common part of the truncation error, Jones' step 6: the mean of the pass's N
  independent errors, each uniform over Δ after Jones' +Δ/2), and each station within its own
  time error of the orbit (in track v·σ_t with σ_t = Δ/√12; times the site declares exact are
  taken as exact, as Jones takes them, to 0.1 ms; 0.1 m across and radially) — Light 1972b eq. 5c.
  With ``timing="cycle"`` (a site whose camera exposed each sequence on one constant interval)
  the exposures are instead on the cycle τ₀ + τ₁ k the truncated times bound (:mod:`.cycle`):
  the stations at its centroid, the clock bias and rate adjusted and observed with the
  polygon's covariance, each station within 0.1 ms of its time.
* **Attitude.** ``per="sequence"``: one attitude per sequence as a parameter group (a
  :class:`~.stellar.StellarAttitudes` whose "stellar" rotations are the identity), every
  photograph of the sequence held to it within 1e-6 rad; ``per="photograph"``: every photograph's
  φ, ω, κ free, started from its sequence's. Where Jones holds a sequence's roll (one sequence
  cannot observe it), the bundle holds it too (``hold_roll``: a rank-one prior on the roll's
  combination of φ, ω, κ); left free, the roll's σ (~1e-3 rad on an 80 mm strip) tilts the whole
  site across the track — measured: per-feature RMS 114.6 m free against 9.9 m held on IP-5 with
  one attitude per photograph.

Results (:func:`site_results`) come back in Jones' terms: selenographic coordinates, latitude,
longitude and radius of each feature with its σ (the radial cofactor uᵀQ_pp u of the points'
posterior covariance, split into the part of its own readings uᵀV⁻¹u and the part common to the
site through the cameras), σ of the mean radius (√(hᵀN⁻¹h)), and swing, tilt, roll of each
sequence or photograph (:func:`pipeline.geometry.camera.jones_angles`) with σ propagated from the
orientation's covariance. The radii's σ are, as Jones' (``sigma_site_mean_m`` "from the error
model"), those of the stated reading σ: not scaled by the adjustment's σ̂₀, which is reported
beside them (its χ² test says whether the stated σ hold). Scaled, the two methods' σ_site would
differ by each run's chance σ̂₀ (0.96–1.03 over the six sites), not by what they know.

References
----------
Jones 1969, "Theory" (eq. 9: swing, tilt, roll; step 6: the time correction).
Light 1972b, eq. 5c (stations bound to the orbit).
Kenefick, Gyer & Harp 1971, §2.2 (points eliminated; their posterior covariance).
"""
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.camera import jones_angles, jones_angles_jacobian, rotation
from pipeline.geometry.frames import latlon_radius
from pipeline.geometry.orbit import at_exposure
from pipeline.bundle.block import Block, Prior
from pipeline.bundle.cycle import cycle_posterior
from pipeline.bundle.orbitbound import PASS, Pass, covariance_from_orbit_terms
from pipeline.bundle.rotation import angles_of, orientation_derivatives
from pipeline.bundle.solver import Options, adjust
from pipeline.bundle.stellar import StellarAttitudes

#: how closely each photograph is held to its sequence's attitude with ``per="sequence"`` (rad)
SEQUENCE_TIE_RAD = 1e-6
#: a-priori σ of a station off its orbit across the track and radially (km): Jones takes the
#: stations as on the Table I orbit (exact), as the exact times' 0.1 ms put them in track (0.16 m).
#: With 1 m, the bundle's σ_site with exact times was 1.02–1.07× Jones' from this alone (measured
#: on the six sites: the stations' radial σ / √N added to the site mean)
STATION_CROSS_KM = 1e-4
#: σ of an exposure time the site declares exact (no truncation): taken as exact, as Jones does (s)
EXACT_TIME_SIGMA_S = 1e-4
ATTITUDE_MODES = ("sequence", "photograph")
#: the exposure times' errors: independent (Jones: σ Δ/√12 each), or on one camera cycle per
#: sequence, bounded by the truncation (:mod:`.cycle`)
TIMING_MODELS = ("independent", "cycle")


def local_frame(centre_km):
    """Rows: east, north, up (unit vectors, selenographic) at ``centre_km``; a point's local
    coordinates are ``X_sel @ L.T``. Undefined at the poles (east is then any direction)."""
    c = np.asarray(centre_km, float)
    z = c / np.linalg.norm(c)
    x = np.cross([0.0, 0.0, 1.0], z)
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("a site at a pole has no east: its local level frame is undefined")
    x /= n
    return np.stack([x, np.cross(z, x), z])


@dataclass
class SiteBlock:
    """A site's block and what turns its results back into Jones' terms."""

    block: Block
    frame: np.ndarray          # L: rows east, north, up (selenographic)
    M: np.ndarray              # selenographic → moon-stabilized
    per: str
    sequences: list            # sequence names, in the site's order
    sequence_photos: list      # per sequence: the block's photograph indices
    time_sigma_s: float
    held_roll: np.ndarray = None   # per sequence: roll held at its start (Jones' assumption)
    timing: list = None            # per pass: the time model it got, "independent" or "cycle"


def site_block(site, states, M, photo, feature, a_mm, b_mm, sigma_mm, attitude_rad, points_km,
               photo_ids, feature_ids, per="sequence", hold_roll=None, line=None, roll_sigma_rad=None,
               timing="independent"):
    """The bundle block of a Lunar Orbiter site (see the module docstring).

    Parameters
    ----------
    site, states : the site (:func:`pipeline.io.site.read_site`) and its states (``read_states``).
    M : ndarray (3, 3)
        Selenographic → moon-stabilized (:func:`pipeline.geometry.frames.moon_stabilized_matrix`).
    photo, feature : ndarray of int (n,)
        Each reading's photograph (an index into ``photo_ids``, which follow ``states.photo_id``)
        and feature (an index into ``points_km``).
    a_mm, b_mm, sigma_mm : ndarray (n,)
        Readings with the lens distortion removed, and their σ per coordinate (mm).
    attitude_rad : ndarray (n_sequences, 3)
        Start swing, tilt, roll of each sequence (Jones 1969 eq. 9), in ``site.sequences`` order.
    points_km : ndarray (n_features, 3)
        Start ground points, selenographic (km).
    per : "sequence" | "photograph"
    line : ndarray of int (n,) or None
        Each reading's line in measurements.csv (named when a reading is rejected).
    hold_roll : sequence of bool (n_sequences,) or None
        Sequences whose roll is held at its start value, as Jones holds it where one sequence
        cannot observe it (:data:`ROLL_HOLD_RAD`: a prior on the one combination of φ, ω, κ that is
        the roll, the other two left free).
    roll_sigma_rad : float or None
        σ of a held roll's prior (default :data:`ROLL_HOLD_RAD`, held): a roll observed
        independently to that σ, e.g. by a stellar camera.
    timing : "independent" | "cycle"
        With truncated times, "cycle" puts each sequence's exposures on one constant interval
        bounded by the truncation (:func:`.cycle.cycle_posterior`; the stations at its centroid,
        the pass's clock bias and rate observed with its covariance); a sequence whose times fit
        no one cycle keeps the independent errors.
    """
    if per not in ATTITUDE_MODES:
        raise ValueError(f"per = {per!r}; expected one of {ATTITUDE_MODES}")
    pids = list(photo_ids)
    names = list(site.sequences)
    L = local_frame(np.mean(points_km, axis=0))
    st, t, _ = at_exposure(states.state, states.time_s, site.time_truncation_s)
    index = {p: i for i, p in enumerate(states.photo_id)}
    seq_of = site.sequence_of
    R = rotation(*np.asarray(attitude_rad, float)[[names.index(seq_of[p]) for p in pids]].T)  # camera → ms
    T = np.einsum("nba,bc,dc->nad", R, M, L)                                            # local → camera
    stations = np.array([st[index[p], :3] for p in pids]) @ L.T
    b = Block(photo, feature, np.c_[a_mm, b_mm], sigma_mm, [0, 0, site.camera.focal_mm, 0, 0, 0, 0, 0],
              np.c_[angles_of(T), stations], np.asarray(points_km, float) @ L.T, inner_free=np.zeros(8, bool),
              photo_ids=pids, point_ids=[str(f) for f in feature_ids], line=line)
    sig_t = max(float(site.time_truncation_s or 0.0) / np.sqrt(12.0), EXACT_TIME_SIGMA_S)
    if timing not in TIMING_MODELS:
        raise ValueError(f"timing = {timing!r}; expected one of {TIMING_MODELS}")
    seq_photos, timings = [], []
    for name in names:
        ps = [p for p in site.sequences[name] if p in index and p in pids]
        k = [pids.index(p) for p in ps]
        seq_photos.append(np.array(k, np.int64))
        if not ps:
            continue
        i0 = index[ps[0]]
        speed = float(np.linalg.norm(st[i0, 3:]))
        value = np.r_[st[i0], 0.0, 0.0]
        cyc = None
        if timing == "cycle" and site.time_truncation_s and len(ps) > 1:
            cyc = cycle_posterior([states.time_s[index[p]] for p in ps], site.time_truncation_s)
        timings.append("independent" if cyc is None else "cycle")
        if cyc is None:
            sig_in = sig_t
            times = [t[index[p]] for p in ps]
            # the Table I state as Jones takes it (given); the clock's bias free, observed to σ_t/√N: the mean
            # of N independent time errors (with σ_t, IP-9.2's site-mean RMS over 15 seeds was 7.6 m, not 7.3)
            prior = Prior.from_covariance(value, np.diag([1.0] * 6 + [sig_t ** 2 / len(ps), 1.0]))
            free = np.r_[np.zeros(6, bool), True, False]
        else:
            # the stations at the cycle's centroid; bias and rate free with the polygon's covariance
            sig_in = EXACT_TIME_SIGMA_S
            times = list(cyc.times_s)
            cov8 = np.eye(8)
            cov8[6:, 6:] = cyc.bias_rate_covariance(t[i0])
            prior = Prior.from_covariance(value, cov8)
            free = np.r_[np.zeros(6, bool), True, True]
        cov = covariance_from_orbit_terms(np.diag([(speed * sig_in) ** 2, STATION_CROSS_KM ** 2,
                                                   STATION_CROSS_KM ** 2]), st[i0, :3] @ L.T, st[i0, 3:] @ L.T)
        b.passes.append(Pass(k, times, t[i0], value, free=free, prior=prior, station_cov_km2=cov, frame=L, name=name))
    held = np.zeros(len(names), bool) if hold_roll is None else np.asarray(hold_roll, bool)
    sig_roll = ROLL_HOLD_RAD if roll_sigma_rad is None else float(roll_sigma_rad)
    if per == "sequence":
        b.stellar = []
        for i, k in enumerate(seq_photos):
            if not k.size:
                continue
            c0 = b.exterior[k[0], :3]
            b.stellar.append(StellarAttitudes(k, np.repeat(np.eye(3)[None], k.size, 0), SEQUENCE_TIE_RAD, c0,
                                              prior=_roll_prior(c0, M, L, sig_roll) if held[i] else None, tested=False))
    elif held.any():
        w = np.zeros((b.n_photos, 6, 6))
        for i in np.flatnonzero(held):
            for j in seq_photos[i]:
                w[j, :3, :3] = _roll_prior(b.exterior[j, :3], M, L, sig_roll).weight
        b.exterior_prior = Prior(b.exterior.copy(), w)
    return SiteBlock(b, L, np.asarray(M, float), per, names, seq_photos, sig_t, held, timings)


#: how closely a held roll is kept at its start value (rad)
ROLL_HOLD_RAD = 1e-6


def _roll_prior(angles, M, L, sigma_rad):
    """A prior holding Jones' roll of an orientation (φ, ω, κ, local → camera) at its value to
    ``sigma_rad``: the weight g gᵀ/σ² with g = ∂roll/∂(φ, ω, κ), rank one (swing and tilt not observed)."""
    _, J = _jones_of(np.asarray(angles, float)[None], M, L)
    g = J[0, 2]
    return Prior(np.asarray(angles, float).copy(), np.outer(g, g) / sigma_rad ** 2)


def adjust_site(sb, robust=None):
    """Adjust a :class:`SiteBlock` (the passes' a-priori observations fix the datum); every
    photograph's covariance is kept (for its attitude's σ with ``per="photograph"``)."""
    return adjust(sb.block, Options(datum="none", robust=robust,
                                    covariance_photos=tuple(range(sb.block.n_photos))))


@dataclass
class SiteResults:
    """A site's adjustment in Jones' terms (selenographic, km and m, rad)."""

    xyz_km: np.ndarray             # (n, 3) selenographic
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    radius_km: np.ndarray
    sigma_radius_m: np.ndarray     # marginal σ of each radius
    sigma_own_m: np.ndarray        # from the feature's own readings (the cameras held)
    common_m: np.ndarray           # (n, k) U and Q (k, k): the part of the radii's covariance
    common_q: np.ndarray           # common to the site is U Q Uᵀ (m²)
    sigma_site_mean_m: float
    n_photos: np.ndarray           # photographs each feature's used readings are on
    angles_rad: np.ndarray         # (n_sequences or n_photos, 3) swing, tilt, roll
    sigma_angles_rad: np.ndarray   # same shape
    time_bias_s: np.ndarray        # (n_sequences,) the clock bias of each pass (nan where none)
    sigma_time_bias_s: np.ndarray
    time_rate: np.ndarray          # (n_sequences,) the clock rate (nan where none or not adjusted)
    sigma_time_rate: np.ndarray
    sigma_exterior: np.ndarray     # (n_photos, 6) σ of φ, ω, κ (rad) and the station (km, local)


def _jones_of(angles, M, L):
    """Swing, tilt, roll (n, 3) of orientations (φ, ω, κ) (n, 3), local → camera, and their
    Jacobian (n, 3, 3) with respect to (φ, ω, κ). R = M Lᵀ Tᵀ (camera → moon-stabilized)."""
    T, dT = orientation_derivatives(angles[:, 0], angles[:, 1], angles[:, 2])
    A = M @ L.T                                           # local → moon-stabilized
    R = np.einsum("ab,nbc->nac", A, np.swapaxes(T, -1, -2))
    dR = np.einsum("ab,nbck->nack", A, np.swapaxes(dT, 1, 2))
    return jones_angles(R), jones_angles_jacobian(R, dR)


def site_results(sb, res):
    """:class:`SiteResults` of an adjusted :class:`SiteBlock` (``res`` from :func:`adjust_site`)."""
    b = res.block
    P = b.points
    r = np.linalg.norm(P, axis=1)
    u = P / r[:, None]
    # the error model's σ, as Jones' (module docstring): the solver's covariances carry σ̂₀², taken out
    unscale = 1.0 / float(res.sigma0) ** 2
    own, Tc = res.reduced.point_functionals(u)
    Q = res.factor.solve(np.eye(Tc.shape[0]))
    common = 1e3 * Tc.T                                    # (n, k) m
    var_common = np.einsum("nk,kl,nl->n", common, Q, common)
    sig_own = 1e3 * np.sqrt(own)
    h = u / r.size
    var_mean = res.reduced.functional_variance(res.factor.solve, h, b.n_photos)
    xyz = P @ sb.frame
    lat, lon, rad = latlon_radius(xyz)
    o = res.original                                       # res.used follows the block as given
    pairs = np.unique(o.point[res.used] * o.n_photos + o.photo[res.used])
    n_ph = np.bincount(pairs // o.n_photos, minlength=o.n_points)
    if sb.per == "sequence":
        groups = b.stellar_groups()
        cal = np.array([g.calibration for g in groups])
        cov = np.array(res.calibration_covariance) * unscale
        keys = [i for i, k in enumerate(sb.sequence_photos) if k.size]
    else:
        cal = b.exterior[:, :3]
        cov = np.array([res.exterior_covariance[j][:3, :3] for j in range(b.n_photos)]) * unscale
        keys = list(range(b.n_photos))
    ang, J = _jones_of(cal, sb.M, sb.frame)
    acov = np.einsum("nij,njk,nlk->nil", J, cov, J)
    n_rows = len(sb.sequences) if sb.per == "sequence" else b.n_photos
    angles = np.full((n_rows, 3), np.nan)
    sig = np.full((n_rows, 3), np.nan)
    angles[keys] = ang
    sig[keys] = np.sqrt(np.diagonal(acov, axis1=1, axis2=2))
    clock = np.full((4, len(sb.sequences)), np.nan)           # bias, its σ, rate, its σ
    names = [ps.name for ps in b.passes]
    k_bias, k_rate = PASS.index("time_bias"), PASS.index("time_rate")
    for i, name in enumerate(sb.sequences):
        if name in names:
            j = names.index(name)
            ps, var = b.passes[j], np.diag(res.pass_covariance[j]) * unscale
            clock[:2, i] = ps.value[k_bias], np.sqrt(var[k_bias])
            if ps.free[k_rate]:
                clock[2:, i] = ps.value[k_rate], np.sqrt(var[k_rate])
    sig_ext = np.full((b.n_photos, 6), np.nan)
    for j, c in res.exterior_covariance.items():
        sig_ext[j] = np.sqrt(np.diag(c) * unscale)
    return SiteResults(xyz, lat, lon, rad, np.sqrt(sig_own ** 2 + var_common), sig_own, common, Q,
                       float(np.sqrt(var_mean) * 1e3), n_ph, angles, sig, *clock, sig_ext)
