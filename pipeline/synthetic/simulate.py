"""Synthetic Lunar Orbiter I sites at the measurement level (SPEC "Samples").

For a site of ``samples/sites/``: photograph states along the two-body orbit through Jones' Table I
datum state (body-fixed, turned with the Moon; a side-lapping sequence on a later revolution of
the same orbit), photographs every Δt so that consecutive frames
overlap by ``forward_overlap``; features picked about 15 per photograph (none new on the first and
last), denser near the principal line (the framelet of the 44th sawtooth, b ≈ 0), on LOLA LDEM_4
plus procedural craters, carried to every photograph they fall on; projected through the camera
held at Jones' estimated attitude (fixed in the moon-stabilized frame, as Jones assumes), lens
distortion applied, 4 m pointing noise at lunar scale; exposure times truncated to 0.1 s.
Deterministic for a seed.
"""
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.geometry import camera as cam
from pipeline.io.cameras import load_camera
from pipeline.geometry.frames import latlon_radius, moon_stabilized_matrix
from pipeline.io.samples import SAMPLES, sample_recipe
from pipeline.io.site import find_camera, MEASUREMENT_COLUMNS, STATE_COLUMNS
from pipeline.io.files import write_csv, write_json, write_toml
from pipeline.geometry.orbit import period_s, propagate
from pipeline.moon import POINTING_M
from pipeline.synthetic.terrain import CraterField, intersect_rays, ldem4_radius_km

TIME_TRUNCATION_S = 0.1   # Jones 1969, "Accuracy of analysis"
FORMAT_MARGIN_MM = 0.5    # features are not read on the very edge of the format


@dataclass
class SimOptions:
    seed: int = 1
    truncate_times: bool = True
    pointing_m: float = POINTING_M
    feature_scale: float = 1.0       # multiply the feature count (benchmarks)
    crater_density: float = 0.01     # N(D > 1 km) per km²
    # the true attitude off the recipe's (Jones' estimate) and drifting: (swing, tilt, roll) added
    # to every photograph of a sequence, and a rate times the time from the sequence's middle
    # photograph. Zero for the sample sites (Jones assumes it fixed); non-zero for studies of that
    # assumption (bench/jones_offset.py). The renderer draws only a fixed attitude.
    attitude_offset_rad: tuple = (0.0, 0.0, 0.0)
    attitude_rate_rad_s: tuple = (0.0, 0.0, 0.0)


def _later_pass(state, revolutions, lon_offset_deg):
    """Time (s) after ``state`` at which the orbit, ``revolutions`` periods later, passes
    ``lon_offset_deg`` east of the state's longitude (negative: west). The Moon has turned
    ω·P ≈ 1.9° under each 3.5 h revolution of Lunar Orbiter I, so the later track lies west and,
    at 12° inclination, about 12 km across (Jones 1969 Table II: the B points 0.66° west and
    0.27° south of the A points); the time is solved by the secant method on the longitude."""
    lon0 = latlon_radius(np.asarray(state, float)[:3])[1]

    def miss(dt):   # degrees east of the target, wrapped to ±180°
        lon = latlon_radius(propagate(state, [dt])[0][:3])[1]
        return float((lon - lon0 - lon_offset_deg + 180.0) % 360.0 - 180.0)

    t_a = revolutions * period_s(state)
    t_b = t_a + 1.0
    f_a, f_b = miss(t_a), miss(t_b)
    for _ in range(20):
        if abs(f_b) < 1e-9:
            break
        t_a, t_b, f_a = t_b, t_b - f_b * (t_b - t_a) / (f_b - f_a), f_b
        f_b = miss(t_b)
    if not abs(f_b) < 1e-6:      # a recipe asking for a longitude the pass does not reach
        raise ValueError(f"no pass {revolutions} revolution(s) later crosses {lon_offset_deg:+g}° of the datum's "
                         f"longitude (missed by {f_b:.3g}°)")
    return t_b


