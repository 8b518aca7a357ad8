"""The benchmark's reference chain (``bench/from_scans_accuracy.py``): readings from the truth.

*Not* a measurement (that is :func:`pipeline.measuring.measure.measure_site`): each feature's
reading is its true pixel on the framelet (from the renderer's ``scan_truth.json``) plus pointing
noise of 4 m at lunar scale, everything else from the film reduction of the rendered scans. Each
reading's σ is the pointing noise with the film reduction's error added (its marginal σ);
``film_covariance.npz`` carries the film part in full, correlated within each photograph
(:mod:`pipeline.io.filmcov`). No reading is taken from a framelet the film reduction did not
reduce or flagged unusable: each feature that could only have been read there is reported in the
returned problems (and ``film_reduction.json``) with the reason.
"""
import json
import shutil
from pathlib import Path

import numpy as np

from pipeline.io.filmcov import FILE as FILM_COV_FILE, write_film_covariance
from pipeline.io.site import MEASUREMENT_COLUMNS, read_site
from pipeline.io.files import write_csv, write_json
from pipeline.io.progress import quiet
from pipeline.moon import POINTING_M

def readings_from_truth(site_dir, out_dir, scale, seed=1, pointing_m=POINTING_M, progress=True, reductions=None):
    """The benchmark's reference: true feature pixels + pointing noise through the film reduction.

    Reads ``truth.json`` and every ``scan_truth.json`` — for benchmarks only, never a measurement.
    ``reductions`` (a dict, photo id → :class:`framelets.photo.PhotoReduction`) keeps the film
    reductions for another call — a Monte Carlo over the pointing noise reduces the film once.
    """
    from framelets.film import FilmFormat
    from framelets.photo import UnusableFramelet, framelet_files, reduce_photo
    from pipeline.io.progress import bar as progress_bar
    site_dir, out_dir = Path(site_dir), Path(out_dir)
    site = read_site(site_dir)
    film = FilmFormat.from_camera(site.camera)
    truth = json.loads((site_dir / "truth.json").read_text())
    out_dir.mkdir(parents=True, exist_ok=True)
    for f in ("site.toml", "states.csv", "camera.toml", "truth.json"):
        shutil.copyfile(site_dir / f, out_dir / f)
    rng = np.random.default_rng([seed, 11])
    rows, problems, film_stats = [], [], {}
    fc = dict(feature_id=[], photo_id=[], column=[], jacobian_mm=[], sigma_independent_mm=[], cov={})
    photos = [p for ps in site.sequences.values() for p in ps]
    for pid in progress_bar(photos, desc="film reduction", unit="photo", disable=not progress or quiet()):
        pdir = site_dir / "scans" / pid
        if not framelet_files(pdir) or not (pdir / "scan_truth.json").exists():
            problems.append({"photo": pid, "file": str(pdir), "problem": "no scans of this photograph: not measured"})
            continue
        red = reductions.get(pid) if reductions is not None else None
        if red is None:
            red = reduce_photo(pdir, film, scale, progress=False)
            if reductions is not None:
                reductions[pid] = red
        problems += [{"photo": pid, **p} for p in red.problems]
        st = json.loads((pdir / "scan_truth.json").read_text())
        film_stats[pid] = red.statistics()
        fc["cov"][pid] = red.covariance
        station = np.array(truth["photos"][pid]["state_true"][:3])
        px_mm = film.scan_pixel_mm / film.magnification / scale
        seen, refused = set(), {}
        column = {f.index: 5 * j for j, f in enumerate(red.framelets)}
        for fr in st["framelets"]:
            try:
                sol = red.usable_framelet(fr["index"])
            except UnusableFramelet as e:      # not reduced, or not determined: no reading there
                for ft in fr["features"]:
                    refused.setdefault(ft["feature_id"], (e.file or f"framelet_{fr['index'] + 1:02d}", e.reason))
                continue
            for ft in fr["features"]:
                if ft["feature_id"] in seen:
                    continue                   # on two framelets (the overlap): read once
                seen.add(ft["feature_id"])
                x = truth["features"][ft["feature_id"]]
                rng_km = np.linalg.norm(np.array([x["x_km"], x["y_km"], x["z_km"]]) - station)
                sigma_mm = pointing_m * 1e-3 * site.camera.focal_mm / rng_km
                u = ft["u_px"] + rng.normal(0, sigma_mm / px_mm)
                v = ft["v_px"] + rng.normal(0, sigma_mm / px_mm)
                a, b = sol.file_to_photo(np.array([u, v]))
                if site.camera.in_format(a, b):
                    J = sol.photo_jacobian(np.array([u, v]))
                    Cf = red.reading_covariance(fr["index"], u, v)[0]
                    sigma_total = np.sqrt(sigma_mm ** 2 + np.trace(Cf) / 2)
                    rows.append((ft["feature_id"], pid, float(a), float(b), float(sigma_total)))
                    for key, val in (("feature_id", ft["feature_id"]), ("photo_id", pid),
                                     ("column", column[fr["index"]]), ("jacobian_mm", J),
                                     ("sigma_independent_mm", sigma_mm)):
                        fc[key].append(val)
        # a feature also on a usable neighbour (the overlap) was read there: only the lost ones
        for fid, (file, reason) in sorted(refused.items()):
            if fid not in seen:
                problems.append({"photo": pid, "file": file, "feature_id": fid,
                                 "problem": f"reading of feature {fid} refused: {file} is not usable ({reason})"})
    write_csv(out_dir / "measurements.csv", MEASUREMENT_COLUMNS, rows)
    write_film_covariance(out_dir / FILM_COV_FILE, **fc)
    write_json(out_dir / "film_reduction.json", {"scale": scale, "photos": film_stats, "problems": problems})
    return out_dir, problems
