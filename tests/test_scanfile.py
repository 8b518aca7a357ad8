"""Scans and labels as the field distributes them (:mod:`framelets.scanfile`): the USGS labels of
three real frames (PDS3 and ISIS2, public domain, tests/data/real/lo2isis) read to the fiducials
gathered from them by hand, a real PDS3 product's pixels through GDAL, an ISIS3 cube, and
``lunarshape marks`` on a cube of the real crop finding what it finds on the JPEG."""
import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from framelets.scanfile import read_label, read_pixels
from pipeline.cli import main
from pipeline.errors import InputError

DATA = Path(__file__).resolve().parent / "data" / "real"
LO2ISIS = DATA / "lo2isis"
LABELS = {"3083_med_isis2_cropped.lbl": (3083, "medium", 6), "3133_h1_cropped.lbl": (3133, "high", 30),
          "4164H_Full_mirror_cropped.lbl": (4164, "high", 30)}


@pytest.mark.parametrize("name", sorted(LABELS))
def test_an_isis2_label_gives_its_frame_and_the_usgs_fiducials(name):
    """Frame number, camera and every fiducial (id, sample, line at 50 µm, x, y in mm) as the hand-made
    fiducials.csv has them from the same labels."""
    frame, camera, n = LABELS[name]
    lab = read_label(LO2ISIS / name)
    assert (lab.kind, lab.frame_number, lab.camera, lab.scan_um, lab.product_um) == ("ISIS2", frame, camera, 25.0, 50.0)
    rows = [r for r in csv.DictReader(open(DATA / "fiducials.csv")) if r["file"] == name]
    assert len(rows) == n == len(lab.fiducial_id)
    assert list(lab.fiducial_id) == [r["fiducial_id"] for r in rows]
    for key, arr in (("sample", lab.fiducial_sample_px), ("line", lab.fiducial_line_px), ("x_mm", lab.fiducial_x_mm),
                     ("y_mm", lab.fiducial_y_mm)):
        assert np.array_equal(arr, [float(r[key]) for r in rows]), key


def test_the_pds3_product_says_what_its_isis2_label_says():
    """3133H as the USGS PDS3 product (``LO:FIDUCIAL_*``) and as ISIS2 (``ISIS_INSTRUMENT``): one frame."""
    pds, isis = read_label(LO2ISIS / "3133_h1.pds_cropped.img"), read_label(LO2ISIS / "3133_h1_cropped.lbl")
    assert pds.kind == "PDS3" and pds.instrument == "24INCH_FLC" and pds.camera == "high"
    assert (pds.frame_number, pds.scan_um, pds.product_um) == (3133, 25.0, 50.0)
    assert pds.fiducial_id == isis.fiducial_id
    for a in ("fiducial_sample_px", "fiducial_line_px", "fiducial_x_mm", "fiducial_y_mm"):
        assert np.array_equal(getattr(pds, a), getattr(isis, a)), a


def test_a_pds3_pointer_off_its_pixels_is_refused_and_a_right_one_read(tmp_path):
    """The fixture's label lost 9 bytes after it was made, so ^IMAGE points before the pixels: read
    there they range over 1e-42…1e31 against the label's 29…170 — refused, saying so. With the
    pointer set where the pixels are (the file's last 5 × 151 × 4 bytes), GDAL reads them: all
    within 29…170, as the label's MINIMUM and MAXIMUM say."""
    src = LO2ISIS / "3133_h1.pds_cropped.img"
    with pytest.raises(InputError, match="MINIMUM…MAXIMUM 29…170"):
        read_pixels(src)
    b = src.read_bytes()
    start = len(b) - 5 * 151 * 4 + 1                           # PDS byte pointers count from 1
    fixed = tmp_path / "3133_h1.img"
    fixed.write_bytes(b.replace(b"^IMAGE = 3671 <BYTES>", f"^IMAGE = {start} <BYTES>".encode()))
    raw = np.frombuffer(b[start - 1:], "<f4").reshape(5, 151)
    assert 29 <= raw.min() and raw.max() <= 170
    img = read_pixels(fixed)
    # real-valued DN within 0…255 keep their values
    assert img.shape == (5, 151) and img.dtype == np.uint8 and np.array_equal(img, np.round(raw).astype(np.uint8))


