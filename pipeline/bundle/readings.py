"""A block from files: ``lunarshape calibrate MEASUREMENTS_DIR``.

MEASUREMENTS_DIR holds

- ``camera.toml`` — the camera file of the SPEC contract (``focal_mm``, ``principal_point_mm``,
  ``format_mm``, ``[distortion]`` in Kenefick's eq. 1 convention): the a-priori inner cone;
- ``photos.csv`` — ``photo_id, phi_rad, omega_rad, kappa_rad, x_km, y_km, z_km`` (Kenefick's
  angles, :mod:`~pipeline.bundle.rotation`; station in the object frame, km), the a-priori exterior orientation,
  optionally with ``sigma_angle_rad, sigma_position_km`` (> 0: the exposure is observed a priori
  with that σ; empty or 0: an approximation only);
- ``measurements.csv`` — ``feature_id, photo_id, a_mm, b_mm, sigma_mm`` (SPEC: on the positive,
  about the principal point, distortion not removed; a = x, b = y);
- optionally ``points.csv`` — ``feature_id, x_km, y_km, z_km, sigma_km``: approximations of the
  points (σ > 0: control, observed a priori). Points without a row are intersected from the
  a-priori orientations.

Every row and key is checked; an error names the file and the line (:class:`InputError`, exit 2).
"""
from pathlib import Path

import numpy as np

from pipeline.geometry.rays import ray_normals
from pipeline.io.cameras import load_camera
from pipeline.errors import InputError
from pipeline.io.text import csv_number, csv_rows, unique_id
from pipeline.io.site import read_measurements
from pipeline.bundle.block import Block, Prior, check_prior_sigma
from pipeline.bundle.normal import segment_sum
from pipeline.bundle.rotation import orientation

PHOTO_COLUMNS = ["photo_id", "phi_rad", "omega_rad", "kappa_rad", "x_km", "y_km", "z_km"]
POINT_COLUMNS = ["feature_id", "x_km", "y_km", "z_km", "sigma_km"]


def _optional(path, line, row, col, lo, hi, unit):
    """An optional a-priori σ: 0 where the column or cell is empty (not observed)."""
    if col not in row or not row[col].strip():
        return 0.0
    return check_prior_sigma(csv_number(path, line, row, col, lo, hi, unit), path, col, unit, line,
                             "not observed")


def read_photos(path):
    path = Path(path)
    ids, ext, sig, lines = [], [], [], {}
    for line, row in csv_rows(path, PHOTO_COLUMNS):
        pid = unique_id(path, line, row, "photo_id", lines)
        a = [csv_number(path, line, row, c, -2 * np.pi, 2 * np.pi, "rad") for c in PHOTO_COLUMNS[1:4]]
        x = [csv_number(path, line, row, c, -1e6, 1e6, "km") for c in PHOTO_COLUMNS[4:]]
        s = [_optional(path, line, row, "sigma_angle_rad", 0.0, 1.0, "rad"),
             _optional(path, line, row, "sigma_position_km", 0.0, 1e4, "km")]
        ids.append(pid)
        ext.append(a + x)
        sig.append(s)
    if len(ids) < 2:
        raise InputError(path, f"{len(ids)} photograph(s); expected at least two")
    return ids, np.array(ext, float), np.array(sig, float)


def read_points(path):
    path = Path(path)
    out, lines = {}, {}
    for line, row in csv_rows(path, POINT_COLUMNS):
        fid = unique_id(path, line, row, "feature_id", lines, "feature")
        xyz = [csv_number(path, line, row, c, -1e6, 1e6, "km") for c in ("x_km", "y_km", "z_km")]
        out[fid] = (xyz, _optional(path, line, row, "sigma_km", 0.0, 1e4, "km"))
    return out


def intersect(exterior, inner, photo, point, xy_mm, n_points):
    """Least-squares intersection of the rays of every point (vectorised, :func:`~pipeline.geometry.rays.ray_normals`)."""
    from pipeline.geometry.camera import Distortion
    xb, yb = xy_mm[:, 0] - inner[0], xy_mm[:, 1] - inner[1]
    ux, uy = Distortion(*inner[3:8]).undistort(xb, yb)
    T = orientation(exterior[photo, 0], exterior[photo, 1], exterior[photo, 2])
    P, PS = ray_normals(np.einsum("nji,nj->ni", T, np.stack([ux, uy, np.full(ux.size, -inner[2])], -1)),
                        exterior[photo, 3:])
    A = segment_sum(point, P, n_points)
    b = segment_sum(point, PS, n_points)
    ok = np.linalg.cond(A) < 1e12
    X = np.full((n_points, 3), np.nan)
    X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    return X, ok


def _in_front(block, path):
    """Refuse a block whose readings put their (intersected) points behind the camera that reads them,
    from photos.csv's a-priori orientations: mirrored coordinates or angles of another convention
    (every b_mm negated put 7 of 1,687 behind and made the adjustment singular, issue 28)."""
    from pipeline.bundle.collinearity import evaluate
    _, _, _, _, uz = evaluate(block.inner, block.exterior, block.points, block.photo, block.point, block.xy_mm,
                              jacobians=False)
    behind = np.flatnonzero(uz > 0)
    if behind.size:
        k = behind[0]
        raise InputError(path, f"{behind.size} reading(s) put their point behind the camera, from photos.csv's "
                         f"a-priori orientations (first: {block.point_ids[block.point[k]]} on "
                         f"{block.photo_ids[block.photo[k]]}); expected a_mm, b_mm on the positive (SPEC) and "
                         "photos.csv's φ, ω, κ in the block's convention — a coordinate of the wrong sign?",
                         None if block.line is None else int(block.line[k]))


