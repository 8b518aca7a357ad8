"""Reading and writing the files of the SPEC contract, with checks that name file and line.

Every writer goes through :func:`atomic_write` (temporary file in the same directory, then
``os.replace``), so an interrupted or failed run never leaves a half-written file, and a reader that
finds bad content raises :class:`~pipeline.errors.InputError` before anything is written.
"""
import csv
import io
import json
import os
import tempfile
from pathlib import Path
import numpy as np
import tomli_w


# ----------------------------------------------------------------------------------------- writing
def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


FILE_MODE = 0o666 & ~_umask()      # what open() would give: outputs readable as the user's umask says


def atomic_write(path, data):
    """Write text or bytes to ``path`` through a temporary file and a rename (mode from the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, (bytes, bytearray)) else "w"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name[:40]}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8"})) as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, obj):
    atomic_write(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_toml(path, obj, header=""):
    atomic_write(path, header + tomli_w.dumps(obj))


def write_csv(path, columns, rows):
    """CSV with a header; ``rows`` is an iterable of sequences; floats written with repr precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in r])
    atomic_write(path, buf.getvalue())


def finite(obj):
    """A JSON-safe copy: non-finite numbers become None (σ of an undetermined phase angle, …)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
