"""A mapping block with Light's constraints, as files: ``lunarshape adjust BLOCK_DIR``.

BLOCK_DIR holds the files of ``lunarshape calibrate MEASUREMENTS_DIR`` (:mod:`.readings`:
``camera.toml``, ``photos.csv``, ``measurements.csv``, optionally ``points.csv``) and

- in ``photos.csv``, two more columns: ``pass`` (the pass an exposure is on; empty: none) and
  ``time_s`` (its recorded time), the exposures of a pass in increasing time;
- ``orbit.toml`` — one ``[[pass]]`` table per pass: ``name``, ``epoch_s``, ``position_km = [x, y, z]``
  and ``velocity_km_s = [vx, vy, vz]`` (body-fixed, at the epoch: the tracked state),
  ``sigma_position_km`` and ``sigma_velocity_km_s`` (the tracking's σ per axis; 0: the state given),
  ``station_sigma_m = [in_track, cross_track, radial]`` (how far a station may lie off the orbit:
  the timing, Light 1972 Table 1), ``time_bias_sigma_s`` (> 0: a clock bias adjusted, observed to
  that σ; 0 or absent: none), ``altimeter_bias_sigma_m`` (present: one altimeter bias dD for the
  distances from this pass's stations, adjusted — observed about 0 with that σ, or free if 0;
  absent: none); and optionally ``[stellar] calibration_rad = [φ, ω, κ]``, the start
  of the stellar → terrain camera calibration (solved);
- optionally ``ranges.csv`` — ``photo_id, feature_id, distance_km, sigma_km``: laser-altimeter
  distances from a station to the ground point at its terminus (Light 1972b eqs. 1–3);
- optionally ``stellar.csv`` — ``photo_id, s11, s12, s13, s21, s22, s23, s31, s32, s33, sigma_rad``:
  the stellar camera's attitude S (object → stellar camera, rows) at an exposure and its σ per axis.

Checked before anything is adjusted, each error naming file and line (:class:`InputError`): times
out of order within a pass, a pass not in ``orbit.toml``, a stellar attitude that is not a rotation
(SSᵀ = I and det S = +1 within 1e-6), an altimeter distance whose ground point — the station plus
the distance along the a-priori optical axis (Light 1972b eq. 6) — misses the lunar surface.

References
----------
Light, D. L. (1972), Photo geodesy from Apollo, Table 1; Light (1972b), eqs. 1–3, 5c and 6.
"""
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io.text import csv_number, csv_rows, read_toml, toml_get, toml_line
from pipeline.moon import GM_KM3_S2, SURFACE_RADIUS_RANGE_KM
from pipeline.bundle.block import Prior, check_prior_sigma
from pipeline.bundle.orbitbound import Pass, Ranges, covariance_from_orbit_terms, terminus_km
from pipeline.bundle.readings import read_block
from pipeline.bundle.rotation import orientation
from pipeline.bundle.stellar import StellarAttitudes

RANGE_COLUMNS = ["photo_id", "feature_id", "distance_km", "sigma_km"]
PASS_KEYS = {"name", "epoch_s", "position_km", "velocity_km_s", "sigma_position_km", "sigma_velocity_km_s",
             "station_sigma_m", "time_bias_sigma_s", "altimeter_bias_sigma_m"}
