"""The precision simulator's CONFIG file (``lunarshape calibrate --simulate CONFIG.toml``).

Keys (units in the names; every key is checked, an error names the file, the key and its line):

``[camera]``
    ``focal_mm`` — focal length (1–5000 mm); ``format_mm = [w, h]`` — format (mm);
    ``balance_radius_mm`` — radius where the balanced radial distortion is zero (Kenefick: 30 mm);
    ``free = [...]`` — the inner-cone parameters carried, names among
    ``["xp", "yp", "c", "k1", "k2", "k3", "p1", "p2"]`` (the rest fixed at zero distortion).
``[orbit]``
    ``passes`` — number of consecutive passes; ``altitude_km`` — height of the stations above the
    reference plane; ``cross_track_km`` — ground-track spacing of successive passes;
    ``exposures_per_pass``; ``convergence_deg`` — angle between the optical axes of the end
    photographs of a pass, all axes aimed at the ground beneath the centre frame of the middle
    pass; ``kappa_step_deg`` — κ added at each successive exposure over the whole block (0: all
    frames at one κ).
``[points]``
    ``count`` — pass points; ``relief_km`` — their heights uniform within ±relief/2.
``[errors]``
    ``sigma_image_um`` — σ of each image coordinate.
``[datum]``
    ``kind = "minimal" | "inner"``.
``[montecarlo]`` (optional)
    ``trials`` (0: none), ``seed``.
``[truth]`` (optional)
    the injected inner cone the Monte Carlo readings are made with and its scatter is measured
    about: ``xp_mm, yp_mm`` and ``k1, k2, k3`` (mm⁻², mm⁻⁴, mm⁻⁶), ``p1, p2`` (mm⁻¹), Kenefick's
    eq. 1 convention; c is ``focal_mm``. Default: no distortion, principal point at the origin.
"""
from pathlib import Path

from pipeline.errors import InputError
from pipeline.io.text import read_toml, toml_get, toml_line
from pipeline.bundle.collinearity import INNER
from pipeline.synthetic.precision import Design


#: the keys of each table of a ``calibrate --simulate`` CONFIG (:func:`read_design`)
DESIGN_KEYS = {"name": (), "description": (),
               "camera": ("focal_mm", "format_mm", "balance_radius_mm", "free"),
               "orbit": ("passes", "altitude_km", "cross_track_km", "exposures_per_pass", "convergence_deg",
                         "kappa_step_deg"),
               "points": ("count", "relief_km"), "errors": ("sigma_image_um",), "datum": ("kind",),
               "montecarlo": ("trials", "seed"), "truth": ("xp_mm", "yp_mm", "k1", "k2", "k3", "p1", "p2")}
#: the keys of each table of an ``adjust --simulate`` CONFIG (:func:`read_strip`)
STRIP_KEYS = {"name": (), "description": (),
              "camera": ("focal_mm", "format_mm", "sigma_image_um"),
              "orbit": ("altitude_km", "inclination_deg", "centre_lon_deg", "frames", "interval_s", "frames_per_pass",
                        "timing_in_track_m", "tracking_position_m", "tracking_velocity_m_s"),
              "points": ("per_frame",), "altimeter": ("sigma_m",), "stellar": ("sigma_arcsec", "calibration_deg"),
              "simulation": ("seed",)}


def _int(d, key, path, where, lo, hi, default=None):
    kw = {} if default is None else {"default": default}
    v = toml_get(d, key, path, "number", where, lo=lo, hi=hi, **kw)
    if v != int(v):
        raise InputError(path, f"key '{where}{key}' = {v!r}: expected a whole number", toml_line(path, key))
    return int(v)


def _tables(path, required, optional, keys):
    """The CONFIG's tables: each of ``required`` must be there; ``optional`` maps a name to its default.
    ``keys`` maps each table to its keys: any other table or key is refused, so a misspelt optional
    key does not fall back to its default unsaid."""
    d = read_toml(path)
    for name in d:
        if name not in keys:
            what = f"[{name}] is not a table" if isinstance(d[name], dict) else f"key '{name}' is not a key"
            raise InputError(path, f"{what} of this file; expected {', '.join(keys)}", toml_line(path, name))
        if isinstance(d[name], dict):
            for k in d[name]:
                if k not in keys[name]:
                    raise InputError(path, f"key '{name}.{k}' is not a key of [{name}]; expected one of "
                                     f"{', '.join(keys[name])}", toml_line(path, k))
    return ([toml_get(d, k, path, "table") for k in required]
            + [toml_get(d, k, path, "table", default=v) for k, v in optional.items()])


