"""Pictures of the measuring for a person to look at: feature chips, composites with the features
marked, the closure residuals (``chips.png``, ``composites/<photo>.jpg``, ``matching_residuals.png``)."""
from pathlib import Path

import cv2
import numpy as np

from pipeline.io.files import atomic_write

# BGR: accepted, rejected, reference
COLOURS = {"accepted": (60, 220, 60), "rejected": (40, 40, 255), "reference": (255, 160, 40)}


def write_chips(path, me, features, n):
    """A sheet of chips for a person to look at: per row a feature (its id at the left), its
    reference window, then its matched windows on the other photographs, each labelled with its
    photograph (cross at the reading; red frame when rejected, "ref" on the reference)."""
    good = [f for f in features if len(f.accepted()) >= 3]
    if not good:
        return
    pick = [good[i] for i in np.linspace(0, len(good) - 1, min(n, len(good))).astype(int)]
    h, zoom = me.h * 2, 3
    side = (2 * h + 1) * zoom
    ncol = 1 + max(len(f.readings) for f in pick)
    left = 110                                                    # the feature ids
    sheet = np.full((len(pick) * (side + 4), left + ncol * (side + 4), 3), 40, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, f in enumerate(pick):
        order = [f.ref_photo] + sorted(p for p in f.readings if p != f.ref_photo)
        for j, p in enumerate(order):
            r = f.readings[p]
            if r.framelet < 0 or not np.all(np.isfinite(r.uv_px)):
                continue
            img = me.scans.image(p, r.framelet)                 # at the matching level
            uv = np.asarray(r.uv_px, float) / me.lv
            u, v = np.round(uv).astype(int)
            crop = np.zeros((2 * h + 1, 2 * h + 1), np.float32)
            v0, u0 = max(0, v - h), max(0, u - h)
            c = img[v0:v + h + 1, u0:u + h + 1]
            crop[v0 - (v - h):v0 - (v - h) + c.shape[0], u0 - (u - h):u0 - (u - h) + c.shape[1]] = c
            chip = cv2.resize((crop * 255).astype(np.uint8), (side, side), interpolation=cv2.INTER_NEAREST)
            chip = cv2.cvtColor(chip, cv2.COLOR_GRAY2BGR)
            cx = int((h + uv[0] - u + 0.5) * zoom)
            cy = int((h + uv[1] - v + 0.5) * zoom)
            colour = (0, 255, 0) if r.status != "rejected" else (0, 0, 255)
            cv2.drawMarker(chip, (cx, cy), colour, cv2.MARKER_CROSS, 8, 1)
            if r.status == "rejected":
                cv2.rectangle(chip, (0, 0), (side - 1, side - 1), colour, 2)
            label = f"{p} ref" if j == 0 else p
            cv2.putText(chip, label, (3, 12), font, 0.38, (0, 0, 0), 3, cv2.LINE_AA)     # dark halo, then text
            cv2.putText(chip, label, (3, 12), font, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
            y0, x0 = i * (side + 4) + 2, left + j * (side + 4) + 2
            sheet[y0:y0 + side, x0:x0 + side] = chip
        cv2.putText(sheet, f.fid, (4, i * (side + 4) + side // 2 + 4), font, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", sheet)
    atomic_write(path, buf.tobytes())



def write_composites(out_dir, me, features, mm_per_px=0.08):
    """Each measured photograph's composite (:func:`framelets.output.composite`, framelets placed
    by the film reduction) with its readings marked: circles accepted, crosses rejected, squares
    the features' references. JPEG, ``mm_per_px`` 0.08 (about 690 × 810 pixels)."""
    from framelets.output import composite
    out_dir.mkdir(parents=True, exist_ok=True)
    by_photo = {}
    for f in features:
        for p, r in f.readings.items():
            if np.all(np.isfinite(r.ab_mm)):
                by_photo.setdefault(p, []).append(r)
    for pid, red in sorted(me.reds.items()):
        # the measuring's decoded (lightly blurred) images where it still holds them — the blur is
        # below the mosaic's pixel — else the files (decoding and blurring anew costs more)
        img, C = composite(red, me.film, mm_per_px, load=lambda f, pid=pid: me.scans.cached_uint8(pid, f))
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        for r in by_photo.get(pid, []):
            # photo (a, b) → composite pixel: the inverse of C
            x = int(round((r.ab_mm[0] - C[0, 2]) / C[0, 0]))
            y = int(round((r.ab_mm[1] - C[1, 2]) / C[1, 1]))
            c = COLOURS.get(r.status, COLOURS["accepted"])
            if r.status == "reference":
                cv2.rectangle(img, (x - 6, y - 6), (x + 6, y + 6), c, 2)
            elif r.status == "rejected":
                cv2.drawMarker(img, (x, y), c, cv2.MARKER_TILTED_CROSS, 12, 2)
            else:
                cv2.circle(img, (x, y), 7, c, 2)
        cv2.putText(img, f"{pid}: circles accepted, crosses rejected, squares references", (8, 20),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        atomic_write(out_dir / f"{pid}.jpg", buf.tobytes())


def write_residual_plot(path, features, px_mm):
    """The closure residuals of the accepted readings: as vectors on the format (all photographs,
    magnified), and the distribution of their 2-D test statistic against χ²₂."""
    from contour.figures import plt
    ab, v, T = [], [], []
    for f in features:
        for p, r in f.accepted().items():
            if p != f.ref_photo and r.residual_mm is not None and np.isfinite(r.test):
                ab.append(r.ab_mm)
                v.append(r.residual_mm)
                T.append(r.test)
    if not ab:
        return
    ab, v, T = np.array(ab), np.array(v) * 1e3, np.array(T)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5))
    q = ax1.quiver(ab[:, 0], ab[:, 1], v[:, 0], v[:, 1], np.hypot(v[:, 0], v[:, 1]), angles="xy",
                   scale_units="xy", scale=1.0, cmap="viridis", width=0.003)
    fig.colorbar(q, ax=ax1, label="|residual| µm")
    ax1.set_aspect("equal")
    ax1.set_xlabel("a (mm)")
    ax1.set_ylabel("b (mm)")
    ax1.set_title(f"closure residuals, {len(v)} accepted readings\n(arrows: 1 µm on the film drawn as 1 mm)",
                  fontsize=10)
    hi = max(16.0, float(np.percentile(T, 99.5)))
    ax2.hist(T, bins=np.linspace(0, hi, 50), density=True, color="0.6", label="readings")
    x = np.linspace(0, hi, 200)
    ax2.plot(x, 0.5 * np.exp(-x / 2), "r", label="χ²₂")
    ax2.set_xlabel("2-D test statistic vᵀQ_vv⁻¹v")
    ax2.set_title(f"RMS residual {np.sqrt(np.mean(v ** 2)):.2f} µm per coordinate "
                  f"({np.sqrt(np.mean(v ** 2)) / (px_mm * 1e3):.2f} px)\nmean statistic {np.mean(T):.2f} "
                  "(χ²₂: 2; below 2, the stated σ is on the safe side)", fontsize=10)
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_pictures(out_dir, me, features, chips):
    """The measuring's pictures of ``out_dir``: ``chips.png`` (``chips`` features, none at 0),
    ``composites/`` and ``matching_residuals.png`` (:attr:`MeasureOptions.pictures
    <pipeline.measuring.options.MeasureOptions.pictures>`)."""
    out_dir = Path(out_dir)
    if chips:
        write_chips(out_dir / "chips.png", me, features, chips)
    write_composites(out_dir / "composites", me, features)
    write_residual_plot(out_dir / "matching_residuals.png", features, me.px_mm / me.lv)   # file pixels