#: a lunar orbiter's speed (km/s): circular at 10 km is 1.68, escape from 100 km 2.30
SPEED_RANGE_KM_S = (0.3, 3.0)
#: a station's σ off its orbit (m): below a centimetre the normal equations lose their precision
STATION_SIGMA_RANGE_M = (0.01, 1e5)
#: how far a pass's tracked state may put a station from its position in photos.csv (km): those are
#: the adjustment's start, within a few km; a retrograde velocity put them 2,000 km apart (issue 28)
STATION_START_TOLERANCE_KM = 50.0
STELLAR_COLUMNS = ["photo_id"] + [f"s{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)] + ["sigma_rad"]
ROTATION_TOLERANCE = 1e-6


def _pass_columns(path):
    """(pass name or '', time_s or nan, line) of each photograph of photos.csv; times of a pass increasing."""
    out, last = {}, {}
    for line, row in csv_rows(path, ["photo_id"]):
        name = (row.get("pass") or "").strip()
        if not name:
            out[row["photo_id"].strip()] = ("", np.nan, line)
            continue
        if "time_s" not in row:
            raise InputError(path, f"photograph on pass {name!r} without a time_s column; expected the "
                             "recorded exposure time (s) of every exposure on a pass", line)
        t = csv_number(path, line, row, "time_s", -1e10, 1e10, "s")
        if name in last and t <= last[name][0]:
            raise InputError(path, f"time_s = {t!r} is not after the previous exposure of pass {name!r} (line "
                             f"{last[name][1]}, {last[name][0]!r} s); expected the exposures of a pass in "
                             "increasing time", line)
        last[name] = (t, line)
        out[row["photo_id"].strip()] = (name, t, line)
    return out


def _passes(d, block, on_pass):
    path = d / "orbit.toml"
    doc = read_toml(path)
    tables = toml_get(doc, "pass", path, "tables")
    passes, names, bias_sigma = [], set(), {}
    unknown = sorted(set(doc) - {"pass", "stellar"})
    if unknown:
        raise InputError(path, f"unknown key(s) {unknown}; expected [[pass]] tables and an optional [stellar]",
                         toml_line(path, unknown[0]))
    for k, tb in enumerate(tables):
        w = f"pass[{k}]."

        def get(key, kind, **kw):
            # toml_get names the first line a key is on; a later pass's key is on its own table's line
            try:
                return toml_get(tb, key, path, kind, w, **kw)
            except InputError as e:
                raise InputError(path, e.message, _pass_line(path, k, key)) from None

        def bad(key, message):
            return InputError(path, f"key '{w}{key}' {message}", _pass_line(path, k, key))
        extra = sorted(set(tb) - PASS_KEYS)
        if extra:
            raise bad(extra[0], f"is not a key of a pass; expected among {sorted(PASS_KEYS)}")
        name = get("name", "str")
        if name in names:
            raise bad("name", f"= {name!r}: the pass appears twice; expected one [[pass]] per pass")
        names.add(name)
        epoch = get("epoch_s", "number", lo=-1e10, hi=1e10, unit="s")
        r = np.array(get("position_km", 3))
        v = np.array(get("velocity_km_s", 3))
        if not SURFACE_RADIUS_RANGE_KM[0] < np.linalg.norm(r) < 1e5:
            raise bad("position_km", f"is {np.linalg.norm(r):.1f} km from the Moon's centre; expected a body-fixed "
                      "position in km above the surface")
        if not SPEED_RANGE_KM_S[0] <= np.linalg.norm(v) <= SPEED_RANGE_KM_S[1]:
            raise bad("velocity_km_s", f"is a speed of {np.linalg.norm(v):.4g} km/s; expected a lunar orbit's, "
                      f"{SPEED_RANGE_KM_S[0]:g}–{SPEED_RANGE_KM_S[1]:g} km/s (body-fixed, km/s)")
        def sigma(key, unit, zero="the parameter fixed", **kw):
            return check_prior_sigma(get(key, "number", lo=0.0, unit=unit, **kw), path, f"{w}{key}", unit,
                                     _pass_line(path, k, key), zero)

        sp = sigma("sigma_position_km", "km", hi=1e4)
        sv = sigma("sigma_velocity_km_s", "km/s", hi=10.0)
        st = np.array(get("station_sigma_m", 3))
        if np.any(st < STATION_SIGMA_RANGE_M[0]) or np.any(st > STATION_SIGMA_RANGE_M[1]):
            raise bad("station_sigma_m", f"= {st.tolist()}: expected three σ (in track, across, radially) within "
                      f"{STATION_SIGMA_RANGE_M[0]:g}–{STATION_SIGMA_RANGE_M[1]:g} m")
        sb = sigma("time_bias_sigma_s", "s", "no clock bias", default=0.0, hi=1e4)
        ab = sigma("altimeter_bias_sigma_m", "m", "the bias free", default=None, hi=1e4)
        if ab is not None:
            bias_sigma[name] = ab * 1e-3
        photos = [j for j, p in enumerate(block.photo_ids) if on_pass.get(p, ("",))[0] == name]
        if len(photos) < 2:
            raise bad("name", f"= {name!r}: the pass has {len(photos)} exposure(s) in photos.csv; expected two or "
                      "more (the pass column)")
        times = [on_pass[block.photo_ids[j]][1] for j in photos]
        # the two-body period of the state: a pass longer than a revolution is refused (its
        # normal equations lose their precision in the velocity), and a time in ms is caught here
        a_km = 1.0 / (2.0 / np.linalg.norm(r) - (v @ v) / GM_KM3_S2)
        period = 2 * np.pi * np.sqrt(a_km ** 3 / GM_KM3_S2) if a_km > 0 else np.inf
        far = int(np.argmax(np.abs(np.array(times) - epoch)))
        if abs(times[far] - epoch) > period:
            raise InputError(d / "photos.csv", f"time_s = {times[far]!r} lies {abs(times[far] - epoch):.6g} s from the "
                             f"epoch of pass {name!r} ({epoch!r} s), more than its orbital period ({period:.0f} s); "
                             "expected the exposures of a pass within a revolution of its epoch, in s (a longer arc: "
                             "split it into passes)", on_pass[block.photo_ids[photos[far]]][2])
        value = np.r_[r, v, 0.0, 0.0]
        free = np.r_[np.full(3, sp > 0), np.full(3, sv > 0), sb > 0, False]
        # a σ of 0: the parameter fixed (its weight set to 0 below); the 1.0 only keeps the matrix invertible
        cov = np.diag([(sp or 1.0) ** 2] * 3 + [(sv or 1.0) ** 2] * 3 + [(sb or 1.0) ** 2, 1.0])
        prior = Prior.from_covariance(value, cov)
        prior.weight[np.ix_(~free, ~free)] = 0.0           # a fixed parameter is not observed
        scov = covariance_from_orbit_terms(np.diag((st * 1e-3) ** 2), r, v)
        ps = Pass(photos, times, epoch, value, free=free, prior=prior, station_cov_km2=scov, name=name)
        off = np.linalg.norm(ps.stations()[0] - block.exterior[photos, 3:], axis=1)
        if off.max() > STATION_START_TOLERANCE_KM:
            j = photos[int(np.argmax(off))]
            raise bad("velocity_km_s", f"with the rest of the pass's tracked state puts the station of "
                      f"{block.photo_ids[j]} {off.max():.1f} km from its position in photos.csv (line "
                      f"{on_pass[block.photo_ids[j]][2]}); expected the orbit through the exposures' stations, "
                      f"within {STATION_START_TOLERANCE_KM:g} km (a velocity of the wrong sign, another epoch "
                      "or time unit, or another body-fixed frame?)")
        passes.append(ps)
    for p, (name, _, line) in on_pass.items():
        if name and name not in names:
            raise InputError(d / "photos.csv", f"pass {name!r} of photograph {p} is not in orbit.toml", line)
    calibration = None
    if "stellar" in doc:
        st = toml_get(doc, "stellar", path, "table")
        extra = sorted(set(st) - {"calibration_rad"})
        if extra:
            raise InputError(path, f"key 'stellar.{extra[0]}' is not a key of [stellar]; expected calibration_rad",
                             toml_line(path, extra[0]))
        calibration = np.array(toml_get(st, "calibration_rad", path, 3, "stellar."))
    return passes, calibration, bias_sigma


def _pass_line(path, k, key):
    """The line of ``key`` in the ``k``-th ``[[pass]]`` table of a TOML file (else that table's header)."""
    import re
    header, count = None, -1
    for i, ln in enumerate(Path(path).read_text(errors="replace").splitlines(), start=1):
        if re.match(r"\s*\[\[\s*pass\s*\]\]", ln):
            count += 1
            if count == k:
                header = i
            elif count > k:
                break
        elif re.match(r"\s*\[", ln) and count >= k:
            break
        elif count == k and re.match(rf"\s*\"?{re.escape(key)}\"?\s*=", ln):
            return i
    return header


def _ranges(path, block):
    photo_of = {p: i for i, p in enumerate(block.photo_ids)}
    point_of = {p: i for i, p in enumerate(block.point_ids)}
    rows, seen = [], {}
    for line, row in csv_rows(path, RANGE_COLUMNS):
        p, f = row["photo_id"].strip(), row["feature_id"].strip()
        if p not in photo_of:
            raise InputError(path, f"photograph {p!r} is not in photos.csv", line)
        if (p, f) in seen:
            raise InputError(path, f"the distance from {p} to {f} appears again (first on line {seen[p, f]})", line)
        seen[p, f] = line
        if f not in point_of:
            raise InputError(path, f"feature {f!r} is read on no photograph of measurements.csv; expected the "
                             "altimeter's terminus read on the photographs it falls on", line)
        dist = csv_number(path, line, row, "distance_km", 1e-3, 1e5, "km")
        sig = csv_number(path, line, row, "sigma_km", 1e-9, 10.0, "km")
        j = photo_of[p]
        T = orientation(*block.exterior[j, :3])
        X = terminus_km(block.exterior[j, 3:][None], T[None], [dist])[0]
        r = float(np.linalg.norm(X))
        lo, hi = SURFACE_RADIUS_RANGE_KM
        if not lo <= r <= hi:
            raise InputError(path, f"the altimeter's ground point of photograph {p} ({dist:g} km along its a-priori "
                             f"optical axis) lies {r:.1f} km from the Moon's centre, off the lunar surface "
                             f"({lo:g}–{hi:g} km): the beam misses the terrain — check distance_km and the "
                             "photograph's orientation in photos.csv", line)
        rows.append((j, point_of[f], dist, sig, line))
    if not rows:
        return None
    a = np.array(rows, dtype=object)
    return Ranges(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2].astype(float), a[:, 3].astype(float),
                  line=a[:, 4].astype(int))


