"""Mutation fuzzing of every reader through the commands (Hypothesis, seeded and bounded).

Each example takes a good site directory (or a good ``features.csv``), applies one hostile
mutation — bytes flipped, inserted or cut, lines dropped or repeated, encodings changed, a CSV
field or a TOML value replaced by a hostile one (NaN, ±inf, 1e308, −0, 2⁶³−1, a string, a list, a
table, a boolean), a column scaled — and runs the command in-process. The property:

* exit 0 with a complete output set whose results are finite and plausible (site mean radius on
  the Moon, every feature radius within the surface's range), or
* exit 2 with ``lunarshape: error: FILE…`` naming a file of the input, and the previous output set
  untouched —

never a traceback, never a partial set. The commands: ``reduce``, ``figure``, ``calibrate``, ``adjust`` of a mapping block and of a site,
``measure`` on rendered scans. The number of examples is bounded for CI
(``LUNARSHAPE_FUZZ_EXAMPLES``, default 30 per command; a tenth of that for the two ``adjust``, a
thirtieth for ``measure``, whose runs take seconds); the counts per file and class are written
to ``LUNARSHAPE_FUZZ_REPORT`` when that is set (``make fuzz`` runs 500 and prints them).
"""
import csv
import io
import json
import math
import os
import shutil
import tempfile
import tomllib
from collections import Counter
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import assert_untouched, previous_output_set
from pipeline.cli import main
from pipeline.moon import SURFACE_RADIUS_RANGE_KM

EXAMPLES = int(os.environ.get("LUNARSHAPE_FUZZ_EXAMPLES", "30"))
COUNTS = Counter()
FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                suppress_health_check=list(HealthCheck), print_blob=True)

HOSTILE_TEXT = ["", " ", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e300", "-0", "0", "-1",
                "9223372036854775807", "1e-320", "x", "'", '"', "A01", "F0001", "9" * 400, "1,2", "\u00e9",
                "0x10", "1_000", "  12.5  "]
HOSTILE_TOML = [float("nan"), float("inf"), float("-inf"), 1e308, -1e308, -0.0, 0, -1, 2 ** 63 - 1,
                1e-320, "x", "", [1, 2], [], {}, True, False, [["a"]], [float("nan")] * 3, "A01"]


# ------------------------------------------------------------------------------------ mutations
def _byte_mutation(data, draw):
    kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "bom", "utf16", "latin1", "nul"]))
    n = max(len(data), 1)
    i = draw(st.integers(0, n - 1))
    if kind == "flip":
        return kind, data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:] if data else b"\xff"
    if kind == "insert":
        return kind, data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    if kind == "delete":
        return kind, data[:i] + data[i + draw(st.integers(1, 200)):]
    if kind == "truncate":
        return kind, data[:i]
    if kind == "bom":
        return kind, b"\xef\xbb\xbf" + data
    if kind == "utf16":
        return kind, data.decode("utf-8").encode("utf-16")
    if kind == "latin1":
        return kind, data[:i] + "é".encode("latin-1") + data[i:]
    return kind, data[:i] + b"\x00" + data[i:]


def _line_mutation(data, draw):
    lines = data.split(b"\n")
    kind = draw(st.sampled_from(["drop", "repeat", "swap", "one-field", "blank", "header"]))
    i = draw(st.integers(0, len(lines) - 1))
    j = draw(st.integers(0, len(lines) - 1))
    if kind == "drop":
        del lines[i]
    elif kind == "repeat":
        lines.insert(i, lines[j])
    elif kind == "swap":
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "one-field":
        lines.insert(i, lines[j].split(b",")[0])
    elif kind == "blank":
        lines.insert(i, b"")
    else:
        lines[0] = lines[0].replace(b"_", b"-", 1)
    return f"line-{kind}", b"\n".join(lines)


def _csv_mutation(text, draw):
    rows = list(csv.reader(io.StringIO(text)))
    kind = draw(st.sampled_from(["field", "column-scale", "column-constant"]))
    r = draw(st.integers(1, len(rows) - 1))
    c = draw(st.integers(0, len(rows[0]) - 1))
    if kind == "field":
        rows[r][c] = draw(st.sampled_from(HOSTILE_TEXT))
    else:
        f = draw(st.sampled_from([0.0, -1.0, 1e-3, 1e3, 1e300, 1.0001, -0.0]))
        v = draw(st.sampled_from(HOSTILE_TEXT))
        for row in rows[1:]:
            try:
                row[c] = repr(float(row[c]) * f) if kind == "column-scale" else v
            except (ValueError, IndexError):
                pass
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return f"csv-{kind}", buf.getvalue().encode()


def _paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))
        elif isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, dict):
                    yield from _paths(x, prefix + (k, i))


