"""Reading and writing the files of the SPEC contract, with checks that name file and line.

Every writer goes through :func:`atomic_write` (temporary file in the same directory, then
``os.replace``), so an interrupted or failed run never leaves a half-written file, and a reader that
finds bad content raises :class:`~pipeline.errors.InputError` before anything is written.
"""
import csv
import io
import json
import math
import os
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from .camera import load_camera
from .errors import InputError

REPO = Path(__file__).resolve().parent.parent
SAMPLES = REPO / "samples"

STATE_COLUMNS = ["photo_id", "sequence", "time_s", "x_km", "y_km", "z_km", "vx_km_s", "vy_km_s", "vz_km_s"]
MEASUREMENT_COLUMNS = ["feature_id", "photo_id", "a_mm", "b_mm", "sigma_mm"]
FEATURE_COLUMNS = ["feature_id", "n_photos", "lat_deg", "lon_deg", "radius_km", "sigma_mean_m",
                   "x_km", "y_km", "z_km"]


# ----------------------------------------------------------------------------------------- writing
def atomic_write(path, data):
    """Write text or bytes to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, (bytes, bytearray)) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj):
    atomic_write(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_toml(path, obj, header=""):
    atomic_write(path, header + tomli_w.dumps(obj))


def write_csv(path, columns, rows):
    """CSV with a header; ``rows`` is an iterable of sequences; floats written with repr precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in r])
    atomic_write(path, buf.getvalue())


def save_figure(fig, path, **kw):
    """Save a matplotlib figure atomically (format from the suffix)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix[1:], **kw)
    atomic_write(path, buf.getvalue())


# ----------------------------------------------------------------------------------------- reading
def read_toml(path):
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(path, f"not valid TOML: {e}") from None


def _rows(path, columns):
    """Rows of a CSV as (line_number, dict); checks the header names every required column."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in columns if c not in (reader.fieldnames or [])]
    if missing:
        raise InputError(path, f"missing columns {missing}; expected header {','.join(columns)}", line=1)
    for i, row in enumerate(reader, start=2):
        yield i, row


def _number(path, line, row, col):
    try:
        v = float(row[col])
    except (TypeError, ValueError):
        raise InputError(path, f"{col} = {row[col]!r} is not a number", line) from None
    if not math.isfinite(v):
        raise InputError(path, f"{col} = {row[col]!r}: expected a finite number", line)
    return v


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


def _key(d, key, path, where=""):
    if key not in d:
        raise InputError(path, f"missing key '{where}{key}'")
    return d[key]


def find_camera(site_dir, name):
    """The camera file of a site: SITE_DIR/camera.toml, else SITE_DIR/<name>.toml, else samples/."""
    for p in (Path(site_dir) / "camera.toml", Path(site_dir) / f"{name}.toml",
              SAMPLES / "cameras" / f"{name}.toml"):
        if p.exists():
            return p
    raise InputError(Path(site_dir) / "site.toml", f"camera '{name}' not found in the site directory "
                     f"or in samples/cameras/")


def read_site(site_dir):
    """Read and check ``site.toml`` and its camera. Raises :class:`InputError` on any missing key."""
    site_dir = Path(site_dir)
    path = site_dir / "site.toml"
    d = read_toml(path)
    name = _key(d, "site", path)
    cam_name = _key(d, "camera", path)
    datum = _key(d, "datum", path)
    for k in ("photo", "time_s", "position_km", "velocity_km_s"):
        _key(datum, k, path, "datum.")
    for k in ("position_km", "velocity_km_s"):
        v = datum[k]
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
            raise InputError(path, f"datum.{k} = {v!r}: expected three numbers")
    seqs = _key(d, "sequence", path)
    if not isinstance(seqs, list) or not seqs:
        raise InputError(path, "expected at least one [[sequence]] block")
    sequences = {}
    for i, s in enumerate(seqs):
        nm = _key(s, "name", path, f"sequence[{i}].")
        photos = _key(s, "photos", path, f"sequence[{i}].")
        if not isinstance(photos, list) or len(photos) < 2:
            raise InputError(path, f"sequence '{nm}' has {len(photos) if isinstance(photos, list) else 0} "
                             "photograph(s): a sequence needs at least two (stereo pairs)")
        if nm in sequences:
            raise InputError(path, f"sequence '{nm}' is defined twice")
        sequences[nm] = [str(p) for p in photos]
    all_photos = [p for ps in sequences.values() for p in ps]
    if len(set(all_photos)) != len(all_photos):
        raise InputError(path, "a photograph is listed in more than one place among the sequences")
    if str(datum["photo"]) not in all_photos:
        raise InputError(path, f"datum.photo = {datum['photo']!r} is not a photograph of any sequence")
    camera = load_camera(find_camera(site_dir, cam_name))
    timing = d.get("timing", {})
    return Site(site_dir, name, d.get("mission", ""), camera, str(datum["photo"]), float(datum["time_s"]),
                np.array(datum["position_km"], float), np.array(datum["velocity_km_s"], float),
                sequences, float(timing.get("truncation_s", 0.0)), d.get("comparison", []), d)