def _stellar(path, block, calibration):
    photo_of = {p: i for i, p in enumerate(block.photo_ids)}
    photos, S, sig, seen, lines = [], [], [], {}, []
    for line, row in csv_rows(path, STELLAR_COLUMNS):
        p = row["photo_id"].strip()
        if p not in photo_of:
            raise InputError(path, f"photograph {p!r} is not in photos.csv", line)
        if p in seen:
            raise InputError(path, f"photograph {p} appears again (first on line {seen[p]})", line)
        seen[p] = line
        m = np.array([csv_number(path, line, row, c, -1.0 - ROTATION_TOLERANCE, 1.0 + ROTATION_TOLERANCE)
                      for c in STELLAR_COLUMNS[1:10]]).reshape(3, 3)
        off = float(np.abs(m @ m.T - np.eye(3)).max())
        if off > ROTATION_TOLERANCE or np.linalg.det(m) < 0:
            raise InputError(path, f"the stellar attitude of photograph {p} is not a rotation matrix "
                             f"(|S Sᵀ − I| = {off:.2g}, det S = {np.linalg.det(m):+.6f}); expected an orthonormal "
                             f"matrix with determinant +1 within {ROTATION_TOLERANCE:g}", line)
        photos.append(photo_of[p])
        lines.append(line)
        S.append(m)
        sig.append(csv_number(path, line, row, "sigma_rad", 1e-9, 0.1, "rad"))
    if not photos:
        return None
    if calibration is None:
        orbit = path.parent / "orbit.toml"
        if not orbit.is_file():               # name what is missing, not a file that is not there
            raise InputError(path, "stellar attitudes are given but there is no orbit.toml beside them; expected "
                             "orbit.toml with [stellar] calibration_rad = [φ, ω, κ] (the start of the stellar → "
                             "terrain camera calibration)")
        raise InputError(orbit, "stellar.csv is given but orbit.toml has no [stellar] "
                         "calibration_rad = [φ, ω, κ]: the start of the stellar → terrain camera calibration")
    return StellarAttitudes(photos, np.array(S), np.array(sig), calibration, line=np.array(lines))


