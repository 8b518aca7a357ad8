"""Render the framelet scans of a simulated site (``lunarshape render``): the geometry of each
photograph's scene, then its film.

For each photograph, at its true state and attitude (``truth.json``): the ground under its
footprint (:func:`pipeline.synthetic.scene.build_ground`: LDEM_4, the site's craters, the site's albedo,
the Sun), the rays of its film points (:func:`pipeline.synthetic.scene.ray_geometry`, lens distortion
included) and the true film positions of the simulated features; then the film half renders the
framelets from those arrays (:func:`framelets.render.render_film`), which knows no geometry.
"""
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from framelets.film import FilmFormat
from framelets.render import Degradation, RenderOptions, render_film  # noqa: F401 (re-exported)
from pipeline.geometry.camera import image_vector, project, rotation
from pipeline.geometry.frames import latlon_radius, moon_stabilized_matrix
from pipeline.errors import InputError
from pipeline.io.site import read_site
from pipeline.synthetic.scene import build_ground, ray_geometry
from pipeline.synthetic.terrain import CraterField


def render_site(site_dir, options=RenderOptions(), photos=None, camera=None):
    """Render every (or the named) photograph of a simulated site into ``SITE_DIR/scans/<photo>/``.

    ``camera`` (a :class:`pipeline.geometry.camera.Camera`) renders what another camera of the spacecraft
    took at the same exposures — the 610 mm high-resolution camera exposes with the 80 mm one and
    points the same way — into ``SITE_DIR/scans-<camera name>/<photo>/``.
    """
    site_dir = Path(site_dir)
    site = read_site(site_dir)
    truth = json.loads((site_dir / "truth.json").read_text())
    if "attitude_rate_rad_s" in truth:   # a study's site (SimOptions.attitude_rate_rad_s)
        raise InputError(site_dir / "truth.json", "the simulated attitude drifts (attitude_rate_rad_s); "
                         "the renderer draws a fixed attitude per sequence only")
    if camera is not None and camera.name != site.camera.name:
        site = replace(site, camera=camera)
        scans = f"scans-{camera.name}"
    else:
        scans = "scans"
    film = FilmFormat.from_camera(site.camera)
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
    f_xyz = np.array([[v["x_km"], v["y_km"], v["z_km"]] for v in truth["features"].values()])
    f_ids = list(truth["features"])
    craters = CraterField.generate(**truth["craters"])
    ids = photos or [p for ps in site.sequences.values() for p in ps]
    out = [render_photo(site, truth, film, M, craters, pid, f_ids, f_xyz, options, scans) for pid in ids]
    # the scans are written into the simulated site's set, in place: its manifest learns them
    from framelets.photo import FRAMELET_NAME
    from pipeline.io.publish import record_files
    record_files(site_dir / scans, "render", [p for pid in ids for p in (site_dir / scans / pid).iterdir()
                                             if FRAMELET_NAME.search(p.name) or p.name == "scan_truth.json"])
    return out


def photo_ground(site, truth, film, M, craters, pid, options):
    """The true station (km, selenographic), the true attitude matrix (moon-stabilized) and the
    ground grid (:class:`framelets.scene.Ground`) of photograph ``pid``: its footprint with 8 % and
    0.02° of margin, on the site's lattice (:func:`pipeline.synthetic.scene.build_ground`)."""
    ph = truth["photos"][pid]
    att = truth["attitude"][ph["sequence"]]
    rot_ms = rotation(att["swing_rad"], att["tilt_rad"], att["roll_rad"])
    station = np.array(ph["state_true"][:3])
    w, h = film.format_mm
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]) * 1.08
    v = image_vector(corners[:, 0], corners[:, 1], site.camera.focal_mm)
    d = (v @ rot_ms.T) @ M
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    od = d @ station
    t = -od - np.sqrt(od ** 2 - (station @ station - 1736.0 ** 2))
    la, lo, _ = latlon_radius(station + t[:, None] * d)
    ground = build_ground((la.min() - 0.02, la.max() + 0.02), (lo.min() - 0.02, lo.max() + 0.02), craters,
                          seed=int(truth["craters"]["seed"]) + options.seed, step_m=options.ground_step_m,
                          sun_elevation_deg=options.sun_elevation_deg,
                          lat_ref_deg=float(np.mean(truth["craters"]["lat_range_deg"])))
    return station, rot_ms, ground


def render_photo(site, truth, film, M, craters, pid, f_ids, f_xyz, options, scans="scans"):
    """One photograph: its scene's geometry here, its film by :func:`framelets.render.render_film`."""
    station, rot_ms, ground = photo_ground(site, truth, film, M, craters, pid, options)
    camera = site.camera
    # feature positions on this photograph (true, distortion applied, no pointing noise)
    rho = (f_xyz - station) @ M.T
    fa, fb = project(rho, rot_ms, camera.focal_mm)
    ok = camera.in_format(fa, fb, 0.0) & ((rho @ rot_ms[:, 2]) < 0)
    fa, fb = camera.distortion.distort(np.where(ok, fa, 0), np.where(ok, fb, 0))

    def rays(a_mm, b_mm, r0_km):
        return ray_geometry(station, rot_ms, M, camera, a_mm, b_mm, r0_km)

    return render_film(film, pid, camera.name, ground, rays, (f_ids, fa, fb, ok), options,
                       site.directory / scans / pid)
