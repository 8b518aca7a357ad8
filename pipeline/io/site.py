"""The files of a site directory (SPEC's contract): ``site.toml``, ``states.csv``,
``measurements.csv``, the camera file, and ``features.csv`` of a reduction, each checked as read."""
import math
from dataclasses import dataclass, field
from pathlib import Path
import numpy as np
from pipeline.errors import InputError
from pipeline.moon import GM_KM3_S2, MAX_ABS_TIME_S, MAX_ORBITAL_SPEED_KM_S, SIGMA_READING_RANGE_MM, STATION_RADIUS_RANGE_KM, SURFACE_RADIUS_RANGE_KM
from pipeline.io.samples import SAMPLES
from pipeline.io.text import _bad, csv_number, csv_rows, _short, read_toml, toml_get, toml_line, unique_id


STATE_COLUMNS = ["photo_id", "sequence", "time_s", "x_km", "y_km", "z_km", "vx_km_s", "vy_km_s", "vz_km_s"]
MEASUREMENT_COLUMNS = ["feature_id", "photo_id", "a_mm", "b_mm", "sigma_mm"]
FEATURE_COLUMNS = ["feature_id", "n_photos", "lat_deg", "lon_deg", "radius_km", "sigma_mean_m",
                   "x_km", "y_km", "z_km"]


@dataclass
class Site:
    """A site directory: ``site.toml``, ``states.csv``, ``measurements.csv`` and its camera."""

    directory: Path
    name: str
    mission: str
    camera: object
    datum_photo: str
    datum_time_s: float
    datum_position_km: np.ndarray
    datum_velocity_km_s: np.ndarray
    sequences: dict                       # name -> list of photo ids
    time_truncation_s: float = 0.0        # 0.1 when exposure times were truncated (Jones)
    comparison: list = field(default_factory=list)
    raw: dict = field(default_factory=dict, repr=False)
    constant_cycle: bool = False          # each sequence exposed on one constant interval ([timing])

    @property
    def sequence_of(self):
        """Photo id → the name of its sequence."""
        return {p: s for s, ps in self.sequences.items() for p in ps}


def find_camera(site_dir, name):
    """The camera file of a site: SITE_DIR/camera.toml, else SITE_DIR/<name>.toml, else samples/."""
    if "/" in name or "\\" in name or name.startswith("."):
        raise InputError(Path(site_dir) / "site.toml", f"camera = {name!r}: expected the name of a camera "
                         "file (no path)", toml_line(Path(site_dir) / "site.toml", "camera"))
    own = Path(site_dir) / "camera.toml"
    if own.is_file():
        # the site's own camera file must be the camera site.toml names, not silently another
        try:
            own_name = read_toml(own).get("name")
        except InputError:
            return own                    # its own errors are reported where it is read
        if isinstance(own_name, str) and own_name != name:
            raise InputError(Path(site_dir) / "site.toml", f"camera = {name!r}, but the site's camera.toml is "
                             f"{own_name!r}; expected the two to name the same camera",
                             toml_line(Path(site_dir) / "site.toml", "camera"))
        return own
    for p in (Path(site_dir) / f"{name}.toml", SAMPLES / "cameras" / f"{name}.toml"):
        if p.is_file():
            return p
    raise InputError(Path(site_dir) / "site.toml", f"camera '{name}' not found in the site directory "
                     f"or in samples/cameras/", toml_line(Path(site_dir) / "site.toml", "camera"))


def check_state(path, where, position_km, velocity_km_s, line=None):
    """A spacecraft state must be in lunar orbit: radius, speed and a bound (elliptic) orbit."""
    with np.errstate(over="ignore"):          # 1e300 km is refused below, not warned about
        r = float(np.linalg.norm(position_km))
        v = float(np.linalg.norm(velocity_km_s))
    lo, hi = STATION_RADIUS_RANGE_KM
    if not lo <= r <= hi:
        raise InputError(path, f"{where}: the spacecraft is {r:.3f} km from the Moon's centre; expected a "
                         f"lunar orbit, {lo:g}–{hi:g} km", line)
    if not 0.05 <= v <= MAX_ORBITAL_SPEED_KM_S:
        raise InputError(path, f"{where}: speed {v:.4f} km/s; expected a lunar orbit, 0.05–"
                         f"{MAX_ORBITAL_SPEED_KM_S:g} km/s", line)
    if v * v / 2 - GM_KM3_S2 / r >= 0:
        raise InputError(path, f"{where}: speed {v:.4f} km/s at {r:.1f} km is above the escape speed "
                         f"{math.sqrt(2 * GM_KM3_S2 / r):.4f} km/s; expected a bound lunar orbit", line)