def read_mapping_block(block_dir):
    """The block of BLOCK_DIR with its passes, altimeter distances and stellar attitudes."""
    d = Path(block_dir)
    block, camera = read_block(d, np.zeros(8, bool))
    on_pass = _pass_columns(d / "photos.csv")
    if (d / "orbit.toml").exists():
        block.passes, calibration, bias_sigma = _passes(d, block, on_pass)
    else:
        calibration, bias_sigma = None, {}
        named = [(p, ln) for p, (n, _, ln) in on_pass.items() if n]
        if named:
            raise InputError(d / "photos.csv", f"photograph {named[0][0]} is on a pass but BLOCK_DIR has no "
                             "orbit.toml", named[0][1])
    if (d / "ranges.csv").exists():
        block.ranges = _ranges(d / "ranges.csv", block)
        if block.ranges is not None and bias_sigma:
            # one bias per pass that asks for it, shared by the distances from its stations
            names = [n for n in bias_sigma]
            pass_of = [on_pass.get(block.photo_ids[j], ("",))[0] for j in block.ranges.photo]
            block.ranges = Ranges(block.ranges.photo, block.ranges.point, block.ranges.distance_km,
                                  block.ranges.sigma_km, bias_of=[names.index(p) if p in names else -1 for p in pass_of],
                                  bias_sigma_km=[bias_sigma[n] for n in names], bias_names=names,
                                  line=block.ranges.line)
            block.notes.append("altimeter biases adjusted for pass(es) " + ", ".join(names))
    if (d / "stellar.csv").exists():
        block.stellar = _stellar(d / "stellar.csv", block, calibration)
    return block, camera