def _cube_of(image, path, dtype="float32"):
    import warnings
    import rasterio
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                       # no georeferencing: a film scan
        with rasterio.open(path, "w", driver="ISIS3", width=image.shape[1], height=image.shape[0], count=1,
                           dtype=dtype) as ds:
            ds.write(image.astype(dtype), 1)
    return path


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
def test_an_isis3_cube_is_read_as_its_pixels(tmp_path, dtype):
    """8-bit and real DN kept; 16-bit data scaled by their percentiles (order kept); ISIS's 8-bit
    special values (0 NULL, 255 saturation) are no data: 0."""
    rng = np.random.default_rng(2)
    img = rng.integers(1, 255, (40, 60)).astype(float)
    if dtype == "uint16":
        img *= 200.0
    cube = _cube_of(img, tmp_path / "x.cub", dtype)
    got = read_pixels(cube)
    assert got.shape == img.shape and got.dtype == np.uint8
    if dtype == "uint16":
        order = np.argsort(img.ravel(), kind="stable")
        assert np.all(np.diff(got.ravel()[order].astype(int)) >= 0) and got.max() == 255 and got.min() == 0
    else:
        assert np.array_equal(got, img.astype(np.uint8))
    assert read_label(cube).kind == "ISIS3" and read_label(cube).fiducial_id == ()
    if dtype == "uint8":
        img[0, 0], img[0, 1] = 0, 255
        assert read_pixels(_cube_of(img, tmp_path / "s.cub", dtype))[0, :2].tolist() == [0, 0]


def test_files_that_are_no_scan_are_named(tmp_path):
    (tmp_path / "empty.cub").write_bytes(b"")
    (tmp_path / "text.img").write_text("not a label = (")
    with pytest.raises(InputError, match="empty file"):
        read_pixels(tmp_path / "empty.cub")
    with pytest.raises(InputError, match="cannot be read as an image"):
        read_pixels(tmp_path / "text.img")
    with pytest.raises(InputError, match="not PVL"):
        read_label(tmp_path / "text.img")
    with pytest.raises(InputError, match="no such file"):
        read_pixels(tmp_path / "nowhere.cub")


def test_marks_on_a_cube_of_the_real_crop(tmp_path, capsys):
    """lo.crp.jpg's pixels as an ISIS3 cube: ``lunarshape marks`` finds the same marks (846 read)."""
    img = cv2.imread(str(DATA / "lo.crp.jpg"), cv2.IMREAD_GRAYSCALE)
    cube = _cube_of(img, tmp_path / "crp.cub")               # real-valued DN, as the USGS products
    for src, out in ((DATA / "lo.crp.jpg", tmp_path / "png"), (cube, tmp_path / "cub")):
        main(["-q", "marks", str(src), "--out", str(out), "--scan-um", "50"])
    capsys.readouterr()
    a = list(csv.DictReader(open(tmp_path / "png" / "marks.csv")))
    b = list(csv.DictReader(open(tmp_path / "cub" / "marks.csv")))
    assert a == b and len(a) > 20
    doc = json.loads((tmp_path / "cub" / "marks.json").read_text())
    assert doc["number"]["text"] == "846" and doc["label"]["kind"] == "ISIS3"


@pytest.mark.parametrize("edit, key", [(("LO:FIDUCIAL_COORDINATE_MICRON = 50 <um>", "LO:FIDUCIAL_COORDINATE_MICRON = -50 <um>"),
                                        "product pixel"),
                                       (("LO:FIDUCIAL_COORDINATE_MICRON = 50 <um>", "LO:FIDUCIAL_COORDINATE_MICRON = 0 <um>"),
                                        "product pixel"),
                                       (("FRAME_NUMBER = 3133", "FRAME_NUMBER = 1e999"), "FRAME_NUMBER"),
                                       (("FRAME_NUMBER = 3133", "FRAME_NUMBER = 31.5"), "FRAME_NUMBER")])
def test_a_label_value_out_of_its_range_is_named(tmp_path, edit, key):
    """A negative product pixel crashed marks deep in the pixel-size search, an infinite frame
    number in int(): both named where read (the hostile review)."""
    b = (LO2ISIS / "3133_h1.pds_cropped.img").read_bytes()
    assert edit[0].encode() in b
    f = tmp_path / "x.img"
    f.write_bytes(b.replace(edit[0].encode(), edit[1].encode()))
    with pytest.raises(InputError, match=key):
        read_label(f)


def test_an_image_so_named_has_no_label(tmp_path):
    """A PNG named .cub is read through GDAL and has no label (it was "PDS3" with every field None)."""
    img = cv2.imread(str(DATA / "lo.crp.jpg"), cv2.IMREAD_GRAYSCALE)
    f = tmp_path / "crp.cub"
    cv2.imwrite(str(tmp_path / "crp.png"), img)
    f.write_bytes((tmp_path / "crp.png").read_bytes())
    assert read_label(f) is None and np.array_equal(read_pixels(f), img)