def read_site(site_dir):
    """Read and check ``site.toml`` and its camera; any missing or malformed key is an :class:`InputError`."""
    from pipeline.io.cameras import load_camera
    site_dir = Path(site_dir)
    if not site_dir.is_dir():
        raise InputError(site_dir, "not a site directory; expected a directory holding site.toml, "
                         "states.csv and measurements.csv")
    path = site_dir / "site.toml"
    d = read_toml(path)
    name = toml_get(d, "site", path, "str")
    mission = toml_get(d, "mission", path, "str", default="")
    cam_name = toml_get(d, "camera", path, "str")
    datum = toml_get(d, "datum", path, "table")
    photo = toml_get(datum, "photo", path, "str", "datum.")
    time_s = toml_get(datum, "time_s", path, "number", "datum.", lo=-MAX_ABS_TIME_S, hi=MAX_ABS_TIME_S, unit="s")
    pos = np.array(toml_get(datum, "position_km", path, 3, "datum."))
    vel = np.array(toml_get(datum, "velocity_km_s", path, 3, "datum."))
    check_state(path, "[datum]", pos, vel, toml_line(path, "position_km"))
    seqs = toml_get(d, "sequence", path, "tables")
    if not seqs:
        raise InputError(path, "expected at least one [[sequence]] block")
    sequences = {}
    for i, s in enumerate(seqs):
        nm = toml_get(s, "name", path, "str", f"sequence[{i}].")
        photos = toml_get(s, "photos", path, "strs", f"sequence[{i}].")
        if len(photos) < 2:
            raise InputError(path, f"sequence '{nm}' has {len(photos)} photograph(s): a sequence needs at "
                             "least two (stereo pairs)", toml_line(path, "photos"))
        if nm in sequences:
            raise InputError(path, f"sequence '{nm}' is defined twice")
        if len(set(photos)) != len(photos):
            raise InputError(path, f"sequence '{nm}' lists a photograph twice")
        sequences[nm] = photos
    all_photos = [p for ps in sequences.values() for p in ps]
    if len(set(all_photos)) != len(all_photos):
        raise InputError(path, "a photograph is listed in more than one place among the sequences")
    if photo not in all_photos:
        raise InputError(path, f"datum.photo = {photo!r} is not a photograph of any sequence",
                         toml_line(path, "photo"))
    camera = load_camera(find_camera(site_dir, cam_name))
    timing = toml_get(d, "timing", path, "table", default={})
    trunc = toml_get(timing, "truncation_s", path, "number", "timing.", default=0.0, lo=0.0, hi=10.0, unit="s")
    cycle = toml_get(timing, "constant_cycle", path, "bool", "timing.", default=False)
    comparison = []
    for i, c in enumerate(toml_get(d, "comparison", path, "tables", default=[])):
        w = f"comparison[{i}]."
        pt = c.get("point")
        if isinstance(pt, bool) or not isinstance(pt, (int, str)):
            raise _bad(path, f"{w}point", f"= {_short(pt)}: expected the point's number or name")
        comparison.append({**c, "point": pt,
                           "lat_deg": toml_get(c, "lat_deg", path, "number", w, lo=-90, hi=90, unit="°"),
                           "lon_deg": toml_get(c, "lon_deg", path, "number", w, lo=-180, hi=360, unit="°"),
                           "vh_radius_km": toml_get(c, "vh_radius_km", path, "number", w,
                                                    lo=SURFACE_RADIUS_RANGE_KM[0], hi=SURFACE_RADIUS_RANGE_KM[1],
                                                    unit="km")})
    return Site(site_dir, name, mission, camera, photo, time_s, pos, vel, sequences, trunc, comparison, d,
                constant_cycle=cycle)


@dataclass
class States:
    photo_id: list
    sequence: list
    time_s: np.ndarray
    state: np.ndarray   # (n, 6) body-fixed km, km/s
    line: list = field(default_factory=list)     # source line of each row
    path: Path = None

    def index(self):
        return {p: i for i, p in enumerate(self.photo_id)}