def _toml_mutation(text, draw):
    d = tomllib.loads(text)
    paths = sorted(_paths(d), key=str)
    p = draw(st.sampled_from(paths))
    parent = d
    for k in p[:-1]:
        parent = parent[k]
    kind = draw(st.sampled_from(["value", "delete", "element"]))
    if kind == "delete":
        del parent[p[-1]]
    elif kind == "element" and isinstance(parent[p[-1]], list) and parent[p[-1]] \
            and not isinstance(parent[p[-1]][0], dict):
        lst = parent[p[-1]]
        lst[draw(st.integers(0, len(lst) - 1))] = draw(st.sampled_from(HOSTILE_TOML))
    else:
        kind = "value"
        parent[p[-1]] = draw(st.sampled_from(HOSTILE_TOML))
    try:
        return f"toml-{kind}", tomli_w.dumps(d).encode()
    except (TypeError, ValueError):          # what TOML cannot hold (NaN in some places): write by hand
        return f"toml-{kind}-raw", text.encode()


def mutate(path, draw):
    data = path.read_bytes()
    family = draw(st.sampled_from(["bytes", "lines", "structured"]))
    if family == "bytes":
        kind, new = _byte_mutation(data, draw)
    elif family == "lines":
        kind, new = _line_mutation(data, draw)
    elif path.suffix == ".csv":
        kind, new = _csv_mutation(data.decode("utf-8"), draw)
    else:
        kind, new = _toml_mutation(data.decode("utf-8"), draw)
    path.write_bytes(new)
    return kind


# ------------------------------------------------------------------------------------- checking
def _run(args):
    import contextlib
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main(["-q", *args])
            code = 0
        except SystemExit as e:
            code = e.code
    return code, err.getvalue()


def _complete(o):
    man = json.loads((o / ".lunarshape.json").read_text())
    for f, size in man["files"].items():
        assert (o / f).stat().st_size == size
    return man


def _plausible_reduction(o):
    s = json.loads((o / "summary.json").read_text())
    lo, hi = SURFACE_RADIUS_RANGE_KM
    assert s["converged"] and lo <= s["mean_radius_km"] <= hi
    assert math.isfinite(s["sigma_site_mean_m"]) and s["sigma_site_mean_m"] > 0
    rows = list(csv.DictReader((o / "features.csv").open()))
    assert rows and all(lo <= float(r["radius_km"]) <= hi for r in rows)
    att = json.loads((o / "attitude.json").read_text())
    for seq in att["sequences"].values():
        for k in ("swing_rad", "tilt_rad"):
            assert math.isfinite(seq[k]) and abs(seq[k]) < 1.0


def _record(command, target, kind, code, err, names):
    if code == 0:
        cls = "exit 0"
    elif code == 2:
        assert err.startswith("lunarshape: error: "), err
        assert "Traceback" not in err
        assert any(n in err for n in names), (names, err)
        cls = "exit 2"
    else:
        cls = f"exit {code}"
    COUNTS[(command, target, cls)] += 1
    COUNTS[(command, target, f"kind {kind}")] += 1
    assert code in (0, 2), err


@pytest.fixture(scope="module")
def base_site(sites):
    return sites.site_dir("IP-1", exact=False)


@pytest.fixture(scope="module")
def base_features(base_site, tmp_path_factory):
    o = tmp_path_factory.mktemp("fuzz-features") / "o"
    code, err = _run(["reduce", str(base_site), "--out", str(o), "--no-charts"])
    assert code == 0, err
    return o / "features.csv"


SITE_FILES = ["site.toml", "states.csv", "measurements.csv", "camera.toml"]


@FUZZ
@given(target=st.sampled_from(SITE_FILES), data=st.data())
def test_reduce_survives_mutated_site(base_site, target, data):
    _fuzz_command("reduce", base_site, target, data.draw, ["--no-charts"], _plausible_reduction)


@FUZZ
@given(data=st.data())
def test_figure_survives_mutated_features(base_features, data):
    root = Path(tempfile.mkdtemp(prefix="fuzz-"))
    try:
        f = root / "features.csv"
        shutil.copyfile(base_features, f)
        kind = mutate(f, data.draw)
        o = root / "fig"
        code, err = _run(["figure", str(f), "--out", str(o)])
        _record("figure", "features.csv", kind, code, err, [str(f)])
        if code == 0:
            _complete(o)
            doc = json.loads((o / "figure.json").read_text())
            lo, hi = SURFACE_RADIUS_RANGE_KM
            assert lo <= doc["mean_radius_km"] <= hi and math.isfinite(doc["sigma_mean_m"])
        else:
            assert not o.exists()
    finally:
        shutil.rmtree(root, ignore_errors=True)


