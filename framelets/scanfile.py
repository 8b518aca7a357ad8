"""Scans as the field distributes them: the pixels of a JPEG, PNG or TIFF, of a PDS3 ``.IMG`` or an
ISIS ``.cub``, and what a Lunar Orbiter label says of the frame.

The USGS Lunar Orbiter products come as PDS3 images (``LO-L-LO3/4/5-4-CDR-V1.0``: the frame's
mosaicked framelets at 50 µm, with the measured fiducials in ``LO:FIDUCIAL_*`` keys), as ISIS2
qubes (``QUBE.ISIS_INSTRUMENT.FIDUCIAL_*``) and, after ``lo2isis``, as ISIS3 cubes
(``IsisCube.Instrument.Fiducial*``). Their pixels are read through GDAL (rasterio: its PDS and
ISIS3 drivers), anything else common through OpenCV; their labels through :mod:`pvl`, the Python
implementation of the PDS / ISIS label language (chosen over ``pdr``: the labels are all we need of
it, GDAL reads the pixels, and ``pvl`` is what ALE and the ISIS tools use).

The fiducials are in the label's pixels at ``FIDUCIAL_COORDINATE_MICRON`` (50 µm) and their
calibrated coordinates in mm at spacecraft film scale (USGS, ``LoCameraFiducialMap``).

References
----------
PDS Lunar Orbiter data set ``LO-L-LO3/4/5-4-CDR-V1.0`` (USGS, 2010); ISIS3 ``isis/src/lo/objs/
LoCameraFiducialMap``, ``isis/src/lo/apps/lo2isis`` (public domain).
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError

#: what OpenCV reads; everything else goes to GDAL
RASTER_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp"}
#: PDS3 and ISIS files (GDAL's PDS and ISIS3 drivers), and detached labels
LABELLED_SUFFIXES = {".img", ".cub", ".lbl"}


@dataclass
class FrameLabel:
    """What a Lunar Orbiter label says of its frame (None where it does not say)."""

    path: Path
    kind: str                       # "PDS3", "ISIS2" or "ISIS3"
    frame_number: int = None
    instrument: str = None          # the label's INSTRUMENT_ID
    scan_um: float = None           # the film strip's scan resolution (25 µm)
    product_um: float = None        # the product's pixel (50 µm): the fiducials' pixels
    fiducial_id: tuple = ()
    fiducial_sample_px: np.ndarray = None
    fiducial_line_px: np.ndarray = None
    fiducial_x_mm: np.ndarray = None
    fiducial_y_mm: np.ndarray = None
    stated_range: tuple = None      # a PDS3 image's MINIMUM, MAXIMUM (None where not stated)

    @property
    def camera(self):
        """``"high"`` (610 mm) or ``"medium"`` (80 mm), from the instrument's name; None if neither."""
        i = (self.instrument or "").upper()
        if "24" in i or "610" in i or "HIGH" in i:
            return "high"
        if "80" in i or "MEDIUM" in i:
            return "medium"
        return None


def read_label(path):
    """The :class:`FrameLabel` of a PDS3 product, an ISIS2 qube label or an ISIS3 cube, or None when
    the file has no PVL label (a JPEG, PNG or TIFF); a label without fiducials has empty arrays."""
    p = Path(path)
    if p.suffix.lower() not in LABELLED_SUFFIXES:
        return None
    try:
        with open(p, "rb") as fh:
            head = fh.read(4)
    except OSError as e:
        raise InputError(p, f"cannot be read: {e.strerror or e}") from None
    if head.startswith((b"\x89PNG", b"\xff\xd8", b"II*\x00", b"MM\x00*")):   # a PNG, JPEG or TIFF so named
        return None
    import warnings
    with warnings.catch_warnings():                    # pvl 1.3 warns of its own deprecated Units class
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import pvl
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            lab = pvl.load(str(p))
    except (pvl.exceptions.LexerError, pvl.exceptions.ParseError, ValueError, UnicodeDecodeError) as e:
        raise InputError(p, f"its label is not PVL ({str(e).splitlines()[0][:120]}); expected a PDS3 or ISIS "
                         "label") from None
    except OSError as e:
        raise InputError(p, f"cannot be read: {e.strerror or e}") from None
    if "IsisCube" in lab:                                              # ISIS3 (lo2isis)
        ins = lab["IsisCube"].get("Instrument", {})
        keys = dict(frame="FrameNumber", instrument="InstrumentId", ids="FiducialId", s="FiducialSamples",
                    l="FiducialLines", x="FiducialXCoordinates", y="FiducialYCoordinates")
        return _label(p, "ISIS3", ins, keys, None, None)
    if "QUBE" in lab:                                                  # ISIS2
        q = lab["QUBE"]
        ins = q.get("ISIS_INSTRUMENT", {})
        keys = dict(frame="FRAME_NUMBER", instrument="INSTRUMENT_ID", ids="FIDUCIAL_ID", s="FIDUCIAL_SAMPLES",
                    l="FIDUCIAL_LINES", x="FIDUCIAL_X_COORDINATES", y="FIDUCIAL_Y_COORDINATES")
        return _label(p, "ISIS2", ins, keys, q.get("ISIS_INGESTION", {}).get("SCAN_RESOLUTION"),
                      ins.get("FIDUCIAL_COORD_MICRON", q.get("OUTPUT_MICRON")))
    if "PDS_VERSION_ID" not in lab:                                   # no label we know (a PNG named .cub)
        return None
    keys = dict(frame="FRAME_NUMBER", instrument="INSTRUMENT_ID", ids="LO:FIDUCIAL_ID", s="LO:FIDUCIAL_SAMPLES",
                l="LO:FIDUCIAL_LINES", x="LO:FIDUCIAL_X_COORDINATES", y="LO:FIDUCIAL_Y_COORDINATES")
    out = _label(p, "PDS3", lab, keys, lab.get("LO:FILMSTRIP_SCAN_RESOLUTION"),
                 lab.get("LO:FIDUCIAL_COORDINATE_MICRON", lab.get("LO:FILMSTRIP_SCAN_PROCESSING_RESOLUTION")))
    img = lab.get("IMAGE", {})
    lo, hi = _number(img.get("MINIMUM")), _number(img.get("MAXIMUM"))
    if lo is not None and hi is not None:
        out.stated_range = (lo, hi)
    return out