def _sequence_plan(recipe, camera, scale):
    """Photo interval and the photographs of each sequence, with their share of the features."""
    r0 = np.array(recipe["datum"]["position_km"], float)
    v0 = np.array(recipe["datum"]["velocity_km_s"], float)
    lat, lon, _ = latlon_radius(r0)
    r_ground = float(ldem4_radius_km(lat, lon))
    h_km = np.linalg.norm(r0) - r_ground
    footprint_km = h_km * camera.format_mm[1] / camera.focal_mm
    v_ground = np.linalg.norm(v0) * r_ground / np.linalg.norm(r0)
    dt = (1.0 - recipe["forward_overlap"]) * footprint_km / v_ground
    seqs = recipe["sequence"]

    def split(n):
        return [n // len(seqs) + (1 if i < n % len(seqs) else 0) for i in range(len(seqs))]

    # the photographs follow Jones' count (about 15 new features on each); a feature scale only
    # makes the features denser on the same photographs
    per = recipe["new_features_per_photo"]
    shares = split(int(round(recipe["n_features"] * scale)))
    plan = [(s["name"], max(1, int(round(n / per))) + 2, int(round(n * scale)))
            for s, n in zip(seqs, split(recipe["n_features"]))]
    plan = [(name, n_ph, share) for (name, n_ph, _), share in zip(plan, shares)]
    return dt, h_km, plan


def simulate(site, out_dir, options=SimOptions()):
    """Write a synthetic site directory (SPEC file contract plus ``truth.json``) and return its path."""
    recipe = sample_recipe(site)
    cam_path = find_camera(SAMPLES, recipe["camera"])
    camera = load_camera(cam_path)
    rng = np.random.default_rng([options.seed, sum(map(ord, site))])
    dt, h_km, plan = _sequence_plan(recipe, camera, options.feature_scale)
    r0 = np.array(recipe["datum"]["position_km"], float)
    v0 = np.array(recipe["datum"]["velocity_km_s"], float)
    M = moon_stabilized_matrix(r0, v0)
    t_datum = 1000.0 + rng.uniform(0.0, 1.0)   # any fraction of a second: truncation matters
    photos = _photographs(recipe, plan, dt, r0, v0, t_datum, options)
    craters, crater_args = _crater_field(photos, camera, h_km, rng, options)
    f_xyz, f_origin = _features(plan, photos, camera, M, craters, rng)
    fids = np.array([f"F{i + 1:04d}" for i in range(len(f_xyz))])
    rows = _readings(photos, f_xyz, fids, camera, M, rng, options)
    state_rows = _recorded_states(photos, options)

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(cam_path, out_dir / "camera.toml")
    site_doc = {
        "site": site, "mission": recipe["mission"], "camera": recipe["camera"],
        "datum": {"photo": photos[plan[0][1] // 2]["id"], "time_s": float(t_datum),
                  "position_km": [float(x) for x in r0], "velocity_km_s": [float(x) for x in v0]},
        "sequence": [{"name": n, "photos": [p["id"] for p in photos if p["seq"] == n]} for n, _, _ in plan],
        "comparison": recipe.get("comparison", []),
    }
    if options.truncate_times:
        # the exposures of a sequence are on one constant interval (offsets k·dt above)
        site_doc["timing"] = {"truncation_s": TIME_TRUNCATION_S, "constant_cycle": True}
    write_toml(out_dir / "site.toml", site_doc,
               header=f"# synthetic site {site} written by `lunarshape simulate --seed {options.seed}`\n")
    write_csv(out_dir / "states.csv", STATE_COLUMNS, state_rows)
    write_csv(out_dir / "measurements.csv", MEASUREMENT_COLUMNS, rows)
    write_json(out_dir / "truth.json", _truth(site, recipe, options, dt, photos, fids, f_xyz, f_origin, crater_args))
    return out_dir


def _photographs(recipe, plan, dt, r0, v0, t_datum, options):
    """Every photograph's true time and state on the two-body orbit through the datum state, and
    its attitude (the recipe's, with the options' offset and drift): dicts id, seq, seq_index, k,
    n, t_true, state, rot, st0, t0."""
    offset = np.asarray(options.attitude_offset_rad, float)
    rate = np.asarray(options.attitude_rate_rad_s, float)
    sidelap = recipe.get("sidelap", {})
    photos = []
    for si, (name, n_ph, _) in enumerate(plan):
        mid = n_ph // 2
        if si == 0:
            st0, t0 = np.hstack([r0, v0]), t_datum
        else:   # side-lapping sequence: si revolutions later, centred off the datum (see recipe)
            dt0 = _later_pass(np.hstack([r0, v0]), si, sidelap["centre_lon_offset_deg"] * si)
            st0, t0 = propagate(np.hstack([r0, v0]), [dt0])[0], t_datum + dt0
        offsets = (np.arange(n_ph) - mid) * dt
        states = propagate(st0, offsets)
        s_rec = recipe["sequence"][si]
        mid_angles = np.array([s_rec["swing_rad"], s_rec["tilt_rad"], s_rec["roll_rad"]]) + offset
        for k in range(n_ph):
            rot = cam.rotation(*(mid_angles + rate * offsets[k]))
            photos.append(dict(id=f"{name}{k + 1:02d}", seq=name, seq_index=si, k=k, n=n_ph,
                               t_true=t0 + offsets[k], state=states[k], rot=rot, st0=st0, t0=t0))
    return photos


def _crater_field(photos, camera, h_km, rng, options):
    """The crater field over the whole site, with a margin beyond the footprints, and its recipe."""
    pos = np.array([p["state"][:3] for p in photos])
    lat_c, lon_c, _ = latlon_radius(pos)
    half_w = np.degrees(h_km * camera.format_mm[0] / camera.focal_mm / 1737.0)
    crater_args = {"lat_range_deg": [float(lat_c.min() - 2 * half_w), float(lat_c.max() + 2 * half_w)],
                   "lon_range_deg": [float(lon_c.min() - 2 * half_w), float(lon_c.max() + 2 * half_w)],
                   "seed": int(rng.integers(2 ** 31)), "density_1km_per_km2": options.crater_density}
    return CraterField.generate(**crater_args), crater_args


def _features(plan, photos, camera, M, craters, rng):
    """New features on every photograph but the first and last of its sequence, denser near the
    principal line: their ground points (selenographic km) and the photograph each was picked on."""
    f_xyz, f_origin = [], []
    w, h = camera.format_mm
    for si, (name, n_ph, n_feat) in enumerate(plan):
        inner = [p for p in photos if p["seq_index"] == si and 0 < p["k"] < n_ph - 1]
        counts = np.full(len(inner), n_feat // len(inner))
        counts[: n_feat % len(inner)] += 1
        for p, n in zip(inner, counts):
            a = rng.uniform(-0.45 * w, 0.45 * w, n)
            b = np.clip(rng.normal(0.0, 0.12 * h, n), -0.45 * h, 0.45 * h)
            ray_ms = np.einsum("ij,nj->ni", p["rot"], cam.image_vector(a, b, camera.focal_mm))
            xyz, _ = intersect_rays(np.broadcast_to(p["state"][:3], (n, 3)), ray_ms @ M, craters)
            f_xyz.append(xyz)
            f_origin += [p["id"]] * n
    return np.vstack(f_xyz), f_origin


def _readings(photos, f_xyz, fids, camera, M, rng, options):
    """Every feature carried to every photograph it falls on: the reading through the lens's
    distortion with pointing noise, and the σ a reader would state (rows of measurements.csv)."""
    rows = []
    for p in photos:                  # a few ms a photograph: no progress bar (one drawn at 0/n stayed in logs)
        rho_ms = (f_xyz - p["state"][:3]) @ M.T
        a, b = cam.project(rho_ms, p["rot"], camera.focal_mm)
        rng_km = np.linalg.norm(rho_ms, axis=1)
        axis_ms = p["rot"][:, 2]                   # camera z in the moon-stabilized frame
        ahead = rho_ms @ axis_ms < 0               # the camera looks along −z_c
        near = ahead & camera.in_format(a, b, -5.0)   # distort only what can fall on the format
        a, b = np.where(near, a, 0.0), np.where(near, b, 0.0)
        am, bm = camera.distortion.distort(a, b)
        scale = 1e-3 * camera.focal_mm / rng_km          # metres at lunar scale → mm on the film
        noise = options.pointing_m * scale
        am = am + rng.normal(0.0, 1.0, am.size) * noise
        bm = bm + rng.normal(0.0, 1.0, bm.size) * noise
        # the σ a reader would state; noise-free runs (pointing 0) still state the nominal 4 m
        sigma = (options.pointing_m or POINTING_M) * scale
        vis = near & camera.in_format(am, bm, FORMAT_MARGIN_MM)
        for i in np.flatnonzero(vis):
            rows.append((fids[i], p["id"], float(am[i]), float(bm[i]), float(sigma[i])))
    return rows


def _recorded_states(photos, options):
    """The recorded (truncated) time of each photograph and the orbit's state at it (rows of
    states.csv); the recorded time is kept in each photograph's dict for the truth."""
    state_rows = []
    for p in photos:
        t_rec = np.floor(p["t_true"] / TIME_TRUNCATION_S + 1e-9) * TIME_TRUNCATION_S \
            if options.truncate_times else p["t_true"]
        st = propagate(p["st0"], [t_rec - p["t0"]])[0]
        p["t_rec"] = float(t_rec)
        state_rows.append((p["id"], p["seq"], float(t_rec), *map(float, st)))
    return state_rows


def _truth(site, recipe, options, dt, photos, fids, f_xyz, f_origin, crater_args):
    """``truth.json``: the attitude, the photographs' true times and states, the features' true
    ground points and the crater field's recipe (the renderer rebuilds the relief from it)."""
    lat, lon, rad = latlon_radius(f_xyz)
    return {
        "site": site, "seed": options.seed, "pointing_m": options.pointing_m,
        "times_truncated": options.truncate_times, "photo_interval_s": dt,
        "attitude": {s["name"]: {a: s[a] + off for a, off in zip(("swing_rad", "tilt_rad", "roll_rad"),
                                                                    options.attitude_offset_rad)}
                     for s in recipe["sequence"]},
        "photos": {p["id"]: {"sequence": p["seq"], "time_true_s": float(p["t_true"]),
                             "time_recorded_s": p["t_rec"], "state_true": [float(x) for x in p["state"]]}
                   for p in photos},
        "features": {f: {"x_km": float(x[0]), "y_km": float(x[1]), "z_km": float(x[2]),
                         "lat_deg": float(la), "lon_deg": float(lo), "radius_km": float(r),
                         "picked_on": o}
                     for f, x, la, lo, r, o in zip(fids, f_xyz, lat, lon, rad, f_origin)},
        "mean_radius_km": float(rad.mean()),
        "craters": crater_args,     # CraterField.generate(**craters) rebuilds the relief (renderer)
        # the attitude above is each sequence's middle photograph's; it drifts at this rate
        **({"attitude_rate_rad_s": [float(x) for x in options.attitude_rate_rad_s]}
           if any(options.attitude_rate_rad_s) else {}),
    }