# ------------------------------------------------- calibrate, adjust (block and site), measure
#: examples of the commands that take seconds a run (the bundle of a strip or a site; measuring
#: rendered scans), as a fraction of EXAMPLES: make test runs a few, make fuzz tens
HEAVY = settings(FUZZ, max_examples=max(3, EXAMPLES // 10))
MEASURE = settings(FUZZ, max_examples=max(2, EXAMPLES // 30))


@pytest.fixture(scope="module")
def base_block(tmp_path_factory):
    """A small calibration block (50 mm camera, 100 points on 9 photographs) with six control points."""
    import numpy as np
    from test_bundle_readings import _write_dir
    root = tmp_path_factory.mktemp("fuzz-block")
    _write_dir(root / "block", np.random.default_rng(5))
    code, err = _run(["calibrate", str(root / "block"), "--out", str(root / "cal")])
    assert code == 0, err
    pts = list(csv.DictReader((root / "cal" / "points.csv").open()))[:6]
    (root / "block" / "points.csv").write_text("feature_id,x_km,y_km,z_km,sigma_km\n" + "".join(
        f"{r['feature_id']},{r['x_km']},{r['y_km']},{r['z_km']},0.05\n" for r in pts))
    return root / "block"


@pytest.fixture(scope="module")
def base_strip(tmp_path_factory):
    """A 12-frame Apollo strip as a mapping block (orbit, altimeter, stellar attitudes)."""
    from pipeline.io.samples import resolve_sample
    root = tmp_path_factory.mktemp("fuzz-strip")
    cfg = root / "strip.toml"
    cfg.write_text(resolve_sample("apollo15-strip", "adjust").read_text().replace("frames = 60", "frames = 12"))
    code, err = _run(["adjust", "--simulate", str(cfg), "--out", str(root / "sim")])
    assert code == 0, err
    (root / "sim" / "block" / "truth.json").unlink()
    return root / "sim" / "block"


@pytest.fixture(scope="module")
def base_scans(sites, tmp_path_factory):
    """IP-1 with scans of three photographs at ¼ scale (the fewest a feature needs)."""
    from pipeline.io.site import read_site
    site = read_site(sites.site_dir("IP-1", exact=False))
    photos = [p for ps in site.sequences.values() for p in ps][:3]
    return sites.scans("IP-1", photos, tmp_path_factory.mktemp("fuzz-scans") / "IP-1", 0.25, exact=False)


def _fuzz_command(label, src, target, draw, argv, plausible):
    """One mutated copy of ``src`` (its ``target`` file) through ``label``'s command: exit 0 with a
    whole, ``plausible`` set, or exit 2 naming a file of the copy with the previous set untouched."""
    root = Path(tempfile.mkdtemp(prefix="fuzz-"))
    try:
        d = root / "in"
        shutil.copytree(src, d, symlinks=True)
        kind = mutate(d / target, draw)
        o = previous_output_set(root)
        code, err = _run([label.split()[0], str(d), "--out", str(o), *argv])
        _record(label, target, kind, code, err, [str(d)])
        if code == 0:
            _complete(o)
            plausible(o)
        else:
            assert_untouched(o)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _plausible_calibration(o):
    doc = json.loads((o / "calibration.json").read_text())
    assert doc["converged"] if "converged" in doc else True
    assert 0 < doc["sigma0"] <= 2.0
    c = doc["c_balanced_mm"]
    assert 10 < c["value"] < 1000 and 0 < c["sigma"] < 1.0, c


def _plausible_adjustment(o):
    doc = json.loads((o / "adjust.json").read_text())
    assert doc["converged"] and 0 < doc["sigma0"] <= 2.0
    lo, hi = SURFACE_RADIUS_RANGE_KM
    for r in csv.DictReader((o / "points.csv").open()):
        assert lo <= math.hypot(float(r["x_km"]), float(r["y_km"]), float(r["z_km"])) <= hi


def _plausible_measurement(o):
    rows = list(csv.DictReader((o / "measurements.csv").open()))
    assert rows and all(math.isfinite(float(r["a_mm"])) and math.isfinite(float(r["b_mm"])) for r in rows)
    assert len({r["feature_id"] for r in rows}) >= 1


@FUZZ
@given(target=st.sampled_from(["camera.toml", "photos.csv", "measurements.csv", "points.csv"]), data=st.data())
def test_calibrate_survives_mutated_block(base_block, target, data):
    _fuzz_command("calibrate", base_block, target, data.draw, [], _plausible_calibration)


@HEAVY
@given(target=st.sampled_from(["camera.toml", "photos.csv", "measurements.csv", "orbit.toml", "ranges.csv",
                               "stellar.csv"]), data=st.data())
def test_adjust_block_survives_mutated_block(base_strip, target, data):
    _fuzz_command("adjust block", base_strip, target, data.draw, [], _plausible_adjustment)


@HEAVY
@given(target=st.sampled_from(SITE_FILES), data=st.data())
def test_adjust_site_survives_mutated_site(base_site, target, data):
    _fuzz_command("adjust site", base_site, target, data.draw, ["--no-charts"], _plausible_reduction)


@MEASURE
@given(target=st.sampled_from(["site.toml", "states.csv", "camera.toml"]), data=st.data())
def test_measure_survives_mutated_site(base_scans, target, data):
    _fuzz_command("measure", base_scans, target, data.draw, [], _plausible_measurement)


def teardown_module():
    report = os.environ.get("LUNARSHAPE_FUZZ_REPORT")
    if report:
        rows = {f"{c} {t} {k}": n for (c, t, k), n in sorted(COUNTS.items())}
        Path(report).write_text(json.dumps(rows, indent=1) + "\n")
