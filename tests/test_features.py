"""Feature selection (framelets/features.py) on synthetic scans with known blobs, shadows and seams."""
import numpy as np
import pytest

from framelets.features import (candidates, choose, framelet_region, local_maxima, min_eigenvalue_at,
                                selection_mask)
from framelets.film import FilmFormat
from framelets.photo import FrameletSolution
from pipeline.io.cameras import load_camera
from pipeline.io.samples import SAMPLES

SCALE = 0.25


@pytest.fixture(scope="module")
def film():
    return FilmFormat.from_camera(load_camera(SAMPLES / "cameras" / "lo-moderate-80mm.toml"))


def _blobs(shape, centres, sigma=2.5, amp=0.3):
    V, U = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    img = np.full(shape, 0.5)
    for k, (u, v) in enumerate(centres):
        img += (amp if k % 2 else -amp) * np.exp(-((U - u) ** 2 + (V - v) ** 2) / (2 * sigma ** 2))
    return img.astype(np.float32)


def test_candidates_find_the_blobs_and_avoid_shadow_and_saturation():
    rng = np.random.default_rng(2)
    shape = (200, 600)
    centres = np.column_stack([rng.uniform(30, 570, 40), rng.uniform(30, 170, 40)])
    img = _blobs(shape, centres) + rng.normal(0, 0.005, shape).astype(np.float32)
    img[:, 400:480] = 0.02               # a shadow
    img[20:60, 100:160] = 1.0            # saturated
    region = np.ones(shape, bool)
    region[:, 540:] = False              # a masked area (a seam, the edge data)
    mask = selection_mask(img, region, 8)
    uv, eig, con = candidates(img, mask, 8, max_n=100, min_distance_px=6, blob_px=2.5)
    assert len(uv) >= 10
    assert np.all(mask[uv[:, 1], uv[:, 0]])
    # no window of 17 px reaches the shadow, the saturated patch or the masked area
    assert not np.any((uv[:, 0] > 400 - 9) & (uv[:, 0] < 479 + 9))   # shadow: columns 400–479
    assert not np.any((uv[:, 0] > 100 - 9) & (uv[:, 0] < 159 + 9) & (uv[:, 1] > 20 - 9) & (uv[:, 1] < 59 + 9))   # saturated: rows 20–59
    assert np.all(uv[:, 0] < 540)
    # each candidate is near a blob (within the blob's σ and the window)
    ok = [c for c in centres if not (400 - 12 < c[0] < 480 + 12) and c[0] < 530]
    d = np.min(np.hypot(*(uv[:, None, :] - np.array(ok)[None]).transpose(2, 0, 1)), 1)
    assert np.median(d) < 6
    assert np.all(eig > 0) and np.all(con > 0)


@pytest.mark.parametrize("size_px", [3, 9, 17])
def test_local_maxima_are_scikit_images_peaks_in_the_same_order(size_px):
    """cv2.dilate's local maxima against skimage.feature.peak_local_max (the reference it
    replaces for speed): the same pixels, the same order, on a textured scan with plateaus, a
    constant border strip and maxima on the image's edge; none on a constant image."""
    from skimage.feature import peak_local_max
    rng = np.random.default_rng(5)
    img = _blobs((120, 500), np.column_stack([rng.uniform(0, 500, 60), rng.uniform(0, 120, 60)]), sigma=3.0)
    img = np.abs(img - 0.5) + rng.normal(0, 0.01, img.shape).astype(np.float32)
    img[:, :20] = 0.2                                        # a plateau: every pixel its own max
    img[50:53, 300:303] = img.max() + 0.1                    # a flat-topped peak (9 equal pixels)
    thr = float(np.median(img))
    ref = peak_local_max(img, min_distance=1, footprint=np.ones((size_px, size_px), bool), threshold_abs=thr,
                         exclude_border=False)
    got = local_maxima(img, size_px, thr)
    assert len(got) > 20
    np.testing.assert_array_equal(got, ref)
    flat = np.full((40, 40), 0.3, np.float32)
    assert len(local_maxima(flat, size_px, 0.0)) == 0
    assert len(peak_local_max(flat, min_distance=1, footprint=np.ones((size_px, size_px), bool), threshold_abs=0.0,
                              exclude_border=False)) == 0


@pytest.mark.parametrize("block_px", [3, 9])
def test_min_eigenvalue_at_points_is_the_whole_images(block_px):
    """The structure tensor's smaller eigenvalue on crops about the points equals OpenCV's over
    the whole image there: inside, on each edge and in each corner (the image's own border)."""
    import cv2
    rng = np.random.default_rng(7)
    img = cv2.GaussianBlur(rng.normal(0.5, 0.2, (90, 300)).astype(np.float32), (0, 0), 1.5)
    v = np.array([0, 0, 89, 89, 45, 1, 88, 45, 45, 30, 60])
    u = np.array([0, 299, 0, 299, 150, 150, 150, 1, 298, 77, 211])
    whole = cv2.cornerMinEigenVal(img, blockSize=block_px, ksize=3)
    np.testing.assert_array_equal(min_eigenvalue_at(img, block_px, v, u), whole[v, u].astype(float))