def read_design(path):
    """A :class:`~pipeline.synthetic.precision.Design` from a CONFIG file; :class:`InputError` on any bad key."""
    path = Path(path)
    cam, orb, pts, err, dat, mc, tr = _tables(path, ("camera", "orbit", "points", "errors"),
                                              {"datum": {"kind": "minimal"}, "montecarlo": {}, "truth": {}},
                                              DESIGN_KEYS)
    focal = toml_get(cam, "focal_mm", path, "number", "camera.", lo=1.0, hi=5000.0, unit="mm")
    fmt = toml_get(cam, "format_mm", path, 2, "camera.")
    if not all(1.0 <= x <= 1000.0 for x in fmt):
        raise InputError(path, f"key 'camera.format_mm' = {fmt}: expected [width, height] in [1, 1000] mm",
                         toml_line(path, "format_mm"))
    half_diag = (fmt[0] ** 2 + fmt[1] ** 2) ** 0.5 / 2
    r0 = toml_get(cam, "balance_radius_mm", path, "number", "camera.", lo=0.1, hi=half_diag, unit="mm")
    free = toml_get(cam, "free", path, "strs", "camera.")
    bad = [n for n in free if n not in INNER]
    if bad or not free:
        raise InputError(path, f"key 'camera.free' = {free}: expected a non-empty list of names among {list(INNER)}",
                         toml_line(path, "free"))
    kind = toml_get(dat, "kind", path, "str", "datum.")
    if kind not in ("minimal", "inner"):
        raise InputError(path, f"key 'datum.kind' = {kind!r}: expected 'minimal' or 'inner'", toml_line(path, "kind"))
    truth = [toml_get(tr, "xp_mm", path, "number", "truth.", default=0.0, lo=-fmt[0] / 2, hi=fmt[0] / 2, unit="mm"),
             toml_get(tr, "yp_mm", path, "number", "truth.", default=0.0, lo=-fmt[1] / 2, hi=fmt[1] / 2, unit="mm"),
             focal] + [toml_get(tr, k, path, "number", "truth.", default=0.0) for k in ("k1", "k2", "k3", "p1", "p2")]
    from pipeline.geometry.camera import Distortion
    dx, dy = Distortion(*truth[3:]).correction(fmt[0] / 2, fmt[1] / 2)
    if not (dx * dx + dy * dy) ** 0.5 < 1.0:
        raise InputError(path, "[truth] distortion reaches 1 mm or more at the format corner; expected a mapping "
                         "lens (check the coefficients' units: r in mm)", toml_line(path, "truth"))
    return Design(
        focal_mm=focal, format_mm=tuple(fmt), balance_radius_mm=r0, free=tuple(free),
        passes=_int(orb, "passes", path, "orbit.", 1, 50),
        altitude_km=toml_get(orb, "altitude_km", path, "number", "orbit.", lo=0.1, hi=10000.0, unit="km"),
        cross_track_km=toml_get(orb, "cross_track_km", path, "number", "orbit.", lo=0.0, hi=1000.0, unit="km"),
        exposures_per_pass=_int(orb, "exposures_per_pass", path, "orbit.", 1, 100),
        convergence_deg=toml_get(orb, "convergence_deg", path, "number", "orbit.", lo=0.0, hi=160.0, unit="°"),
        kappa_step_deg=toml_get(orb, "kappa_step_deg", path, "number", "orbit.", lo=-360.0, hi=360.0, unit="°"),
        count=_int(pts, "count", path, "points.", 5, 100000),
        relief_km=toml_get(pts, "relief_km", path, "number", "points.", lo=0.0, hi=100.0, unit="km"),
        sigma_image_um=toml_get(err, "sigma_image_um", path, "number", "errors.", lo=1e-3, hi=1000.0, unit="µm"),
        datum=kind,
        trials=_int(mc, "trials", path, "montecarlo.", 0, 100000, default=0),
        seed=_int(mc, "seed", path, "montecarlo.", 0, 2 ** 31, default=1),
        inner_truth=tuple(truth),
    )


def read_strip(path):
    """A :class:`~.apollo.Strip` from an ``adjust --simulate`` CONFIG; :class:`InputError` on any bad key."""
    from pipeline.synthetic.apollo import Strip
    path = Path(path)
    cam, orb, pts, alt, st, sim = _tables(path, ("camera", "orbit", "points", "altimeter", "stellar"),
                                          {"simulation": {}}, STRIP_KEYS)

    def num(t, key, where, lo, hi, unit=""):
        return toml_get(t, key, path, "number", where, lo=lo, hi=hi, unit=unit)

    cal = toml_get(st, "calibration_deg", path, 3, "stellar.")
    if abs(abs(cal[0]) - 90.0) < 5.0:
        raise InputError(path, f"key 'stellar.calibration_deg' = {cal}: φ within 5° of ±90° (gimbal lock of "
                         "φ, ω, κ); expected |φ| away from 90°", toml_line(path, "calibration_deg"))
    return Strip(
        focal_mm=num(cam, "focal_mm", "camera.", 1.0, 5000.0, "mm"),
        format_mm=num(cam, "format_mm", "camera.", 1.0, 1000.0, "mm"),
        sigma_image_um=num(cam, "sigma_image_um", "camera.", 1e-3, 1000.0, "µm"),
        altitude_km=num(orb, "altitude_km", "orbit.", 5.0, 5000.0, "km"),
        inclination_deg=num(orb, "inclination_deg", "orbit.", 0.0, 180.0, "°"),
        centre_lon_deg=num(orb, "centre_lon_deg", "orbit.", -360.0, 360.0, "°"),
        frames=_int(orb, "frames", path, "orbit.", 3, 5000),
        interval_s=num(orb, "interval_s", "orbit.", 0.1, 3600.0, "s"),
        frames_per_pass=_int(orb, "frames_per_pass", path, "orbit.", 3, 5000, default=160),
        timing_in_track_m=num(orb, "timing_in_track_m", "orbit.", 1e-3, 1e4, "m"),
        tracking_position_m=num(orb, "tracking_position_m", "orbit.", 1e-3, 1e6, "m"),
        tracking_velocity_m_s=num(orb, "tracking_velocity_m_s", "orbit.", 1e-6, 1e3, "m/s"),
        points_per_frame=_int(pts, "per_frame", path, "points.", 3, 10000),
        altimeter_sigma_m=num(alt, "sigma_m", "altimeter.", 1e-3, 1e4, "m"),
        stellar_sigma_arcsec=num(st, "sigma_arcsec", "stellar.", 1e-3, 3600.0, "″"),
        calibration_deg=tuple(cal),
        seed=_int(sim, "seed", path, "simulation.", 0, 2 ** 31, default=1),
    )