def _number(v):
    """A label value as a float: a plain number, a pvl Quantity, or text such as ``50um``."""
    import re
    if v is None:
        return None
    v = getattr(v, "value", v)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    m = re.match(r"\s*([-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)", str(v))
    return float(m.group(1)) if m else None


def _label(path, kind, group, keys, scan_um, product_um):
    def arr(k):
        v = group.get(keys[k])
        if v is None:
            return np.zeros(0)
        vals = [_number(x) for x in (v if isinstance(v, (list, tuple)) else [v])]
        if any(x is None or not np.isfinite(x) for x in vals):
            raise InputError(path, f"key {keys[k]} holds a value that is not a number; expected numbers")
        return np.array(vals, float)
    ids = group.get(keys["ids"]) or ()
    ids = tuple(str(i) for i in (ids if isinstance(ids, (list, tuple)) else [ids]))
    s, ln, x, y = arr("s"), arr("l"), arr("x"), arr("y")
    if not (len(ids) == s.size == ln.size == x.size == y.size):
        raise InputError(path, f"the label's fiducials disagree in number ({len(ids)} ids, {s.size} samples, "
                         f"{ln.size} lines, {x.size} x, {y.size} y); expected one of each per fiducial")
    frame = _number(group.get(keys["frame"]))
    if frame is not None and not (0 <= frame <= 99999 and float(frame).is_integer()):
        raise InputError(path, f"key {keys['frame']} = {group.get(keys['frame'])!r}: expected a frame number, a "
                         "whole number 0–99999")
    um = [_number(scan_um), _number(product_um)]
    for v, what in zip(um, ("scan resolution", "product pixel (the fiducials' pixel)")):
        if v is not None and not (0 < v <= 200):
            raise InputError(path, f"its {what} is {v!r} µm; expected a pixel of 0–200 µm on the film (USGS: 25 "
                             "or 50)")
    return FrameLabel(Path(path), kind, None if frame is None else int(frame),
                      None if group.get(keys["instrument"]) is None else str(group.get(keys["instrument"])),
                      um[0], um[1], ids, s, ln, x, y)


def read_pixels(path):
    """The pixels of a scan as an 8-bit grey image, or :class:`InputError` naming the file.

    A colour image is made grey. Data whose valid values all lie in 0…255 (8-bit products, and the
    USGS real-valued ones, which carry the film's DN) keep their values; wider data (16-bit, other
    real ranges) are scaled by their own 0.1 and 99.9 percentiles. ISIS's special pixels and a
    product's NULL (masked by GDAL) become 0."""
    import cv2
    p = Path(path)
    if not p.is_file():
        raise InputError(p, "no such file; expected a scan (JPEG, PNG, TIFF, PDS3 .IMG or ISIS .cub)")
    if p.stat().st_size == 0:
        raise InputError(p, "empty file (0 bytes): expected a scan")
    if p.suffix.lower() in RASTER_SUFFIXES:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(p, "cannot be read as an image; expected a scan (JPEG, PNG, TIFF)")
        return img
    return _gdal_pixels(p)


def _gdal_pixels(p):
    import warnings
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)      # a film scan has no map
            with rasterio.open(p) as ds:
                a = ds.read(1, masked=True)
                driver = ds.driver
    except RasterioIOError as e:
        raise InputError(p, f"cannot be read as an image ({str(e)[:160]}); expected a scan (JPEG, PNG, TIFF, "
                         "PDS3 .IMG or ISIS .cub)") from None
    data = np.ma.masked_invalid(a.astype(float))
    good = data.compressed()
    if good.size == 0:
        raise InputError(p, f"holds no valid pixel (all NULL or special values, {driver})")
    label = read_label(p) if p.suffix.lower() in LABELLED_SUFFIXES else None
    _check_range(p, good, label)
    if good.min() >= 0 and good.max() <= 255:
        return np.round(data.filled(0.0)).astype(np.uint8)
    lo, hi = np.percentile(good, [0.1, 99.9])
    if hi <= lo:
        hi = lo + 1.0
    out = np.clip((data.filled(lo) - lo) / (hi - lo) * 255.0, 0, 255)
    return np.round(out).astype(np.uint8)


def _check_range(p, good, label):
    """A product's pixels far outside the range its label states mean they were not read where they
    are (a pointer to the data moved by an edited label, a wrong type): refused, not shown."""
    if label is None or label.stated_range is None:
        return
    lo, hi = label.stated_range
    if good.min() < lo - 1 or good.max() > hi + 1:
        raise InputError(p, f"its pixels range over {good.min():.4g}…{good.max():.4g}, outside the label's "
                         f"MINIMUM…MAXIMUM {lo:g}…{hi:g}: the ^IMAGE pointer or SAMPLE_TYPE does not match the "
                         "data (a label edited after the product was made?)")
