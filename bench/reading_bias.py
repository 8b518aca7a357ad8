"""Where a from-scans height bias comes from: the readings' errors against the truth, as a scale.

A site mean biased by δr with every film transform right is a parallax error: with stations at
height H, a matched reading displaced along the flight by k·(b − b_ref) (b_ref: the feature's
reading on its reference photograph) puts the feature k·H high. This prints, for a measured
simulated site, the least-squares scales of the readings' errors (measured − true, µm) in a and b,
for the references (their error is the film transform's alone) and the matched readings (the film's
and the matching's), the matched readings' scale against b − b_ref, the height bias it predicts
and the reduction's own; then the per-feature height error against the relief of the matching
window's footprint: the terrain's mean over a square of ±w about the point, less the point, and
the plane an area matcher sees (fitted with the shading's gradient along the flight as weight, at
the centre, less the point): the part of the error the window's relief explains. Last, the renderer's own geometry, which the
references cannot see (their truth is defined through their pixel): its ray cast on its ground
lattice from each true feature's film position on a few photographs, against the feature's true
ground point.

    python bench/reading_bias.py SITE_DIR MEASURED_DIR

(SITE_DIR: the simulated site with its scans and truth; MEASURED_DIR: what ``lunarshape measure``
wrote from them.)
"""
import argparse
from pathlib import Path

import numpy as np

from pipeline.geometry.frames import latlon_radius
from pipeline.io.site import read_site
from pipeline.io.text import csv_rows
from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.measuring.options import MATCH_COLUMNS
from pipeline.synthetic.terrain import CraterField, surface_radius_km
from pipeline.synthetic.truth_check import true_readings


def scale_fit(coord_mm, err_um, groups=None):
    """err = k·coord + c by least squares: (k, σ_k, c µm). With ``groups`` (a feature id per
    reading) σ_k is clustered by group (the sandwich estimator): a feature's readings share its
    error, so they are not independent."""
    A = np.column_stack([coord_mm, np.ones_like(coord_mm)])
    x, *_ = np.linalg.lstsq(A, err_um, rcond=None)
    r = err_um - A @ x
    if groups is None:
        s2 = r @ r / (r.size - 2)
        sk = np.sqrt(s2 / ((coord_mm - coord_mm.mean()) ** 2).sum())
    else:
        N = np.linalg.inv(A.T @ A)
        _, g = np.unique(np.asarray(groups), return_inverse=True)
        S = np.zeros((g.max() + 1, 2))
        np.add.at(S, g, A * r[:, None])
        sk = np.sqrt((N @ (S.T @ S) @ N)[0, 0])
    return x[0] * 1e-3, sk * 1e-3, x[1]


def matched_relief_m(X_km, craters, flight_ne, half_m=141.0, n=33, sun_elevation_deg=18.0):
    """The relief an area matcher sees (m): the plane fitted through the window's terrain, weighted
    by the squared gradient of its shading along the flight (the parallax direction, where the
    match's information lies), at the centre, less the point's own height. Shading as the
    renderer's (Lommel–Seeliger, Sun from the east at ``sun_elevation_deg``; albedo and shadows
    left out). ``flight_ne``: unit (north, east) direction of flight."""
    lat, lon, _ = latlon_radius(X_km)
    g = np.linspace(-half_m, half_m, n)
    dn, de = np.meshgrid(g, g, indexing="ij")
    step = g[1] - g[0]
    e = np.radians(sun_elevation_deg)
    A = np.column_stack([np.ones(dn.size), dn.ravel(), de.ravel()])
    out = np.empty(len(lat))
    for i, (la, lo) in enumerate(zip(lat, lon)):
        h = surface_radius_km(la + np.degrees(dn / 1737e3), lo + np.degrees(de / 1737e3) / np.cos(np.radians(la)),
                              craters) * 1e3
        hn, he = np.gradient(h, step)
        mu = 1.0 / np.sqrt(1.0 + hn ** 2 + he ** 2)
        mu0 = np.clip((np.sin(e) - np.cos(e) * he) * mu, 0.0, None)
        bn, be = np.gradient(mu0 / (mu0 + mu), step)
        w = np.sqrt(((bn * flight_ne[0] + be * flight_ne[1]) ** 2).ravel())
        c = np.linalg.lstsq(A * w[:, None], h.ravel() * w, rcond=None)[0]
        out[i] = c[0] - float(surface_radius_km(np.array([la]), np.array([lo]), craters)[0]) * 1e3
    return out