def read_states(path, site):
    """Read ``states.csv``; every photograph of every sequence must have exactly one row."""
    path = Path(path)
    ids, seqs, times, st, lines = [], [], [], [], {}
    for line, row in csv_rows(path, STATE_COLUMNS):
        pid = unique_id(path, line, row, "photo_id", lines)
        ids.append(pid)
        seqs.append(row["sequence"].strip())
        times.append(csv_number(path, line, row, "time_s", -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s"))
        s = [csv_number(path, line, row, c) for c in STATE_COLUMNS[3:]]
        check_state(path, f"photograph {pid}", np.array(s[:3]), np.array(s[3:]), line)
        st.append(s)
    listed = {p: s for s, ps in site.sequences.items() for p in ps}
    for pid, seq in zip(ids, seqs):
        if pid not in listed:
            raise InputError(path, f"photograph {pid!r} is in no sequence of site.toml", lines[pid])
        if listed[pid] != seq:
            raise InputError(path, f"photograph {pid!r} is in sequence {listed[pid]!r} in site.toml, "
                             f"not {seq!r}", lines[pid])
    missing = [p for p in listed if p not in lines]
    if missing:
        raise InputError(path, f"no state for photograph(s) {missing} of site.toml")
    return States(ids, seqs, np.array(times), np.array(st, float).reshape(-1, 6), [lines[p] for p in ids], path)


@dataclass
class Measurements:
    feature_id: np.ndarray   # str
    photo_id: np.ndarray     # str
    a_mm: np.ndarray
    b_mm: np.ndarray
    sigma_mm: np.ndarray
    line: np.ndarray         # source line of each row
    path: Path = None


def read_measurements(path, camera, photo_ids, photos_file="states.csv"):
    """Read ``measurements.csv`` and check every row.

    Errors (file and line named): a coordinate that is not a finite number, outside the format,
    a σ outside [1e-6, 1] mm, an unknown photograph, and two *different* readings of the same feature
    on the same photograph. Two *identical* readings (the same reading entered twice) are kept once;
    their lines are returned for the screening report (Jones 1969, step 3).
    """
    path = Path(path)
    known = set(photo_ids)
    w, h = camera.format_mm
    seen = {}
    out = {k: [] for k in ("f", "p", "a", "b", "s", "l")}
    duplicates = []
    for line, row in csv_rows(path, MEASUREMENT_COLUMNS):
        fid, pid = row["feature_id"].strip(), row["photo_id"].strip()
        if not fid:
            raise InputError(path, "empty feature_id", line)
        if pid not in known:
            raise InputError(path, f"photo_id {_short(pid)} is not a photograph of the site "
                             f"(expected one of the {photos_file} photo_ids)", line)
        a, b = (csv_number(path, line, row, c) for c in ("a_mm", "b_mm"))
        s = csv_number(path, line, row, "sigma_mm", *SIGMA_READING_RANGE_MM, "mm (a reading's standard deviation)")
        if abs(a) > w / 2 or abs(b) > h / 2:
            raise InputError(path, f"(a, b) = ({a}, {b}) mm lies outside the {w} × {h} mm format of "
                             f"camera '{camera.name}'", line)
        a, b = a + 0.0, b + 0.0          # −0 read as +0
        key = (fid, pid)
        if key in seen:
            j = seen[key]
            if (out["a"][j], out["b"][j]) == (a, b):
                duplicates.append({"feature_id": fid, "photo_id": pid, "line": line,
                                   "reason": f"duplicate of line {out['l'][j]}"})
                continue
            raise InputError(path, f"feature {fid!r} on photograph {pid!r} is read twice with different "
                             f"coordinates (first on line {out['l'][j]}); expected one reading", line)
        seen[key] = len(out["f"])
        for k, v in zip("fpabsl", (fid, pid, a, b, s, line)):
            out[k].append(v)
    if not out["f"]:
        raise InputError(path, "no measurements")
    m = Measurements(np.array(out["f"]), np.array(out["p"]), np.array(out["a"]), np.array(out["b"]),
                     np.array(out["s"]), np.array(out["l"]), path)
    return m, duplicates


def read_features(path):
    """Read a ``features.csv`` for the figure fits: coordinates checked to lie on the Moon.

    Returns (keys, xyz_km (n, 3), sigma_mean_m (n,), lines) where a key is (site, feature_id) — the
    ``site`` column when the file has one, else the file itself. Errors name file and line: a
    coordinate that is not finite, a point whose distance from the centre is outside
    :data:`~pipeline.moon.SURFACE_RADIUS_RANGE_KM`, or a ``radius_km`` that disagrees with ``|x, y, z|``
    by more than 50 m (a corrupted row).
    """
    path = Path(path)
    ids, xyz, sig, lines = [], [], [], []
    lo, hi = SURFACE_RADIUS_RANGE_KM
    for line, row in csv_rows(path, FEATURE_COLUMNS):
        p = [csv_number(path, line, row, c, -hi, hi, "km") for c in ("x_km", "y_km", "z_km")]
        r = math.sqrt(sum(x * x for x in p))
        if not lo <= r <= hi:
            raise InputError(path, f"(x, y, z) lies {r:.3f} km from the centre; expected a point on the Moon, "
                             f"{lo:g}–{hi:g} km", line)
        rk = csv_number(path, line, row, "radius_km", lo, hi, "km")
        if abs(rk - r) > 0.05:
            raise InputError(path, f"radius_km = {rk!r} but |(x, y, z)| = {r:.4f} km; expected the same "
                             "radius (within 50 m)", line)
        sig.append(csv_number(path, line, row, "sigma_mean_m", 0.0, 1e5, "m"))
        fid = row["feature_id"].strip()
        if not fid:
            raise InputError(path, "empty feature_id", line)
        ids.append((row.get("site", "").strip() or str(path), fid))
        xyz.append(p)
        lines.append(line)
    return ids, np.array(xyz, float).reshape(-1, 3), np.array(sig, float), lines
