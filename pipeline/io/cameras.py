"""Camera files (``samples/cameras/*.toml`` or the user's): read, checked key by key, and
turned into a :class:`~pipeline.geometry.camera.Camera`."""
from pathlib import Path
import numpy as np
from pipeline.errors import InputError
from pipeline.geometry.camera import Camera, Distortion, MAX_DISTORTION_MM


def load_camera(path):
    """Read and check a camera file; raises :class:`InputError` naming the key (and its line).

    Checked: ``name``; ``focal_mm`` in (1, 5000] mm; ``format_mm`` two sizes in (1, 1000] mm;
    ``principal_point_mm`` inside the format; ``[distortion]`` of model ``brown`` with finite
    coefficients whose correction stays below :data:`MAX_DISTORTION_MM` over the format.
    """
    from pipeline.io.text import read_toml, toml_get, toml_line
    path = Path(path)
    d = read_toml(path)
    name = toml_get(d, "name", path, "str")
    focal = toml_get(d, "focal_mm", path, "number", lo=1.0, hi=5000.0, unit="mm")
    fmt = toml_get(d, "format_mm", path, 2)
    if not all(1.0 <= x <= 1000.0 for x in fmt):
        raise InputError(path, f"key 'format_mm' = {fmt}: expected [width, height] in [1, 1000] mm",
                         toml_line(path, "format_mm"))
    pp = toml_get(d, "principal_point_mm", path, 2)
    if abs(pp[0]) > fmt[0] / 2 or abs(pp[1]) > fmt[1] / 2:
        raise InputError(path, f"key 'principal_point_mm' = {pp}: expected a point inside the "
                         f"{fmt[0]:g} × {fmt[1]:g} mm format", toml_line(path, "principal_point_mm"))
    dist = toml_get(d, "distortion", path, "table")
    if dist.get("model") != "brown":
        raise InputError(path, f"[distortion] model = {dist.get('model')!r}: expected 'brown' "
                         "(Kenefick 1971 eq. 1)", toml_line(path, "model"))
    coeffs = {k: toml_get(dist, k, path, "number", "distortion.", default=0.0) for k in ("k1", "k2", "k3", "p1", "p2")}
    distortion = Distortion(**coeffs)
    # the largest correction over the format: its corners and edge midpoints bound it for these polynomials
    w, h = fmt[0] / 2, fmt[1] / 2
    xs = np.array([w, w, -w, -w, w, 0.0, -w, 0.0])
    ys = np.array([h, -h, h, -h, 0.0, h, 0.0, -h])
    with np.errstate(over="ignore", invalid="ignore"):
        dx, dy = distortion.correction(xs, ys)
        worst = float(np.max(np.hypot(dx, dy)))
    if not worst <= MAX_DISTORTION_MM:
        raise InputError(path, f"[distortion] corrects {worst:.3g} mm at the format's edge; expected less "
                         f"than {MAX_DISTORTION_MM:g} mm (check the coefficients' units: r in mm)",
                         toml_line(path, "distortion"))
    return Camera(name, focal, tuple(pp), tuple(fmt), distortion, d, str(path))