@dataclass
class States:
    photo_id: list
    sequence: list
    time_s: np.ndarray
    state: np.ndarray   # (n, 6) body-fixed km, km/s

    def index(self):
        return {p: i for i, p in enumerate(self.photo_id)}


def read_states(path, site):
    """Read ``states.csv``; every photograph of every sequence must have exactly one row."""
    path = Path(path)
    ids, seqs, times, st, lines = [], [], [], [], {}
    for line, row in _rows(path, STATE_COLUMNS):
        pid = row["photo_id"].strip()
        if pid in lines:
            raise InputError(path, f"photograph {pid!r} appears again (first on line {lines[pid]})", line)
        lines[pid] = line
        ids.append(pid)
        seqs.append(row["sequence"].strip())
        times.append(_number(path, line, row, "time_s"))
        st.append([_number(path, line, row, c) for c in STATE_COLUMNS[3:]])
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
    return States(ids, seqs, np.array(times), np.array(st, float).reshape(-1, 6))


@dataclass
class Measurements:
    feature_id: np.ndarray   # str
    photo_id: np.ndarray     # str
    a_mm: np.ndarray
    b_mm: np.ndarray
    sigma_mm: np.ndarray
    line: np.ndarray         # source line of each row
    path: Path = None


def read_measurements(path, camera, photo_ids):
    """Read ``measurements.csv`` and check every row.

    Errors (file and line named): a coordinate that is not a finite number, outside the format,
    a non-positive sigma, an unknown photograph, and two *different* readings of the same feature
    on the same photograph. Two *identical* readings (the same reading entered twice) are kept once;
    their lines are returned for the screening report (Jones 1969, step 3).
    """
    path = Path(path)
    known = set(photo_ids)
    w, h = camera.format_mm
    seen = {}
    out = {k: [] for k in ("f", "p", "a", "b", "s", "l")}
    duplicates = []
    for line, row in _rows(path, MEASUREMENT_COLUMNS):
        fid, pid = row["feature_id"].strip(), row["photo_id"].strip()
        if not fid:
            raise InputError(path, "empty feature_id", line)
        if pid not in known:
            raise InputError(path, f"photo_id {pid!r} is not a photograph of the site "
                             f"(expected one of the states.csv photo_ids)", line)
        a, b, s = (_number(path, line, row, c) for c in ("a_mm", "b_mm", "sigma_mm"))
        if abs(a) > w / 2 or abs(b) > h / 2:
            raise InputError(path, f"(a, b) = ({a}, {b}) mm lies outside the {w} × {h} mm format of "
                             f"camera '{camera.name}'", line)
        if not s > 0:
            raise InputError(path, f"sigma_mm = {s}: expected a positive standard deviation", line)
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


def sample_recipe(site):
    """The recipe ``samples/sites/<site>.toml`` of a Table I site."""
    path = SAMPLES / "sites" / f"{site}.toml"
    if not path.exists():
        names = sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
        raise InputError(path, f"no sample site {site!r}; expected one of {names}")
    return read_toml(path)


def sample_sites():
    return sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
