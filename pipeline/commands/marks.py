"""``lunarshape marks``: the marks of a piece of real Lunar Orbiter film
(:func:`framelets.realmarks.find_marks`)."""
from pathlib import Path

from pipeline.commands.argtypes import bounded
from pipeline.errors import InputError

#: a scan's pixel on the ground-record film (µm): USGS states 25 or 50; up to 200 accepted
scan_um = bounded(float, 0.0, 200.0, low_open=True)


def register(sub):
    """Add ``lunarshape marks`` to the command line (called by :func:`pipeline.cli.build_parser`)."""
    s = sub.add_parser("marks", help="find the marks of a piece of real Lunar Orbiter film",
                       description="Find the format edge, the gray wedge (steps, levels, reference points, "
                                   "white block), the printed number (read by typeset digit templates), the "
                                   "sawtooth (apex, square and slanted corners), the row of white rectangles and "
                                   "the dashed framelet-edge lines on a scan of real film in any orientation, and "
                                   "write marks.csv (kind, number, x_px, y_px, sigma_px, detail; the image's own "
                                   "pixels), marks.png (every mark drawn) and marks.json (the run). An image "
                                   "without a format edge is refused as not film.")
    s.add_argument("image", help="the scan: JPEG, PNG, TIFF (grey or colour), or a USGS PDS3 .IMG or ISIS .cub, whose "
                                 "label gives the frame, the camera, the product's pixel and the USGS-measured "
                                 "fiducials (written to label_fiducials.csv)")
    s.add_argument("--out", required=True, help="output directory (new, or written by lunarshape; replaced whole)")
    s.add_argument("--camera", help="the camera the film is from (recorded in marks.json; not used yet)")
    s.add_argument("--scan-um", type=scan_um, default=None, metavar="S",
                   help="the scan's pixel on the ground-record film as USGS states it (25 or 50 µm; 50 µm is "
                        "6.944 µm at spacecraft film scale, ÷ 7.2); default: the label's, else measured from two "
                        "dashed framelet-edge lines 2.54 mm apart, else 50")
    s.set_defaults(func=_cmd_marks)


def _cmd_marks(a):
    """Run :func:`framelets.realmarks.find_marks` on the image and publish its marks."""
    import cv2
    from framelets.realmarks import GROUND_TO_FILM, draw_marks, find_marks, load_image, write_marks_csv
    from pipeline.io.files import write_json
    from pipeline.io.publish import OutputSet
    from framelets.scanfile import read_label
    img = load_image(a.image)
    label = read_label(a.image)
    scan_um = a.scan_um
    if scan_um is None and label is not None and label.product_um:
        scan_um = label.product_um                     # the product's pixel, as its label states it
    res = find_marks(img, None if scan_um is None else scan_um / GROUND_TO_FILM)
    if res.edge is None:
        raise InputError(a.image, "not film: no format edge found (no straight step from a dark edge-data strip "
                         "to the scene, in any orientation); expected a scan of Lunar Orbiter film with its "
                         "edge data")
    out = Path(a.out)
    with OutputSet(a.out, "marks", inputs=[a.image]) as stage:
        write_marks_csv(res.marks, stage / "marks.csv")
        if label is not None and len(label.fiducial_id):
            from pipeline.io.files import write_csv
            write_csv(stage / "label_fiducials.csv", ["fiducial_id", "sample_px", "line_px", "x_mm", "y_mm"],
                      zip(label.fiducial_id, label.fiducial_sample_px, label.fiducial_line_px, label.fiducial_x_mm,
                          label.fiducial_y_mm))
        if not cv2.imwrite(str(stage / "marks.png"), draw_marks(img, res)):
            raise InputError(a.out, "marks.png could not be written")
        write_json(stage / "marks.json", {
            "image": str(a.image), "camera": a.camera, "scan_um": scan_um, "pixel_um": res.pixel_um,
            "label": None if label is None else {
                "kind": label.kind, "frame_number": label.frame_number, "instrument": label.instrument,
                "camera": label.camera, "scan_um": label.scan_um, "product_um": label.product_um,
                "fiducials": len(label.fiducial_id)},
            "pixel_source": res.pixel_source, "quarter_turns": res.quarter_turns, "flipped": res.flipped,
            "number": None if res.number is None else {"text": res.number.text, "accepted": res.number.ok},
            "n_marks": len(res.marks), "summary": res.summary()})
    print(f"{Path(a.image).name}: {len(res.marks)} marks")
    for line in res.summary():
        print(f"  {line}")
    if label is not None:
        print(f"  label ({label.kind}): frame {label.frame_number}, {label.instrument}, {len(label.fiducial_id)} "
              f"USGS fiducials, product pixel {label.product_um} µm")
    for f in ("marks.csv", "marks.png", "marks.json", "label_fiducials.csv"):
        if not (out / f).exists():
            continue
        print(f"  {out / f}")
