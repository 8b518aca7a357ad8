"""The measuring's options and constants (:class:`MeasureOptions`), without NumPy: the command
line reads its defaults from here."""
from dataclasses import dataclass
from pipeline.moon import LOLA_MEAN_RADIUS_KM


REFERENCE_SIGMA_PX = 0.05    # the matching σ of a feature's own pixel (its definition) on its reference
# A match's error the features' closure cannot see: a bias common to a feature's matches along the
# parallax is taken up by the feature's height. Measured against the renderer's truth on IP-5 at ¼
# scale (bench/measure_accuracy.py): 2.2 µm along the track between neighbouring photographs,
# 0.16 px of 13.9 µm; 0.2 px here, in pixels at ¼ scale (MeasureOptions.px scales it with the
# resolution, so it is the same on the film: 2.8 µm). At 25 µm, 0.2 px of the level matched on
# (1.4 µm) gave χ²/n 0.68 on A01–A04 of IP-5 but 1.41 on the whole site (features on up to seven
# photographs: the bias grows with the base), and a swing 5σ off: the floor stays on the film.
MATCH_FLOOR_PX = 0.2
# LSM window half side in pixels at ¼ scale (MeasureOptions.px scales it with the resolution): IP-5
# at 25 µm points 1.09 m RMS at 12, 0.97 m at 16 and 1.11 m at 20 (more windows cross a seam)
HALF_WINDOW_PX = 16
# a feature is carried only to the photographs whose format, grown by this, holds its ground point
# (SiteGeometry.may_see, all at once; match() decides): its readings refine the point by far less
# than the margin (a 1 km change of height at 50 km shifts a point at the edge of the 80 mm
# camera's format by ≲ 0.6 mm, of the 610 mm camera's by ≲ 2.2 mm)
CARRY_MARGIN_MM = 10.0
MAX_MATCH_SIGMA_PX = 0.5     # a match less certain than this has found no texture to hold on to
# significance of the closure screen's test of a reading (the false-rejection rate of a good
# one). At Baarda's classic 0.1 % (bound 13.82) a displacement of 5σ near the parallax, whose
# non-centrality in its feature's intersection is only λ ≈ 14–22, is rejected with 58–87 %
# power: 3 of 1,397 planted over the six sites (both timings) were kept. At 1 % (bound 9.21)
# the power is 82–97 % there, 99 % from λ = 27.4: the six sites measured with it rejected all
# 1,392 planted, and 0.06–0.67 % of the clean readings (0.04–0.55 % at 0.1 %); pointing was
# better on all twelve runs, by 0.01–0.07 m (the heavy-tailed readings it now rejects cost it). Readings it rejects in the first pass are
# re-matched in the second (re-predicted from the first attitude) and tested again.
SCREEN_ALPHA = 0.01
MATCH_COLUMNS = ["feature_id", "photo_id", "status", "reason", "pass", "framelet", "u_px", "v_px",
                 "ncc", "ncc_final", "sigma_px", "sigma_mm", "test_chi2", "a_mm", "b_mm"]


@dataclass
class MeasureOptions:
    """Options of :func:`measure_site` (pixel sizes at ``scale`` 0.25 grow with the scale)."""

    per_photo: int = 20              # new features per photograph (Jones ≈ 15, + a third for the losses)
    half_window_px: int = None       # LSM window half side, file pixels (default HALF_WINDOW_PX at 0.25)
    blur_px: float = None            # Gaussian σ applied to the scans before matching (default 1.5 px at 0.25: of
                                     # 1.0–2.5 px on IP-5, 1.3–1.7 point best (1.9–2.0 m RMS); 1.0 loses the first attitude)
    detect_smooth_px: float = None   # σ of the blobs sought (default 4 px at 0.25)
    search_first_px: float = None    # NCC search radius on the first transfer (default 40 px at 0.25)
    search_px: float = None          # once the ground point is intersected (default 10 px at 0.25)
    search_second_px: float = None   # in the second pass (default 5 px at 0.25)
    radius_guess_km: float = LOLA_MEAN_RADIUS_KM
    start_attitude: dict = None      # sequence → (swing, tilt, roll) rad; default the site's or zero
    min_ncc: float = 0.6
    min_photos: int = 3
    sigma_b_mm: float = 0.2 * 65.0   # Jones' concentration about the principal line (b = 0)
    second_pass: bool = True
    screen_alpha: float = SCREEN_ALPHA   # significance of the closure screen's test of a reading
    noise_rounds: int = 3            # error model ↔ screening alternations (3: stable to 1 % in k on IP-5, IP-7)
    chips: int = 12
    progress: bool = True
    relief: float = 1.5              # > 0: a bump of relief of this many blob scales (detect_smooth_px) at the
                                     # centre of the LSM window, matched along the parallax (framelets.lsm); 0: none
    joint_relief: bool = True        # with relief: one bump height per feature, from all its matches (Measurer.joint_relief)
    weight_sigma: float = None       # σ of the LSM window's Gaussian weights, in half-window sides (None: uniform)
    floor_px: float = None           # a-priori floor of the matching σ in level pixels (default MATCH_FLOOR_PX at 0.25)
    level: int = None                # pyramid level matched on (None: the coarsest whose blur stays ≥ 2.5 px,
                                     # 1 at 25 µm: the blurred scan loses nothing at half its pixels)
    # the pictures of the measuring, drawn by the command's charts: callable(out_dir, measurer, features,
    # chips), e.g. contour.measure_plots.write_pictures; None draws none (the measuring does not draw)
    pictures: object = None

    def px(self, scale, base, least=3.0):
        return max(least, base * scale / 0.25)