def window_relief_m(X_km, craters, half_m, n=9):
    """The terrain's mean over a square of ±``half_m`` about each point, less the point's (m)."""
    lat, lon, _ = latlon_radius(X_km)
    g = np.linspace(-1.0, 1.0, n)
    d = np.degrees(half_m / 1737e3)
    L = lat[:, None, None] + d * g[None, :, None]
    O = lon[:, None, None] + d * g[None, None, :] / np.cos(np.radians(lat))[:, None, None]
    mean = surface_radius_km(L.ravel(), O.ravel(), craters).reshape(L.shape).mean((1, 2))
    return (mean - surface_radius_km(lat, lon, craters)) * 1e3


def renderer_miss_m(site_dir, photos):
    """Per photograph: how far (m, horizontally) the renderer's own ray cast — its ground lattice
    (:func:`pipeline.synthetic.render.photo_ground`), its rays (:func:`pipeline.synthetic.scene.ray_geometry`)
    and their intersection (:func:`framelets.scene.ground_points`) — from each true feature's
    film position (camera model, distortion applied) meets the ground from the true feature:
    (photo, n, rms, max). The rays' interpolation over 8-px cells is left out."""
    import json
    from framelets.film import FilmFormat
    from framelets.render import RenderOptions
    from framelets.scene import ground_points
    from pipeline.geometry.camera import project
    from pipeline.geometry.frames import moon_stabilized_matrix
    from pipeline.synthetic.render import photo_ground
    from pipeline.synthetic.scene import ray_geometry
    site = read_site(site_dir)
    truth = json.loads((Path(site_dir) / "truth.json").read_text())
    cam = site.camera
    film = FilmFormat.from_camera(cam)
    M = moon_stabilized_matrix(site.datum_position_km, site.datum_velocity_km_s)
    craters = CraterField.generate(**truth["craters"])
    X = np.array([[v["x_km"], v["y_km"], v["z_km"]] for v in truth["features"].values()])
    lat_t, lon_t, _ = latlon_radius(X)
    out = []
    for pid in photos:
        st, R, ground = photo_ground(site, truth, film, M, craters, pid, RenderOptions())
        rho = (X - st) @ M.T
        a, b = project(rho, R, cam.focal_mm)
        ok = cam.in_format(a, b, 0.0) & ((rho @ R[:, 2]) < 0)
        ad, bd = cam.distortion.distort(a[ok], b[ok])
        r0 = ground.median_radius_km
        lat, lon = ground_points(ground, ray_geometry(st, R, M, cam, ad, bd, r0), r0)
        dn = np.radians(lat - lat_t[ok]) * 1737e3
        de = np.radians(lon - lon_t[ok]) * 1737e3 * np.cos(np.radians(lat_t[ok]))
        miss = np.hypot(dn, de)
        out.append((pid, int(ok.sum()), float(np.sqrt(np.mean(miss ** 2))), float(miss.max())))
    return out


