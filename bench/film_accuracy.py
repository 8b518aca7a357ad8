"""Film reduction against the renderer's truth, over every rendered photograph of a site.

Measures what issue 3 asks, against ``scan_truth.json``:

* gray-scale numbers read correctly / flagged / wrong (separately those whose numerals are cut
  off by the framelet edge, whose number is carried from the neighbouring gray scale);
* sawtooth corners (on the frame edge, as the USGS measured them) and gray-scale reference points, pixel error of each mark the adjustment used
  (``marks``); the marks it rejected as outliers are counted apart with their errors
  (``rejected_marks``), and so are marks on framelets it found unusable;
* photographic coordinates of random test points on every usable framelet, inside the format (µm
  at spacecraft scale); the unusable framelets are counted;
* each framelet's magnification (relative error).

Writes the totals and per-photograph figures as JSON (``--json``), with a progress bar.

    python bench/film_accuracy.py SITE_DIR [--scale 1.0] [--photos A01 A02 ...] [--json FILE]
                                  [--camera lo-high-610mm]   (scans rendered with render --camera)
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from framelets.film import FilmFormat
from framelets.photo import reduce_photo
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES
from pipeline.io.site import read_site
from pipeline.io.files import write_json


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float("nan")


def photo_accuracy(pdir, film, scale, n_test=50, red=None):
    """Errors of one photograph's film reduction against its truth (a dict of arrays and counts).

    ``red``: its :class:`framelets.photo.PhotoReduction` when already reduced (else reduced here).
    """
    truth = json.loads((pdir / "scan_truth.json").read_text())
    if red is None:
        red = reduce_photo(pdir, film, scale, progress=False)
    scale = red.scale or scale
    c = dict(on_framelet=0, correct=0, flagged=0, wrong=0, cut_off=0, cut_off_right=0)
    tp, mags, teeth, refs, per_framelet = [], [], [], [], []
    rejected_teeth, rejected_refs = [], []
    rng = np.random.default_rng(0)
    by_file = {f.file: f for f in red.framelets}

    def mark_errors(marks):
        """Pixel errors (file pixels) of mark rows of the reduction against the truth: teeth, refs."""
        te, re_ = [], []
        for m in marks:
            f = by_file[m["file"]]
            t = truth["framelets"][f.index]
            px = np.array([m["u_px"], m["v_px"]])
            if m["kind"] == "sawtooth":
                s = [s for s in t["sawteeth"] if s["number"] == m["number"] and s["corner"] == m["corner"]]
                if s:
                    te.append(px - [s[0]["u_px"], s[0]["v_px"]])
            else:
                r = min(t["reference_points"], key=lambda r: np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]))
                if np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]) < 20:
                    re_.append(px - [r["u_px"], r["v_px"]])
        return te, re_

    # only what the adjustment used counts as the reduction's accuracy; what it rejected, apart
    teeth, refs = mark_errors([m for m in red.marks if by_file[m["file"]].usable])
    rejected_teeth, rejected_refs = mark_errors(red.rejected_marks)
    for f in red.framelets:
        if not f.usable:
            continue
        t = truth["framelets"][f.index]
        for g in f.marks.gray_scales:
            px = f.marks.to_file_px(g.reference_px)
            r = min(t["reference_points"], key=lambda r: np.hypot(r["u_px"] - px[0], r["v_px"] - px[1]))
            if g.cut_off:
                c["cut_off"] += 1
                c["cut_off_right"] += int(g.number_ok and g.number == r["number"])
            else:
                c["on_framelet"] += 1
                c["flagged" if not g.number_ok else "correct" if g.number == r["number"] else "wrong"] += 1
        T = np.array(t["pixel_to_photo"])
        rows, cols = f.shape
        P = np.stack([rng.uniform(0, cols - 1, n_test), rng.uniform(0, rows - 1, n_test)], 1)
        true = P @ T[:, :2].T + T[:, 2]
        inside = (np.abs(true) <= np.array(film.format_mm) / 2).all(1)    # points of the photograph
        e = (f.file_to_photo(P[inside]) - true[inside]) * 1e3
        tp.append(e)
        per_framelet.append(_rms(e))
        mags.append(f.magnification(film, scale) / t["magnification"] - 1)
    return dict(counts=c, test_points_um=np.vstack(tp) if tp else np.zeros((0, 2)), magnification=np.array(mags),
                teeth_px=np.reshape(teeth, (-1, 2)), refs_px=np.reshape(refs, (-1, 2)),
                rejected_teeth_px=np.reshape(rejected_teeth, (-1, 2)), rejected_refs_px=np.reshape(rejected_refs, (-1, 2)),
                framelet_rms_um=np.array(per_framelet), n_framelets=len(red.framelets),
                n_unusable=sum(not f.usable for f in red.framelets),
                n_marks_on_unusable=sum(1 for m in red.marks if not by_file[m["file"]].usable),
                n_problems=len(red.problems))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("site_dir")
    ap.add_argument("--scale", type=float, default=None, help="scan resolution (default: read from the scans)")
    ap.add_argument("--photos", nargs="+")
    ap.add_argument("--json", help="write the figures to this JSON file")
    ap.add_argument("--camera", help="a camera of samples/cameras other than the site's: SITE_DIR/scans-<camera>")
    a = ap.parse_args()
    site_dir = Path(a.site_dir)
    camera = load_camera(SAMPLES / "cameras" / f"{a.camera}.toml") if a.camera else read_site(site_dir).camera
    film = FilmFormat.from_camera(camera)
    scans = site_dir / (f"scans-{a.camera}" if a.camera else "scans")
    dirs = [p for p in sorted(scans.iterdir())
            if (p / "scan_truth.json").exists() and (not a.photos or p.name in a.photos)]
    res = {p.name: photo_accuracy(p, film, a.scale) for p in tqdm(dirs, desc="film accuracy", unit="photo")}
    tot = {k: sum(r["counts"][k] for r in res.values()) for k in next(iter(res.values()))["counts"]}
    cat = lambda key: np.concatenate([r[key] for r in res.values()])
    tp, teeth, refs = cat("test_points_um"), cat("teeth_px"), cat("refs_px")
    rej_teeth, rej_refs = cat("rejected_teeth_px"), cat("rejected_refs_px")
    p99 = lambda x: float(np.percentile(np.hypot(*x.T), 99)) if len(x) else float("nan")
    doc = {
        "site_dir": str(site_dir), "scale": a.scale, "photos": len(res),  # None: read from the scans
        "framelets": int(sum(r["n_framelets"] for r in res.values())),
        "unusable_framelets": int(sum(r["n_unusable"] for r in res.values())),
        "marks_on_unusable_framelets": int(sum(r["n_marks_on_unusable"] for r in res.values())), "numbers": tot,
        "test_points_rms_um": _rms(tp), "test_points_p99_um": float(np.percentile(np.abs(tp), 99)),
        "worst_framelet_rms_um": float(np.nanmax(cat("framelet_rms_um"))),
        "magnification_rms": _rms(cat("magnification")),
        "sawteeth_n": len(teeth), "sawteeth_rms_px": [_rms(teeth[:, 0]), _rms(teeth[:, 1])],
        "sawteeth_p99_px": p99(teeth),
        "references_n": len(refs), "references_rms_px": [_rms(refs[:, 0]), _rms(refs[:, 1])],
        # null when the adjustment rejected none (JSON has no NaN)
        "rejected_sawteeth_n": len(rej_teeth),
        "rejected_sawteeth_rms_px": [_rms(rej_teeth[:, 0]), _rms(rej_teeth[:, 1])] if len(rej_teeth) else None,
        "rejected_references_n": len(rej_refs),
        "rejected_references_rms_px": [_rms(rej_refs[:, 0]), _rms(rej_refs[:, 1])] if len(rej_refs) else None,
        "per_photo": {pid: {"test_points_rms_um": _rms(r["test_points_um"]), "sawteeth_rms_px": _rms(r["teeth_px"]),
                            "magnification_rms": _rms(r["magnification"]), "problems": r["n_problems"],
                            "unusable_framelets": r["n_unusable"], "rejected_marks": len(r["rejected_teeth_px"]) + len(r["rejected_refs_px"]),
                            **r["counts"]} for pid, r in res.items()},
    }
    if a.json:
        write_json(a.json, doc)
    print(f"{doc['photos']} photographs, {doc['framelets']} framelets, {doc['unusable_framelets']} unusable")
    print(f"numbers on the framelet read correctly: {tot['correct']}/{tot['on_framelet']}; flagged "
          f"{tot['flagged']}; wrong: {tot['wrong']}; cut off, carried correctly: {tot['cut_off_right']}/{tot['cut_off']}")
    print(f"sawteeth: {len(teeth)} corners, RMS u {doc['sawteeth_rms_px'][0]:.3f} v {doc['sawteeth_rms_px'][1]:.3f} px "
          f"(p99 {doc['sawteeth_p99_px']:.3f}); gray-scale references: {len(refs)}, RMS u "
          f"{doc['references_rms_px'][0]:.3f} v {doc['references_rms_px'][1]:.3f} px (marks the adjustment used)")
    rms_uv = lambda x: f" (RMS u {_rms(x[:, 0]):.2f} v {_rms(x[:, 1]):.2f} px)" if len(x) else ""
    print(f"rejected by the adjustment as outliers, not counted above: {len(rej_teeth)} sawteeth{rms_uv(rej_teeth)}, "
          f"{len(rej_refs)} references{rms_uv(rej_refs)}; {doc['marks_on_unusable_framelets']} marks on unusable framelets")
    print(f"test points: RMS {doc['test_points_rms_um']:.2f} µm, p99 {doc['test_points_p99_um']:.2f} µm, worst framelet "
          f"{doc['worst_framelet_rms_um']:.2f} µm; magnification error RMS {doc['magnification_rms']:.2e}")


if __name__ == "__main__":
    from pipeline.errors import InputError
    try:
        main()
    except InputError as e:
        print(f"film_accuracy: error: {e}", file=sys.stderr)
        sys.exit(2)
