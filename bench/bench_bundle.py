"""Our self-calibrating bundle adjustment against pycolmap's (Ceres) on the same synthetic block.

    python bench/bench_bundle.py --photos 1000 --points 100000 --json out/bench/bundle.json
    python bench/bench_bundle.py --scaling 100 1000 10000 --points-per-photo 30 --json out/bench/bundle_scaling.json

The block: an aerial-type block of ``photos`` near-vertical frames (80 mm lens, 55 × 55 mm format,
5 µm pixels) in strips at 50 km over terrain of 2 km relief, 75 % forward and 65 % side overlap
(about 11 frames per point), ``points`` points, readings with 0.5 px noise. Both solvers get the
same readings, the same camera model, the same start and the same stopping rule:

- camera model: one camera shared by all frames, focal length, principal point and two radial
  terms free — COLMAP's RADIAL (f, c_x, c_y, k₁, k₂) and our inner cone with x_p, y_p, c, k₁, k₂
  free (Kenefick eq. 1, p₁ = p₂ = k₃ = 0 fixed). The two radial parametrisations differ at second
  order in the distortion; the truth has none, so both families contain it exactly;
- start: the true poses perturbed by 1 mrad and 50 m, points by 50 m, focal length +0.3 %, no
  distortion (identical numbers handed to both);
- datum: one frame fixed and one coordinate of a second (COLMAP: ``BundleAdjustmentGauge.
  TWO_CAMS_FROM_WORLD``; ours: minimal constraints);
- stopping: relative decrease of the cost below 1e-6 (Ceres ``function_tolerance``; ours: the
  relative change of σ₀ below 0.5e-6, σ₀ ∝ √cost), gradient and parameter tolerances off,
  at most 100 iterations.

Each solver runs in its own child process (the block read from a temporary .npz), which reports
its wall time (the adjustment alone, not building the problem), the RMS of the final reprojection
residuals in pixels and its peak resident memory. Ours runs once per sparse factorisation
(``ours-superlu``, the default that needs no compiler; ``ours-cholmod`` where the extra is
installed). Written as ``{"photos", "points", "observations", "ours-superlu": {"wall_s", "rms_px",
"peak_rss_mb", "solver"}, "ours-cholmod": {…}, "pycolmap": {…}}``.
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PIXEL_MM = 0.005
FOCAL_MM = 80.0
FORMAT_MM = 55.0
HEIGHT_KM = 50.0
NOISE_PX = 0.5
FTOL = 1e-6


def make_block(n_photos, n_points, seed=1):
    """Synthetic block (arrays): truth, start and readings; see the module docstring."""
    from pipeline.bundle.rotation import orientation
    from pipeline.synthetic.precision import project
    rng = np.random.default_rng(seed)
    foot = HEIGHT_KM * FORMAT_MM / FOCAL_MM                 # ground footprint, km
    base, spacing = 0.25 * foot, 0.35 * foot
    n_strips = max(int(round(np.sqrt(n_photos * base / spacing))), 1)
    per = int(np.ceil(n_photos / n_strips))
    k = np.arange(n_photos)
    s, j = k // per, k % per
    X, Y = j * base, s * spacing
    ext = np.c_[rng.normal(0, 0.02, (n_photos, 2)), np.where(s % 2, np.pi, 0.0) + rng.normal(0, 0.02, n_photos),
                X, Y, HEIGHT_KM + rng.normal(0, 0.2, n_photos)]
    # points uniformly over the block, each projected into the frames of its neighbourhood
    px = rng.uniform(X.min() - 0.3 * foot, X.max() + 0.3 * foot, n_points)
    py = rng.uniform(Y.min() - 0.3 * foot, Y.max() + 0.3 * foot, n_points)
    pts = np.c_[px, py, rng.uniform(-1.0, 1.0, n_points)]
    sj = np.clip(np.round(py / spacing), 0, n_strips - 1).astype(int)
    jj = np.clip(np.round(px / base), 0, per - 1).astype(int)
    ds, dj = np.meshgrid(np.arange(-3, 4), np.arange(-5, 6), indexing="ij")
    cs, cj = sj[:, None] + ds.ravel(), jj[:, None] + dj.ravel()
    cand = cs * per + cj
    ok = (cs >= 0) & (cs < n_strips) & (cj >= 0) & (cj < per) & (cand < n_photos)
    point = np.broadcast_to(np.arange(n_points)[:, None], cand.shape)[ok]
    photo = cand[ok]
    inner = np.array([0, 0, FOCAL_MM, 0, 0, 0, 0, 0.0])
    xy, uz = project(inner, ext, pts, photo, point, limit_mm=FORMAT_MM)
    with np.errstate(invalid="ignore"):
        vis = (uz < 0) & (np.abs(xy) < FORMAT_MM / 2 - 0.5).all(1)
    photo, point, xy = photo[vis], point[vis], xy[vis]
    # points on at least two frames only, renumbered
    n_on = np.bincount(point, minlength=n_points)
    keep_pt = n_on >= 2
    keep = keep_pt[point]
    remap = np.cumsum(keep_pt) - 1
    photo, point, xy = photo[keep], remap[point[keep]], xy[keep]
    pts = pts[keep_pt]
    xy = xy + rng.normal(0, NOISE_PX * PIXEL_MM, xy.shape)
    ext0 = ext.copy()
    ext0[:, :3] += rng.normal(0, 1e-3, (n_photos, 3))
    ext0[:, 3:] += rng.normal(0, 0.05, (n_photos, 3))
    pts0 = pts + rng.normal(0, 0.05, pts.shape)
    inner0 = inner.copy()
    inner0[2] *= 1.003
    order = np.lexsort((point, photo))
    return {"photo": photo[order], "point": point[order], "xy_mm": xy[order], "ext0": ext0, "pts0": pts0,
            "inner0": inner0, "ext_true": ext, "pts_true": pts}


def run_ours(d):
    from pipeline.bundle.block import Block, free_set
    from pipeline.bundle.solver import Options, adjust
    b = Block(d["photo"], d["point"], d["xy_mm"], np.full(d["photo"].size, NOISE_PX * PIXEL_MM), d["inner0"],
              d["ext0"], d["pts0"], inner_free=free_set(["xp", "yp", "c", "k1", "k2"]))
    t = time.perf_counter()
    res = adjust(b, Options(datum="minimal", tol_sigma0=FTOL / 2, max_iterations=100))
    wall = time.perf_counter() - t
    v = res.residuals_mm[res.used]
    return {"wall_s": wall, "rms_px": float(np.sqrt(np.mean(v ** 2)) / PIXEL_MM), "iterations": len(res.history),
            "converged": bool(res.converged), "sigma0": res.sigma0,
            "c_mm": float(res.block.inner[2]), "solver": res.factor.backend}


def run_pycolmap(d):
    import pycolmap
    from pipeline.bundle.rotation import orientation
    n_photos = d["ext0"].shape[0]
    half = FORMAT_MM / 2 / PIXEL_MM
    size = int(round(2 * half))
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="RADIAL", width=size, height=size,
                          params=[d["inner0"][2] / PIXEL_MM, half, half, 0.0, 0.0], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    flip = np.diag([1.0, -1.0, -1.0])
    T = orientation(d["ext0"][:, 0], d["ext0"][:, 1], d["ext0"][:, 2])
    R = flip @ T                                        # COLMAP camera: x right, y down, z forward
    photo, point, xy = d["photo"], d["point"], d["xy_mm"]
    uv = np.c_[half + xy[:, 0] / PIXEL_MM, half - xy[:, 1] / PIXEL_MM]
    starts = np.searchsorted(photo, np.arange(n_photos + 1))
    for i in range(n_photos):                          # building the problem (not timed)
        sl = slice(starts[i], starts[i + 1])
        p2 = pycolmap.Point2DList([pycolmap.Point2D(u) for u in uv[sl]])
        img = pycolmap.Image(name=f"{i}", points2D=p2, camera_id=1, image_id=i + 1)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(R[i]), -R[i] @ (d["ext0"][i, 3:] * 1e3))
        rec.add_image_with_trivial_frame(img, pose)
    idx_in_image = np.arange(photo.size) - starts[photo]
    by_point = np.argsort(point, kind="stable")
    pstarts = np.searchsorted(point[by_point], np.arange(d["pts0"].shape[0] + 1))
    for q in range(d["pts0"].shape[0]):
        sel = by_point[pstarts[q]:pstarts[q + 1]]
        tr = pycolmap.Track()
        tr.add_elements([pycolmap.TrackElement(int(photo[o]) + 1, int(idx_in_image[o])) for o in sel])
        rec.add_point3D(d["pts0"][q] * 1e3, tr)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_principal_point = True
    opts.refine_extra_params = True
    opts.print_summary = False
    so = opts.ceres.solver_options
    so.function_tolerance = FTOL
    so.gradient_tolerance = 0.0
    so.parameter_tolerance = 0.0
    so.max_num_iterations = 100
    so.num_threads = os.cpu_count() or 1
    config = pycolmap.BundleAdjustmentConfig()
    for i in range(n_photos):
        config.add_image(i + 1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    ba = pycolmap.create_default_bundle_adjuster(opts, config, rec)
    t = time.perf_counter()
    summary = ba.solve()
    wall = time.perf_counter() - t
    err = []
    cam = rec.camera(1)
    for q in rec.point3D_ids():                         # final residuals, after the timing
        p = rec.point3D(q)
        for el in p.track.elements:
            img = rec.image(el.image_id)
            proj = img.project_point(p.xyz)
            err.append(proj - img.points2D[el.point2D_idx].xy)
    err = np.asarray(err)
    cs = getattr(summary, "ceres_summary", None)
    iters = None
    if cs is not None:
        it = getattr(cs, "iterations", None)
        iters = len(it) - 1 if it is not None else getattr(cs, "num_successful_steps", None)
    return {"wall_s": wall, "rms_px": float(np.sqrt(np.mean(err ** 2))), "iterations": iters,
            "f_px": float(cam.params[0]), "report": summary.brief_report().strip()[:300],
            "termination": str(summary.termination_type)}


def _peak_rss_mb():
    """This process's peak resident memory (VmHWM: reset at exec, unlike ru_maxrss, which Linux carries
    over from the parent that forked it)."""
    try:
        for ln in Path("/proc/self/status").read_text().splitlines():
            if ln.startswith("VmHWM:"):
                return int(ln.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(which, path):
    d = dict(np.load(path))
    out = run_ours(d) if which == "ours" else run_pycolmap(d)
    out["peak_rss_mb"] = _peak_rss_mb()
    print(json.dumps(out))


def bench(n_photos, n_points, which=("ours", "pycolmap"), seed=1):
    """Each solver of ``which`` on one block, in its own process: ``ours`` with the default sparse
    factorisation, ``ours-superlu`` / ``ours-cholmod`` with that one (LUNARSHAPE_SPARSE)."""
    d = make_block(n_photos, n_points, seed)
    doc = {"photos": int(n_photos), "points": int(d["pts0"].shape[0]), "observations": int(d["photo"].size)}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "block.npz"
        np.savez(path, **d)
        for w in which:
            env = dict(os.environ)
            if w.startswith("ours-"):
                env["LUNARSHAPE_SPARSE"] = w.split("-", 1)[1]
            p = subprocess.run([sys.executable, __file__, "--child", w.split("-")[0], str(path)], capture_output=True,
                               text=True, env=env)
            if p.returncode != 0:
                doc[w] = {"error": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"exit {p.returncode}"}
            else:
                doc[w] = json.loads(p.stdout.strip().splitlines()[-1])
            print(f"{n_photos} photos {doc['observations']} readings  {w}: {doc[w]}", file=sys.stderr)
    return doc


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=int, default=1000)
    ap.add_argument("--points", type=int, default=100000)
    ap.add_argument("--json", help="write the result here")
    ap.add_argument("--only", nargs="+", choices=["ours", "ours-superlu", "ours-cholmod", "pycolmap"],
                    help="run these solvers (default: ours with SuperLU, with CHOLMOD where scikit-sparse is "
                         "installed, and pycolmap)")
    ap.add_argument("--scaling", type=int, nargs="+", help="our solver alone at these numbers of photographs "
                    "(--points-per-photo points per photograph)")
    ap.add_argument("--points-per-photo", type=int, default=100,
                    help="points per photograph of --scaling (each read on about 11 photographs)")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return _child(*a.child)
    if a.scaling:
        doc = {"points_per_photo": a.points_per_photo,
               "scaling": [bench(n, a.points_per_photo * n, ("ours",)) for n in a.scaling]}
    else:
        import importlib.util
        default = ("ours-superlu",) + (("ours-cholmod",) if importlib.util.find_spec("sksparse") else ()) + ("pycolmap",)
        doc = bench(a.photos, a.points, tuple(a.only) if a.only else default)
    text = json.dumps(doc, indent=2)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
