"""The scan resolution read from the framelets' size (framelets.detect.scan_scale): every product
scale and the renderer's are found from either dimension (0.5 was refused: 486 rows / 973 = 0.4995),
a stated scale that contradicts the size is refused, and a size of no scale is refused."""
import cv2
import numpy as np
import pytest

from framelets.detect import scan_scale
from framelets.film import FilmFormat
from pipeline.errors import InputError
from pipeline.io.cameras import load_camera
from pipeline.io.samples import resolve_camera


@pytest.fixture(scope="module")
def film():
    return FilmFormat.from_camera(load_camera(resolve_camera("lo-moderate-80mm")))


def _scan(tmp_path, shape):
    p = tmp_path / "framelet_01.png"
    cv2.imwrite(str(p), np.zeros(shape, np.uint8))
    return [p]


@pytest.mark.parametrize("scale", [0.125, 0.25, 0.3, 0.5, 0.75, 1.0, 2.0])
def test_every_scale_is_read_from_the_size(tmp_path, film, scale):
    assert scan_scale(_scan(tmp_path, film.framelet_shape_px(scale)), film) == scale


def test_a_stated_scale_is_checked(tmp_path, film):
    paths = _scan(tmp_path, film.framelet_shape_px(0.5))
    assert scan_scale(paths, film, 0.5) == 0.5
    with pytest.raises(InputError, match="contradicts the scans"):
        scan_scale(paths, film, 0.25)


def test_a_size_of_no_scale_is_refused(tmp_path, film):
    r, c = film.framelet_shape_px(0.5)
    with pytest.raises(InputError, match="fit no resolution"):
        scan_scale(_scan(tmp_path, (r + 7, c)), film)


def test_a_zero_byte_scan_is_named_not_a_traceback(tmp_path, film):
    from framelets.detect import image_size
    empty = tmp_path / "framelet_02.png"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty file"):
        image_size(empty)
    junk = tmp_path / "framelet_03.png"
    junk.write_bytes(b"\x00" * 40)                     # not an image at all: no cv2.error either
    with pytest.raises(InputError, match="cannot decode"):
        image_size(junk)
    # among good scans the scale is still read (the bad files are reported when they are loaded)
    good = _scan(tmp_path, film.framelet_shape_px(0.25))
    assert scan_scale(good + [empty, junk], film) == 0.25
