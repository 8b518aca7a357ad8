"""Matplotlib for files: the one place that chooses the backend (Agg: files only, never a window),
and the atomic writing of a figure."""
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

from pipeline.io.files import atomic_write  # noqa: E402

__all__ = ["plt", "save_figure"]


def save_figure(fig, path, **kw):
    """Save a matplotlib figure atomically (format from the suffix)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix[1:], **kw)
    atomic_write(path, buf.getvalue())