def test_selection_mask_counts_dark_pixels_as_a_fraction_of_the_window():
    """A window is in shadow from more than MAX_DARK_FRACTION of dark pixels: with h = 8 (289
    pixels), 5 dark pixels (1.7 %) leave the centre selectable, 6 (2.1 %) do not; one saturated
    pixel anywhere in the window excludes it."""
    from framelets.features import MAX_DARK_FRACTION
    assert 5 / 289 <= MAX_DARK_FRACTION < 6 / 289
    region = np.ones((60, 60), bool)
    for n_dark, ok in ((5, True), (6, False)):
        img = np.full((60, 60), 0.5, np.float32)
        img[30, 22:22 + n_dark] = 0.05                       # inside the window of (30, 30), at its edge
        assert selection_mask(img, region, 8)[30, 30] == ok
        assert selection_mask(img, region, 8)[30, 50]        # far from the dark pixels
    img = np.full((60, 60), 0.5, np.float32)
    img[38, 38] = 1.0
    m = selection_mask(img, region, 8)
    assert not m[30, 30] and m[30, 29] and m[29, 30]


def test_choose_is_denser_near_the_principal_line_and_keeps_its_distance():
    rng = np.random.default_rng(4)
    ab = np.column_stack([rng.uniform(-26, 26, 4000), rng.uniform(-31, 31, 4000)])
    score = rng.uniform(0.5, 1.5, 4000)
    taken = np.array([[0.0, 0.0], [5.0, 5.0]])
    idx = choose(ab, score, 200, sigma_b_mm=13.0, min_separation_mm=1.5, taken_ab_mm=taken)
    assert len(idx) == 200
    sel = ab[idx]
    d = np.hypot(*(sel[:, None] - sel[None]).transpose(2, 0, 1)) + np.eye(len(sel)) * 1e9
    assert d.min() >= 1.5
    assert np.min(np.hypot(*(sel[:, None] - taken[None]).transpose(2, 0, 1))) >= 1.5
    # denser near b = 0: the inner third of the format holds more than its share (1/3)
    assert np.mean(np.abs(sel[:, 1]) < 31 / 3) > 0.45
    assert len(choose(ab, score, 10, 13.0, 1.5, min_score=2.0)) == 0     # nothing good enough


def test_choose_keeps_its_distance_when_a_carried_feature_is_off_the_film():
    """A feature carried from elsewhere that projects far outside this photograph is NaN
    (``Distortion.distort``): it occupies nothing, and must not switch the distance test off for
    the others (one NaN made every minimum distance NaN, and NaN < d is False)."""
    rng = np.random.default_rng(5)
    ab = np.column_stack([rng.uniform(-3, 3, 400), rng.uniform(-3, 3, 400)])
    score = rng.uniform(0.5, 1.5, 400)
    taken = np.array([[0.0, 0.0], [np.nan, np.nan], [np.inf, 1.0], [2.0, -2.0]])
    idx = choose(ab, score, 50, sigma_b_mm=13.0, min_separation_mm=1.5, taken_ab_mm=taken)
    sel = ab[idx]
    assert len(idx) > 0
    assert np.min(np.hypot(*(sel[:, None] - taken[[0, 3]][None]).transpose(2, 0, 1))) >= 1.5
    only_nan = choose(ab, score, 50, 13.0, 1.5, taken_ab_mm=np.full((3, 2), np.nan))
    assert np.array_equal(only_nan, choose(ab, score, 50, 13.0, 1.5))


def test_framelet_region_stays_on_the_framelets_own_film(film):
    fr = film.framelets()[12]
    rows, cols = film.framelet_shape_px(SCALE)
    px = film.scan_pixel_mm / film.magnification / SCALE
    centre = np.array([(cols - 1) / 2, (rows - 1) / 2])
    t_a = 0.5 * (film.sweep_a_mm[0] + film.sweep_a_mm[1])
    t_b = fr.b_start_mm - film.margin_mm + px / 2 + centre[1] * px
    sol = FrameletSolution(12, "framelet_13.png", +1, (rows, cols), np.array([px, 0.0, 0.0, t_a, t_b]), centre)
    half = 10
    reg = framelet_region(sol, film, (rows, cols), half, SCALE)
    V, U = np.nonzero(reg)
    a, b = sol.file_to_photo(np.column_stack([U, V]).astype(float)).T
    reach = (half + 1) * px
    assert b.min() >= fr.b_start_mm + reach and b.max() <= fr.b_start_mm + film.scan_length_mm - reach
    assert np.abs(a).max() <= film.format_mm[0] / 2 - 1.0 - reach
    # most of the scan line is offered: the seams and margins take only the window's reach
    assert reg.any(axis=1).sum() > (film.scan_length_mm - 2 * 1.5 * reach) / px - 3


def test_local_contrast_at_points_is_the_box_filters():
    """The window σ at chosen pixels equals that of the whole-scan box filters of g and g² (OpenCV,
    float32, border replicated) at them, at the border too."""
    import cv2
    from framelets.features import local_contrast_at
    rng = np.random.default_rng(7)
    img = rng.random((60, 90)).astype(np.float32)
    v = np.r_[rng.integers(0, 60, 200), 0, 59, 0]
    u = np.r_[rng.integers(0, 90, 200), 0, 89, 89]
    m = cv2.boxFilter(img, cv2.CV_32F, (9, 9), borderType=cv2.BORDER_REPLICATE)
    m2 = cv2.boxFilter(img * img, cv2.CV_32F, (9, 9), borderType=cv2.BORDER_REPLICATE)
    full = np.sqrt(np.maximum(m2 - m * m, 0.0))[v, u]
    assert np.allclose(local_contrast_at(img, 4, v, u), full, rtol=1e-4, atol=1e-5)       # float32 sums