def read_block(meas_dir, free):
    """The block of MEASUREMENTS_DIR and its camera (:class:`~pipeline.geometry.camera.Camera`)."""
    d = Path(meas_dir)
    if not d.is_dir():
        raise InputError(d, "is not a directory; expected one holding camera.toml, photos.csv and measurements.csv")
    camera = load_camera(d / "camera.toml")
    ids, ext, sig = read_photos(d / "photos.csv")
    m, duplicates = read_measurements(d / "measurements.csv", camera, ids, photos_file="photos.csv")
    index = {p: i for i, p in enumerate(ids)}
    fids, point = np.unique(m.feature_id, return_inverse=True)
    photo = np.array([index[p] for p in m.photo_id])
    xy = np.stack([m.a_mm, m.b_mm], -1)
    dist = camera.distortion
    inner = np.array([camera.principal_point_mm[0], camera.principal_point_mm[1], camera.focal_mm,
                      dist.k1, dist.k2, dist.k3, dist.p1, dist.p2])
    pts, ok = intersect(ext, inner, photo, point, xy, len(fids))
    point_prior = None
    if (d / "points.csv").exists():
        given = read_points(d / "points.csv")
        unread = sorted(set(given) - set(map(str, fids)))
        if unread:
            raise InputError(d / "points.csv", f"point(s) {unread[:5]} are read on no photograph of measurements.csv; "
                             "expected points.csv to give points the block reads")
        w = np.zeros((len(fids), 3, 3))
        val = np.nan_to_num(pts)                # a point not intersected is not observed (weight 0): no NaN
        for i, f in enumerate(fids):            # per named control point of the file (reading files, not iterating)
            if f in given:
                xyz, s = given[f]
                val[i] = xyz
                pts[i] = xyz
                ok[i] = True
                if s > 0:
                    w[i] = np.eye(3) / s ** 2
        if np.any(w):
            point_prior = Prior(val, w)
    if not np.all(ok):
        bad = [fids[i] for i in np.flatnonzero(~ok)][:10]
        pts[~ok] = np.nanmean(pts[ok], 0) if ok.any() else 0.0
        note = (f"{int((~ok).sum())} point(s) could not be intersected from the a-priori orientations "
                f"(one photograph, or parallel rays): {', '.join(bad)}")
    else:
        note = None
    w = np.zeros((len(ids), 6, 6))
    has = (sig[:, 0] > 0) | (sig[:, 1] > 0)
    for k, s in ((0, sig[:, 0]), (1, sig[:, 1])):
        idx = np.arange(3) + 3 * k
        inv = np.divide(1.0, s * s, out=np.zeros_like(s), where=s > 0)
        w[:, idx, idx] = inv[:, None]
    block = Block(photo, point, xy, m.sigma_mm, inner, ext, pts, inner_free=free,
                  exterior_prior=Prior(ext.copy(), w) if has.any() else None, point_prior=point_prior,
                  photo_ids=list(ids), point_ids=[str(f) for f in fids], line=m.line)
    _in_front(block, d / "measurements.csv")
    if note:
        block.notes.append(note)
    if duplicates:
        block.notes.append(f"{len(duplicates)} reading(s) entered twice, kept once (measurements.csv lines "
                           f"{', '.join(str(x['line']) for x in duplicates[:10])})")
    return block, camera


def write_block(block, out_dir, camera_name, format_mm, rng, start_sigma=(2e-3, 0.3)):
    """Write a simulated block as MEASUREMENTS_DIR files that :func:`read_block` reads.

    ``camera.toml`` states the nominal camera (its focal length, no distortion: the a-priori inner
    cone a calibration starts from), ``photos.csv`` the exposures perturbed by ``start_sigma``
    (rad, km) as approximations, ``measurements.csv`` the block's readings with N(0, σ²) noise (a
    reading the noise carries off the format is left out, as a comparator could not read it).
    The true values stay in ``truth.json`` beside them, for a comparison after calibrating.
    """
    from pipeline.io.files import write_csv, write_json, write_toml
    from pipeline.bundle.collinearity import INNER
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    inner = block.inner
    write_toml(out_dir / "camera.toml", {
        "name": camera_name, "focal_mm": float(round(inner[2], 3)), "principal_point_mm": [0.0, 0.0],
        "format_mm": [float(format_mm[0]), float(format_mm[1])],
        "distortion": {"model": "brown", "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0}},
        header="# a-priori camera of a simulated block (lunarshape calibrate --simulate): nominal focal "
               "length, no distortion\n")
    ext = block.exterior.copy()
    ext[:, :3] += rng.normal(0, start_sigma[0], ext[:, :3].shape)
    ext[:, 3:] += rng.normal(0, start_sigma[1], ext[:, 3:].shape)
    write_csv(out_dir / "photos.csv", PHOTO_COLUMNS, ([p, *map(float, e)] for p, e in zip(block.photo_ids, ext)))
    xy = block.xy_mm + rng.normal(0, 1, block.xy_mm.shape) * block.sigma_mm[:, None]
    on = (np.abs(xy) <= np.asarray(format_mm, float) / 2).all(1)
    write_csv(out_dir / "measurements.csv", ["feature_id", "photo_id", "a_mm", "b_mm", "sigma_mm"],
              ([block.point_ids[i], block.photo_ids[j], float(x), float(y), float(s)]
               for i, j, (x, y), s in zip(block.point[on], block.photo[on], xy[on], block.sigma_mm[on])))
    write_json(out_dir / "truth.json", {"inner": dict(zip(INNER, map(float, inner))),
                                        "exterior": {p: list(map(float, e)) for p, e in zip(block.photo_ids, block.exterior)}})