def lsm_affine_check(scan_png, trials=60, blur_px=1.5, half_px=16, seed=0):
    """The matching's least squares against a window of a rendered scan seen through a known
    affine map (scales ±3 %, shifts ±0.5 px, resampled at 5th order): the error of the matched
    point, mean and rms (px, u and v). Zero bias here means the model is exact where the scene
    is a plane, and what the matched readings carry comes from the scene's relief."""
    import cv2
    from scipy.ndimage import gaussian_filter, map_coordinates
    from framelets.lsm import lsm
    img = gaussian_filter(cv2.imread(str(scan_png), cv2.IMREAD_UNCHANGED).astype(np.float64), blur_px)
    rng = np.random.default_rng(seed)
    H, W = img.shape
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    errs = []
    for _ in range(trials):
        ref = np.array([rng.integers(60, W - 60), rng.integers(60, H - 60)])
        Ai = np.linalg.inv(np.diag(1.0 + rng.uniform(-0.03, 0.03, 2)))
        t = ref + rng.uniform(-0.5, 0.5, 2)
        su = ref[0] + Ai[0, 0] * (uu - t[0]) + Ai[0, 1] * (vv - t[1])
        sv = ref[1] + Ai[1, 0] * (uu - t[0]) + Ai[1, 1] * (vv - t[1])
        m = lsm(img, ref, map_coordinates(img, [sv, su], order=5, mode="nearest"), ref.astype(float), np.eye(2), half_px)
        if m.ok:
            errs.append(m.uv_px - t)
    e = np.array(errs)
    return len(e), e.mean(0), e.std(0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("site_dir", type=Path)
    ap.add_argument("measured_dir", type=Path)
    a = ap.parse_args(argv)
    rows, X, truth = true_readings(a.site_dir, a.measured_dir)
    r = np.array([[x[2], x[3], x[5], x[6], x[8]] for x in rows])
    am, bm, at, bt, ref = r.T
    ref = ref.astype(bool)
    ea, eb = (am - at) * 1e3, (bm - bt) * 1e3
    fid = np.array([x[0] for x in rows])
    for name, sel in (("references", ref), ("matched", ~ref)):
        for lab, e, c in (("a", ea, at), ("b", eb, bt)):
            k, sk, c0 = scale_fit(c[sel], e[sel], fid[sel])
            print(f"{name:10s} error in {lab} = {k:+.2e} (± {sk:.1e}) · {lab} {c0:+.3f} µm   ({sel.sum()} readings)")
    b_ref = {x[0]: x[6] for x in rows if x[8]}
    dp = np.array([x[6] - b_ref.get(x[0], np.nan) for x in rows])
    sel = ~ref & np.isfinite(dp)
    k_all, sk_all, _ = scale_fit(dp[sel], eb[sel], fid[sel])
    # by the pass that made the reading and by its matching σ: where in the measuring it arises
    info = {(m["feature_id"], m["photo_id"]): m for _, m in csv_rows(a.measured_dir / "matching.csv", MATCH_COLUMNS)
            if m["status"] == "accepted"}
    pas = np.array([info.get((x[0], x[1]), {}).get("pass", "") for x in rows])
    for v in ("1", "2"):
        s = sel & (pas == v)
        if s.sum() > 10:
            k, sk, _ = scale_fit(dp[s], eb[s], fid[s])
            print(f"  pass {v}: {s.sum()} matched readings, {k:+.2e} (± {sk:.1e}) · (b − b_ref)")
    sig = np.array([float(info[(x[0], x[1])]["sigma_px"]) if (x[0], x[1]) in info else np.nan for x in rows])
    ok = sel & np.isfinite(sig)
    q = np.quantile(sig[ok], [0.0, 0.25, 0.5, 0.75, 1.0])
    for lo, hi in zip(q[:-1], q[1:]):
        s = ok & (sig >= lo) & (sig <= hi)
        k, sk, _ = scale_fit(dp[s], eb[s], fid[s])
        print(f"  matching σ {lo:.3f}–{hi:.3f} px: {s.sum()} readings, {k:+.2e} (± {sk:.1e}) · (b − b_ref)")
    red = reduce_site(a.measured_dir, ReduceOptions(charts=False, progress=False))
    ids = red.feature_ids
    Xf = np.array([X[f] for f in ids])
    rt = np.linalg.norm(Xf, axis=1)
    err = (red.radii.radius_km - rt) * 1e3
    h_km = np.mean([np.linalg.norm(p["state_true"][:3]) for p in truth["photos"].values()]) - rt.mean()
    print(f"matched    error in b = {k_all:+.2e} (± {sk_all:.1e}) · (b − b_ref): predicts the site {k_all * h_km * 1e3:+.2f} m "
          f"high (H {h_km:.1f} km); the reduction's mean radius error {err.mean():+.2f} m over {len(ids)} features")
    craters = CraterField.generate(**truth["craters"])
    first = [p for p in next(iter(read_site(a.site_dir).sequences.values()))]
    la, lo, _ = latlon_radius(np.array([truth["photos"][p]["state_true"][:3] for p in (first[0], first[-1])]))
    flight = np.array([np.radians(la[1] - la[0]), np.radians(lo[1] - lo[0]) * np.cos(np.radians(la.mean()))])
    flight /= np.linalg.norm(flight)
    reliefs = [(f"uniform mean over ±{h:.0f} m", window_relief_m(Xf, craters, h)) for h in (50.0, 150.0, 250.0)]
    reliefs.append(("the matched plane (shading-gradient weighted, ±141 m)", matched_relief_m(Xf, craters, flight)))
    for name, d in reliefs:
        A = np.column_stack([d, np.ones_like(d)])
        x, *_ = np.linalg.lstsq(A, err, rcond=None)
        print(f"relief, {name}: {d.mean():+.2f} m (sd {d.std():.1f}); height error = {x[0]:+.3f}·relief "
              f"{x[1]:+.2f} m, correlation {np.corrcoef(d, err)[0, 1]:+.3f}")
    photos = [p for ps in read_site(a.site_dir).sequences.values() for p in ps[2::5]]
    for pid, n, rms, mx in renderer_miss_m(a.site_dir, photos):
        print(f"renderer's ray cast on {pid}: {n} features, miss {rms:.3f} m rms, {mx:.3f} m at most")
    scan = sorted((a.site_dir / "scans" / photos[len(photos) // 2]).glob("framelet_*.png"))[12]
    n, mean, rms = lsm_affine_check(scan)
    print(f"least squares on {scan.parent.name}/{scan.name} seen through known affine maps: {n} matches, error "
          f"mean ({mean[0]:+.5f}, {mean[1]:+.5f}) px, rms ({rms[0]:.5f}, {rms[1]:.5f}) px")


if __name__ == "__main__":
    main()
