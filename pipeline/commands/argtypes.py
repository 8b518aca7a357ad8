"""Types of the command line's numeric options: a bad value is argparse's usage error (exit 2) that
says what was expected, before any work — never a traceback from deep inside a computation."""
import argparse
import math


def _number(text, kind):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a{'n integer' if kind is int else ' number'}, got {text!r}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def bounded(kind, low=None, high=None, low_open=False):
    """An argparse type: ``kind`` (int or float) within [low, high] (or (low, high] with ``low_open``)."""
    def parse(text):
        v = _number(text, kind)
        if low is not None and (v <= low if low_open else v < low) or high is not None and v > high:
            lo = "" if low is None else f"{'>' if low_open else '≥'} {low:g}"
            hi = "" if high is None else f"≤ {high:g}"
            raise argparse.ArgumentTypeError(f"expected a number {' and '.join(x for x in (lo, hi) if x)}, got {text}")
        return v
    parse.__name__ = f"{kind.__name__}_in_range"
    return parse


positive_float = bounded(float, 0.0, low_open=True)
nonneg_float = bounded(float, 0.0)
positive_int = bounded(int, 1)
nonneg_int = bounded(int, 0)
#: a test's significance level: 0.5 would reject half of what is good
significance = bounded(float, 0.0, 0.5, low_open=True)
#: scan resolution relative to 25 µm per pixel: 4 is 6.25 µm, finer than any film grain recorded
scan_scale = bounded(float, 0.0, 4.0, low_open=True)


def add_reference_km(parser, what="contour chart"):
    """``--reference-km``: the reference sphere of the charts, Jones' 1735.000 km by default."""
    from pipeline.moon import JONES_REFERENCE_SPHERE_KM
    parser.add_argument("--reference-km", type=bounded(float, 1700.0, 1780.0), default=JONES_REFERENCE_SPHERE_KM,
                        help=f"reference sphere of the {what} (default Jones' {JONES_REFERENCE_SPHERE_KM:.3f} km)")


def add_scan_scale(parser):
    """``--scale`` of a command that reads scans: confirmed against the scans' size, never assumed."""
    parser.add_argument("--scale", type=scan_scale, default=None,
                        help="scan resolution relative to 25 µm per pixel (default: read from the scans' image "
                             "size; a stated value that contradicts them is refused)")