def write_mapping_block(out_dir, camera_name, format_mm, block, truth_exterior, start_exterior, passes, ranges,
                        stellar, station_sigma_m, tracking_sigma, calibration_start):
    """A simulated strip as BLOCK_DIR files that :func:`read_mapping_block` reads (the readings as
    simulated, the exposures at their start values)."""
    from pipeline.io.files import write_csv, write_json, write_toml
    from pipeline.bundle.readings import PHOTO_COLUMNS
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_toml(out / "camera.toml", {
        "name": camera_name, "focal_mm": float(block.inner[2]), "principal_point_mm": [0.0, 0.0],
        "format_mm": [float(format_mm), float(format_mm)],
        "distortion": {"model": "brown", "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0}},
        header="# the terrain camera of a simulated mapping strip (lunarshape adjust --simulate)\n")
    on = {int(j): (ps.name, float(t)) for ps in passes for j, t in zip(ps.photos, ps.times_s)}
    write_csv(out / "photos.csv", PHOTO_COLUMNS + ["pass", "time_s"],
              ([p, *map(float, start_exterior[j]), *on.get(j, ("", ""))] for j, p in enumerate(block.photo_ids)))
    write_csv(out / "measurements.csv", ["feature_id", "photo_id", "a_mm", "b_mm", "sigma_mm"],
              ([block.point_ids[i], block.photo_ids[j], float(x), float(y), float(s)]
               for i, j, (x, y), s in zip(block.point, block.photo, block.xy_mm, block.sigma_mm)))
    sp, sv = tracking_sigma
    write_toml(out / "orbit.toml", {
        "pass": [{"name": ps.name, "epoch_s": float(ps.epoch_s), "position_km": ps.value[:3].tolist(),
                  "velocity_km_s": ps.value[3:6].tolist(), "sigma_position_km": float(sp),
                  "sigma_velocity_km_s": float(sv), "station_sigma_m": [float(x) for x in station_sigma_m]}
                 for ps in passes],
        "stellar": {"calibration_rad": [float(x) for x in calibration_start]}},
        header="# the tracked orbit of the strip and the stellar calibration's start (lunarshape adjust --simulate)\n")
    write_csv(out / "ranges.csv", RANGE_COLUMNS,
              ([block.photo_ids[j], block.point_ids[i], float(D), float(s)]
               for j, i, D, s in zip(ranges.photo, ranges.point, ranges.distance_km, ranges.sigma_km)))
    write_csv(out / "stellar.csv", STELLAR_COLUMNS,
              ([block.photo_ids[j], *map(float, S.ravel()), float(s)]
               for j, S, s in zip(stellar.photos, stellar.rotations, stellar.sigma_rad)))
    write_json(out / "truth.json", {"exterior": {p: list(map(float, e)) for p, e in zip(block.photo_ids, truth_exterior)}})
