"""Reading and writing the files of the SPEC contract, with checks that name file and line.

Every writer goes through :func:`atomic_write` (temporary file in the same directory, then
``os.replace``), so an interrupted or failed run never leaves a half-written file, and a reader that
finds bad content raises :class:`~pipeline.errors.InputError` before anything is written.
"""
import codecs
import csv
import io
import json
import logging
import math
import os
import re
import tempfile
import tomllib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from pipeline.errors import InputError
from pipeline.moon import (GM_KM3_S2, MAX_ABS_TIME_S, MAX_ORBITAL_SPEED_KM_S, SIGMA_READING_RANGE_MM,
                   STATION_RADIUS_RANGE_KM, SURFACE_RADIUS_RANGE_KM)

def _samples():
    """The sample data: ``pipeline.samples`` as installed (wheel), else the checkout's ``samples/``."""
    from importlib.resources import files
    try:
        p = Path(str(files("pipeline.samples")))
        if (p / "sites").is_dir():
            return p
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parent.parent / "samples"


SAMPLES = _samples()

STATE_COLUMNS = ["photo_id", "sequence", "time_s", "x_km", "y_km", "z_km", "vx_km_s", "vy_km_s", "vz_km_s"]
MEASUREMENT_COLUMNS = ["feature_id", "photo_id", "a_mm", "b_mm", "sigma_mm"]
_REQUIRED = object()
FEATURE_COLUMNS = ["feature_id", "n_photos", "lat_deg", "lon_deg", "radius_km", "sigma_mean_m",
                   "x_km", "y_km", "z_km"]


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


def save_figure(fig, path, **kw):
    """Save a matplotlib figure atomically (format from the suffix)."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix[1:], **kw)
    atomic_write(path, buf.getvalue())


def quiet():
    """True when the user asked for quiet output (``lunarshape -q``): no progress bars anywhere.

    Carried in the environment (``LUNARSHAPE_QUIET=1``) so that Dask worker processes see it too.
    """
    return os.environ.get("LUNARSHAPE_QUIET") == "1"


# ---------------------------------------------------------------------------------- output sets
MANIFEST = ".lunarshape.json"
_STAGE, _OLD, _LOCK = ".lunarshape-stage-", ".lunarshape-old-", ".lunarshape-lock-"
_LIVE = set()   # the OutputSets holding a lock: what :func:`abort_unpublished` cleans up


def _rename_exchange(a, b):
    """Swap two directories atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (38, 22, 95):          # ENOSYS, EINVAL, EOPNOTSUPP: this filesystem cannot; fall back
        return False
    raise OSError(err, os.strerror(err), str(b))


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class OutputSet:
    """A command's outputs published as one set: written into a staging directory, then swapped in.

    ``OUT`` is replaced whole, atomically (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere two
    renames, with the previous set restored by the next run if a kill falls between them), so an
    error or an interrupt leaves the previous complete set and a success the new complete one.
    Before any work (the constructor) the path is checked — an existing file, a path below a file,
    a directory lunarshape did not write, a directory holding the command's input, a name the
    filesystem refuses, no permission — and a lock beside ``OUT`` refuses a second run into the
    same directory while the first is alive. Every published set carries ``.lunarshape.json``:
    the command, the time and every file with its size.

    Use as ``with OutputSet(out, "reduce", inputs=[site_dir]) as stage: write everything into stage``.
    """

    def __init__(self, out_dir, command, inputs=()):
        self.out = Path(os.path.abspath(out_dir))
        self.command = command
        self.parent = self.out.parent
        self.stage = None
        self._lock = None
        try:
            if len(os.fsencode(self.out.name)) > os.pathconf("/", "PC_NAME_MAX"):
                raise InputError(out_dir, f"its name has {len(os.fsencode(self.out.name))} bytes; the "
                                 f"filesystem allows {os.pathconf('/', 'PC_NAME_MAX')}")
            if self.out.exists() and not self.out.is_dir():
                raise InputError(out_dir, "exists and is not a directory; expected a directory (new, or one "
                                 "lunarshape wrote)")
            where = self.out
            while not where.exists() and where != where.parent:
                where = where.parent
            if not where.is_dir():
                raise InputError(out_dir, f"lies below {where}, which is a file; expected a directory path")
            entries = [p.name for p in self.out.iterdir()] if self.out.exists() else []
        except OSError as e:
            raise InputError(out_dir, f"is not a usable output path: {e.strerror or e}") from None
        if entries and MANIFEST not in entries:
            raise InputError(out_dir, f"holds files lunarshape did not write ({', '.join(sorted(entries)[:3])}"
                             f"{', …' if len(entries) > 3 else ''}); expected a new directory or one lunarshape "
                             "wrote, which is replaced whole")
        for i in inputs:
            ip = Path(os.path.abspath(i))
            if ip == self.out or self.out in ip.parents:
                raise InputError(out_dir, f"contains the input {i}; the output directory is replaced whole, "
                                 "so choose one outside the input")
        try:
            self.parent.mkdir(parents=True, exist_ok=True)
            name_max = os.pathconf(self.parent, "PC_NAME_MAX")
        except OSError as e:
            raise InputError(out_dir, f"cannot create its directory: {e.strerror or e}") from None
        if len(os.fsencode(self.out.name)) > name_max:
            raise InputError(out_dir, f"its name has {len(os.fsencode(self.out.name))} bytes; the filesystem "
                             f"allows {name_max}")
        self._take_lock()
        try:
            with _signals_held():       # an interrupt between making it and knowing it would leave it behind
                self.stage = Path(tempfile.mkdtemp(prefix=f"{_STAGE}{os.getpid()}-", dir=self.parent))
        except OSError as e:
            self._release()
            raise InputError(out_dir, f"cannot write beside it in {self.parent}: {e.strerror or e}") from None
        except BaseException:           # interrupted before the caller's ``with`` could clean up
            self.abort()
            raise

    # -- the lock beside OUT: one run at a time into one directory
    def _lock_path(self):
        import hashlib
        return self.parent / f"{_LOCK}{hashlib.sha1(os.fsencode(self.out.name)).hexdigest()[:16]}"

    def _take_lock(self):
        import socket
        lock = self._lock_path()
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
              "out": str(self.out), "since": _now()}
        for _ in range(3):
            try:
                with _signals_held():   # made and owned at once: an interrupt must not leave it unowned
                    fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, FILE_MODE)
                    self._lock = lock
                    _LIVE.add(self)
            except FileExistsError:
                try:
                    other = json.loads(lock.read_text())
                except (OSError, ValueError):
                    other = {}
                pid = other.get("pid")
                if isinstance(pid, int) and (other.get("host") != me["host"] or _alive(pid)):
                    raise InputError(self.out, f"is in use by another lunarshape run ({other.get('command')}, "
                                     f"pid {pid} on {other.get('host')}, since {other.get('since')}); wait for "
                                     "it to finish or choose another --out") from None
                self._recover(pid)
                try:
                    lock.unlink()
                except FileNotFoundError:
                    pass
                continue
            except OSError as e:
                raise InputError(self.out, f"cannot write beside it in {self.parent}: {e.strerror or e}") from None
            try:
                with os.fdopen(fd, "w") as fh:
                    json.dump(me, fh)
            except BaseException:
                self._release()
                raise
            return
        raise InputError(self.out, "could not take the output lock (another run keeps taking it)")

    def _recover(self, pid):
        """After a run that died (SIGKILL): restore a set it had moved aside, remove its staging."""
        import shutil
        if isinstance(pid, int):
            old = self.parent / f"{_OLD}{pid}-{self.out.name[:40]}"
            if old.exists() and not self.out.exists():
                os.rename(old, self.out)
            for p in self.parent.glob(f"{_STAGE}{pid}-*"):
                shutil.rmtree(p, ignore_errors=True)
            if old.exists():
                shutil.rmtree(old, ignore_errors=True)

    def _release(self):
        if self._lock is not None:
            try:
                self._lock.unlink()
            except FileNotFoundError:
                pass
            self._lock = None
        _LIVE.discard(self)

    # -- publishing
    def publish(self):
        """Write the manifest and swap the staging directory in as OUT."""
        import shutil
        files = {str(p.relative_to(self.stage)): p.stat().st_size
                 for p in sorted(self.stage.rglob("*")) if p.is_file()}
        write_json(self.stage / MANIFEST, {"command": self.command, "written": _now(), "files": files})
        os.chmod(self.stage, 0o777 & ~_umask())          # mkdtemp makes it 0700
        try:
            # the swap and the removal of the set it put aside, as one step: an interrupt acted on
            # inside the removal left the old set's remains behind (seen once, a SIGTERM interrupt test)
            with _signals_held():
                if not self.out.exists():
                    os.rename(self.stage, self.out)
                elif not _rename_exchange(self.stage, self.out):
                    old = self.parent / f"{_OLD}{os.getpid()}-{self.out.name[:40]}"
                    os.rename(self.out, old)
                    os.rename(self.stage, self.out)
                    os.rename(old, self.stage)
                if self.stage.exists():
                    shutil.rmtree(self.stage, ignore_errors=True)
        finally:
            self.stage = None
            self._release()
        logging.getLogger("lunarshape.io").info("published %s (%d files)", self.out, len(files) + 1)
        return self.out

    def abort(self):
        """Remove the staging directory; OUT stays as it was."""
        import shutil
        if self.stage is not None:
            shutil.rmtree(self.stage, ignore_errors=True)
            self.stage = None
        self._release()

    def __enter__(self):
        return self.stage

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.publish()
        else:
            self.abort()
        return False


def abort_unpublished():
    """Abort every output set of this process that holds its lock and was not published.

    A ``with OutputSet(...)`` cleans up after itself, except when an interrupt lands where the
    ``with`` cannot see it: a signal deferred over the staging's creation (:func:`_signals_held`)
    is acted on at the interpreter's next check, which can fall in the constructor's return or in
    ``__enter__``, before the ``with`` has taken charge. The command line calls this on every way
    out (:func:`pipeline.cli.main`). Returns how many sets it aborted."""
    live = list(_LIVE)
    for o in live:
        o.abort()
    return len(live)


@contextmanager
def _signals_held():
    """Defer SIGINT and SIGTERM over a few system calls whose result must be recorded before an
    interrupt can act on it.

    Two layers, because the mask is a thread's: ``pthread_sigmask`` blocks them in this thread, but
    the kernel may hand a process's signal to another thread (BLAS, a progress bar's monitor), and
    Python then runs the handler in the main thread at once — inside the region (seen: a SIGINT
    acted on inside ``publish``'s removal of the old set left a staging directory, 1 in ~100
    interrupt tests). So in the main thread the handlers are also replaced by a recorder for the
    region, and a signal it caught is raised again after it."""
    import signal
    import threading
    wanted = (signal.SIGINT, signal.SIGTERM)
    held = hasattr(signal, "pthread_sigmask")
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(wanted)) if held else None
    caught, saved = [], {}
    if threading.current_thread() is threading.main_thread():
        for s in wanted:
            if signal.getsignal(s) is not None:          # None: a handler not set from Python, kept
                saved[s] = signal.signal(s, lambda n, frame: caught.append(n))
    try:
        yield
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
        if held:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)     # a blocked one is acted on here
        if caught:
            signal.raise_signal(caught[0])


def _now():
    import datetime
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------------------- reading
def read_text(path):
    """The text of an input file, UTF-8 with or without a byte-order mark.

    Every failure is an :class:`InputError` naming the file (and the line of a bad byte): missing,
    a directory, unreadable, UTF-16, not UTF-8, or holding a NUL character.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory; expected a file") from None
    except PermissionError:
        raise InputError(path, "cannot be read: permission denied") from None
    except OSError as e:
        raise InputError(path, f"cannot be read: {e.strerror or e}") from None
    if data[:2] in (codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE):
        raise InputError(path, "is UTF-16 text; expected UTF-8 (save the file as UTF-8)", 1)
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise InputError(path, f"byte 0x{data[e.start]:02x} is not UTF-8 text; expected a UTF-8 file "
                         "(with or without BOM)", line) from None
    if "\x00" in text:
        raise InputError(path, "holds a NUL character; expected a text file", text[:text.index("\x00")].count("\n") + 1)
    return text


def read_toml(path):
    """A TOML file as a dict; bad encoding or syntax is an :class:`InputError` with its line."""
    path = Path(path)
    try:
        return tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as e:
        line = getattr(e, "lineno", None)
        raise InputError(path, f"not valid TOML: {e.msg if hasattr(e, 'msg') else e}", line) from None


def toml_line(path, key):
    """The line of ``key = …`` in a TOML file (the last component of a dotted key), else None."""
    leaf = re.escape(str(key).split(".")[-1].split("[")[0])
    try:
        for i, ln in enumerate(Path(path).read_text(errors="replace").splitlines(), start=1):
            if re.match(rf"\s*\"?{leaf}\"?\s*=", ln) or re.match(rf"\s*\[\[?\s*{leaf}\s*\]", ln):
                return i
    except OSError:
        pass
    return None


def _bad(path, key, message):
    return InputError(path, f"key '{key}' {message}", toml_line(path, key))


def toml_get(d, key, path, kind, where="", default=_REQUIRED, lo=None, hi=None, unit=""):
    """The value of ``key`` in the TOML table ``d``, checked.

    ``kind`` is one of ``"str"``, ``"number"`` (finite, int or float, not bool; optional range
    ``lo``–``hi`` in ``unit``), ``"bool"``, ``"table"``, ``"tables"`` (an array of tables), ``"strs"`` (a
    list of strings), or an int n: a list of n finite numbers. A missing key with a default gives
    the default; otherwise every mismatch is an :class:`InputError` naming file, key and line.
    """
    full = f"{where}{key}"
    if not isinstance(d, dict) or key not in d:
        if default is not _REQUIRED:
            return default
        raise InputError(path, f"missing key '{full}'", toml_line(path, where.rstrip(".")) if where else None)
    v = d[key]
    if kind == "str":
        if not isinstance(v, str) or not v.strip():
            raise _bad(path, full, f"= {_short(v)}: expected a non-empty string")
        return v.strip()
    if kind == "number":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _bad(path, full, f"= {_short(v)}: expected a finite number{_range_text(lo, hi, unit)}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise _bad(path, full, f"= {v!r}: expected a number{_range_text(lo, hi, unit)}")
        return float(v)
    if kind == "bool":
        if not isinstance(v, bool):
            raise _bad(path, full, f"= {_short(v)}: expected true or false")
        return v
    if kind == "table":
        if not isinstance(v, dict):
            raise _bad(path, full, f"= {_short(v)}: expected a table [{full}]")
        return v
    if kind == "tables":
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise _bad(path, full, f"= {_short(v)}: expected [[{full}]] blocks")
        return v
    if kind == "strs":
        if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
            raise _bad(path, full, f"= {_short(v)}: expected a list of non-empty strings")
        return [x.strip() for x in v]
    n = int(kind)
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        raise _bad(path, full, f"= {_short(v)}: expected {n} finite numbers [{', '.join('…' * n)}]")
    return [float(x) for x in v]


def _short(v, n=60):
    r = repr(v)
    return r if len(r) <= n else r[:n] + "…"


def _range_text(lo, hi, unit):
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return f" in [{lo:g}, {hi:g}]{u}"
    if lo is not None:
        return f" ≥ {lo:g}{u}"
    if hi is not None:
        return f" ≤ {hi:g}{u}"
    return ""


def _rows(path, columns):
    """Rows of a CSV as (line_number, dict); checks the header and the number of fields of each row.

    Blank lines are skipped. A row with fewer or more fields than the header, a field longer than
    the csv module's limit (131,072 characters) or any other malformed CSV is an
    :class:`InputError` with its line.
    """
    path = Path(path)
    reader = csv.reader(io.StringIO(read_text(path)))
    try:
        header = next(reader, None)
        if header is None:
            raise InputError(path, f"empty file; expected the header {','.join(columns)}", 1)
        header = [h.strip() for h in header]
        missing = [c for c in columns if c not in header]
        if missing:
            raise InputError(path, f"missing columns {missing}; expected header {','.join(columns)}", 1)
        twice = sorted({h for h in header if header.count(h) > 1 and h})
        if twice:
            raise InputError(path, f"columns {twice} appear more than once in the header", 1)
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            if len(row) != len(header):
                raise InputError(path, f"{len(row)} field(s); expected {len(header)} as in the header "
                                 f"({','.join(header)})", reader.line_num)
            yield reader.line_num, dict(zip(header, row))
    except csv.Error as e:
        raise InputError(path, f"not valid CSV: {e}", reader.line_num) from None


def _number(path, line, row, col, lo=None, hi=None, unit=""):
    """A finite number from a CSV field, optionally within [lo, hi] (its unit named in the error)."""
    text = row[col].strip()
    try:
        v = float(text)
    except ValueError:
        raise InputError(path, f"{col} = {_short(text)} is not a number", line) from None
    if not math.isfinite(v):
        raise InputError(path, f"{col} = {_short(text)}: expected a finite number", line)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(path, f"{col} = {v!r}: expected a number{_range_text(lo, hi, unit)}", line)
    return v


def unique_id(path, line, row, col, first_line, what="photograph"):
    """The id in column ``col`` of a CSV row: non-empty and not seen before in the file.

    ``first_line`` (id → line) is updated; a repeat names the line it first appeared on.
    """
    v = row[col].strip()
    if not v:
        raise InputError(path, f"empty {col}", line)
    if v in first_line:
        raise InputError(path, f"{what} {v!r} appears again (first on line {first_line[v]})", line)
    first_line[v] = line
    return v


@dataclass
class Site:
    """A site directory: ``site.toml``, ``states.csv``, ``measurements.csv`` and its camera."""

    directory: Path
    name: str
    mission: str
    camera: object
    datum_photo: str
    datum_time_s: float
    datum_position_km: np.ndarray
    datum_velocity_km_s: np.ndarray
    sequences: dict                       # name -> list of photo ids
    time_truncation_s: float = 0.0        # 0.1 when exposure times were truncated (Jones)
    comparison: list = field(default_factory=list)
    raw: dict = field(default_factory=dict, repr=False)
    constant_cycle: bool = False          # each sequence exposed on one constant interval ([timing])


def find_camera(site_dir, name):
    """The camera file of a site: SITE_DIR/camera.toml, else SITE_DIR/<name>.toml, else samples/."""
    if "/" in name or "\\" in name or name.startswith("."):
        raise InputError(Path(site_dir) / "site.toml", f"camera = {name!r}: expected the name of a camera "
                         "file (no path)", toml_line(Path(site_dir) / "site.toml", "camera"))
    own = Path(site_dir) / "camera.toml"
    if own.is_file():
        # the site's own camera file must be the camera site.toml names, not silently another
        try:
            own_name = read_toml(own).get("name")
        except InputError:
            return own                    # its own errors are reported where it is read
        if isinstance(own_name, str) and own_name != name:
            raise InputError(Path(site_dir) / "site.toml", f"camera = {name!r}, but the site's camera.toml is "
                             f"{own_name!r}; expected the two to name the same camera",
                             toml_line(Path(site_dir) / "site.toml", "camera"))
        return own
    for p in (Path(site_dir) / f"{name}.toml", SAMPLES / "cameras" / f"{name}.toml"):
        if p.is_file():
            return p
    raise InputError(Path(site_dir) / "site.toml", f"camera '{name}' not found in the site directory "
                     f"or in samples/cameras/", toml_line(Path(site_dir) / "site.toml", "camera"))


def resolve_sample(arg, kind):
    """A file named on the command line: its path, or a name in the samples' ``kind`` folder.

    ``kind`` is ``"cameras"`` or ``"calibrate"``; a name works after ``pip install`` as in the
    checkout, since the samples are package data."""
    p = Path(arg)
    if p.suffix == ".toml" or p.exists():
        if p.is_file():
            return p
    else:
        q = SAMPLES / kind / f"{arg}.toml"
        if q.is_file():
            return q
    names = sorted(q.stem for q in (SAMPLES / kind).glob("*.toml"))
    raise InputError(arg, f"no file of that path, and no sample of that name; expected a .toml file or one "
                     f"of {names}")


def resolve_camera(arg):
    """A camera named on the command line: a camera file's path, or a name in ``samples/cameras``."""
    return resolve_sample(arg, "cameras")


def check_state(path, where, position_km, velocity_km_s, line=None):
    """A spacecraft state must be in lunar orbit: radius, speed and a bound (elliptic) orbit."""
    with np.errstate(over="ignore"):          # 1e300 km is refused below, not warned about
        r = float(np.linalg.norm(position_km))
        v = float(np.linalg.norm(velocity_km_s))
    lo, hi = STATION_RADIUS_RANGE_KM
    if not lo <= r <= hi:
        raise InputError(path, f"{where}: the spacecraft is {r:.3f} km from the Moon's centre; expected a "
                         f"lunar orbit, {lo:g}–{hi:g} km", line)
    if not 0.05 <= v <= MAX_ORBITAL_SPEED_KM_S:
        raise InputError(path, f"{where}: speed {v:.4f} km/s; expected a lunar orbit, 0.05–"
                         f"{MAX_ORBITAL_SPEED_KM_S:g} km/s", line)
    if v * v / 2 - GM_KM3_S2 / r >= 0:
        raise InputError(path, f"{where}: speed {v:.4f} km/s at {r:.1f} km is above the escape speed "
                         f"{math.sqrt(2 * GM_KM3_S2 / r):.4f} km/s; expected a bound lunar orbit", line)


def read_site(site_dir):
    """Read and check ``site.toml`` and its camera; any missing or malformed key is an :class:`InputError`."""
    from pipeline.geometry.camera import load_camera
    site_dir = Path(site_dir)
    if not site_dir.is_dir():
        raise InputError(site_dir, "not a site directory; expected a directory holding site.toml, "
                         "states.csv and measurements.csv")
    path = site_dir / "site.toml"
    d = read_toml(path)
    name = toml_get(d, "site", path, "str")
    mission = toml_get(d, "mission", path, "str", default="")
    cam_name = toml_get(d, "camera", path, "str")
    datum = toml_get(d, "datum", path, "table")
    photo = toml_get(datum, "photo", path, "str", "datum.")
    time_s = toml_get(datum, "time_s", path, "number", "datum.", lo=-MAX_ABS_TIME_S, hi=MAX_ABS_TIME_S, unit="s")
    pos = np.array(toml_get(datum, "position_km", path, 3, "datum."))
    vel = np.array(toml_get(datum, "velocity_km_s", path, 3, "datum."))
    check_state(path, "[datum]", pos, vel, toml_line(path, "position_km"))
    seqs = toml_get(d, "sequence", path, "tables")
    if not seqs:
        raise InputError(path, "expected at least one [[sequence]] block")
    sequences = {}
    for i, s in enumerate(seqs):
        nm = toml_get(s, "name", path, "str", f"sequence[{i}].")
        photos = toml_get(s, "photos", path, "strs", f"sequence[{i}].")
        if len(photos) < 2:
            raise InputError(path, f"sequence '{nm}' has {len(photos)} photograph(s): a sequence needs at "
                             "least two (stereo pairs)", toml_line(path, "photos"))
        if nm in sequences:
            raise InputError(path, f"sequence '{nm}' is defined twice")
        if len(set(photos)) != len(photos):
            raise InputError(path, f"sequence '{nm}' lists a photograph twice")
        sequences[nm] = photos
    all_photos = [p for ps in sequences.values() for p in ps]
    if len(set(all_photos)) != len(all_photos):
        raise InputError(path, "a photograph is listed in more than one place among the sequences")
    if photo not in all_photos:
        raise InputError(path, f"datum.photo = {photo!r} is not a photograph of any sequence",
                         toml_line(path, "photo"))
    camera = load_camera(find_camera(site_dir, cam_name))
    timing = toml_get(d, "timing", path, "table", default={})
    trunc = toml_get(timing, "truncation_s", path, "number", "timing.", default=0.0, lo=0.0, hi=10.0, unit="s")
    cycle = toml_get(timing, "constant_cycle", path, "bool", "timing.", default=False)
    comparison = []
    for i, c in enumerate(toml_get(d, "comparison", path, "tables", default=[])):
        w = f"comparison[{i}]."
        pt = c.get("point")
        if isinstance(pt, bool) or not isinstance(pt, (int, str)):
            raise _bad(path, f"{w}point", f"= {_short(pt)}: expected the point's number or name")
        comparison.append({**c, "point": pt,
                           "lat_deg": toml_get(c, "lat_deg", path, "number", w, lo=-90, hi=90, unit="°"),
                           "lon_deg": toml_get(c, "lon_deg", path, "number", w, lo=-180, hi=360, unit="°"),
                           "vh_radius_km": toml_get(c, "vh_radius_km", path, "number", w,
                                                    lo=SURFACE_RADIUS_RANGE_KM[0], hi=SURFACE_RADIUS_RANGE_KM[1],
                                                    unit="km")})
    return Site(site_dir, name, mission, camera, photo, time_s, pos, vel, sequences, trunc, comparison, d,
                constant_cycle=cycle)


@dataclass
class States:
    photo_id: list
    sequence: list
    time_s: np.ndarray
    state: np.ndarray   # (n, 6) body-fixed km, km/s
    line: list = field(default_factory=list)     # source line of each row
    path: Path = None

    def index(self):
        return {p: i for i, p in enumerate(self.photo_id)}


def read_states(path, site):
    """Read ``states.csv``; every photograph of every sequence must have exactly one row."""
    path = Path(path)
    ids, seqs, times, st, lines = [], [], [], [], {}
    for line, row in _rows(path, STATE_COLUMNS):
        pid = unique_id(path, line, row, "photo_id", lines)
        ids.append(pid)
        seqs.append(row["sequence"].strip())
        times.append(_number(path, line, row, "time_s", -MAX_ABS_TIME_S, MAX_ABS_TIME_S, "s"))
        s = [_number(path, line, row, c) for c in STATE_COLUMNS[3:]]
        check_state(path, f"photograph {pid}", np.array(s[:3]), np.array(s[3:]), line)
        st.append(s)
    listed = {p: s for s, ps in site.sequences.items() for p in ps}
    for pid, seq in zip(ids, seqs):
        if pid not in listed:
            raise InputError(path, f"photograph {pid!r} is in no sequence of site.toml", lines[pid])
        if listed[pid] != seq:
            raise InputError(path, f"photograph {pid!r} is in sequence {listed[pid]!r} in site.toml, "
                             f"not {seq!r}", lines[pid])
    missing = [p for p in listed if p not in lines]
    if missing:
        raise InputError(path, f"no state for photograph(s) {missing} of site.toml")
    return States(ids, seqs, np.array(times), np.array(st, float).reshape(-1, 6), [lines[p] for p in ids], path)


@dataclass
class Measurements:
    feature_id: np.ndarray   # str
    photo_id: np.ndarray     # str
    a_mm: np.ndarray
    b_mm: np.ndarray
    sigma_mm: np.ndarray
    line: np.ndarray         # source line of each row
    path: Path = None


def read_measurements(path, camera, photo_ids, photos_file="states.csv"):
    """Read ``measurements.csv`` and check every row.

    Errors (file and line named): a coordinate that is not a finite number, outside the format,
    a σ outside [1e-6, 1] mm, an unknown photograph, and two *different* readings of the same feature
    on the same photograph. Two *identical* readings (the same reading entered twice) are kept once;
    their lines are returned for the screening report (Jones 1969, step 3).
    """
    path = Path(path)
    known = set(photo_ids)
    w, h = camera.format_mm
    seen = {}
    out = {k: [] for k in ("f", "p", "a", "b", "s", "l")}
    duplicates = []
    for line, row in _rows(path, MEASUREMENT_COLUMNS):
        fid, pid = row["feature_id"].strip(), row["photo_id"].strip()
        if not fid:
            raise InputError(path, "empty feature_id", line)
        if pid not in known:
            raise InputError(path, f"photo_id {_short(pid)} is not a photograph of the site "
                             f"(expected one of the {photos_file} photo_ids)", line)
        a, b = (_number(path, line, row, c) for c in ("a_mm", "b_mm"))
        s = _number(path, line, row, "sigma_mm", *SIGMA_READING_RANGE_MM, "mm (a reading's standard deviation)")
        if abs(a) > w / 2 or abs(b) > h / 2:
            raise InputError(path, f"(a, b) = ({a}, {b}) mm lies outside the {w} × {h} mm format of "
                             f"camera '{camera.name}'", line)
        a, b = a + 0.0, b + 0.0          # −0 read as +0
        key = (fid, pid)
        if key in seen:
            j = seen[key]
            if (out["a"][j], out["b"][j]) == (a, b):
                duplicates.append({"feature_id": fid, "photo_id": pid, "line": line,
                                   "reason": f"duplicate of line {out['l'][j]}"})
                continue
            raise InputError(path, f"feature {fid!r} on photograph {pid!r} is read twice with different "
                             f"coordinates (first on line {out['l'][j]}); expected one reading", line)
        seen[key] = len(out["f"])
        for k, v in zip("fpabsl", (fid, pid, a, b, s, line)):
            out[k].append(v)
    if not out["f"]:
        raise InputError(path, "no measurements")
    m = Measurements(np.array(out["f"]), np.array(out["p"]), np.array(out["a"]), np.array(out["b"]),
                     np.array(out["s"]), np.array(out["l"]), path)
    return m, duplicates


def read_features(path):
    """Read a ``features.csv`` for the figure fits: coordinates checked to lie on the Moon.

    Returns (keys, xyz_km (n, 3), sigma_mean_m (n,), lines) where a key is (site, feature_id) — the
    ``site`` column when the file has one, else the file itself. Errors name file and line: a
    coordinate that is not finite, a point whose distance from the centre is outside
    :data:`~pipeline.moon.SURFACE_RADIUS_RANGE_KM`, or a ``radius_km`` that disagrees with |x, y, z|
    by more than 50 m (a corrupted row).
    """
    path = Path(path)
    ids, xyz, sig, lines = [], [], [], []
    lo, hi = SURFACE_RADIUS_RANGE_KM
    for line, row in _rows(path, FEATURE_COLUMNS):
        p = [_number(path, line, row, c, -hi, hi, "km") for c in ("x_km", "y_km", "z_km")]
        r = math.sqrt(sum(x * x for x in p))
        if not lo <= r <= hi:
            raise InputError(path, f"(x, y, z) lies {r:.3f} km from the centre; expected a point on the Moon, "
                             f"{lo:g}–{hi:g} km", line)
        rk = _number(path, line, row, "radius_km", lo, hi, "km")
        if abs(rk - r) > 0.05:
            raise InputError(path, f"radius_km = {rk!r} but |(x, y, z)| = {r:.4f} km; expected the same "
                             "radius (within 50 m)", line)
        sig.append(_number(path, line, row, "sigma_mean_m", 0.0, 1e5, "m"))
        fid = row["feature_id"].strip()
        if not fid:
            raise InputError(path, "empty feature_id", line)
        ids.append((row.get("site", "").strip() or str(path), fid))
        xyz.append(p)
        lines.append(line)
    return ids, np.array(xyz, float).reshape(-1, 3), np.array(sig, float), lines


def sample_recipe(site):
    """The recipe ``samples/sites/<site>.toml`` of a Table I site."""
    path = SAMPLES / "sites" / f"{site}.toml"
    if not path.exists():
        names = sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
        raise InputError(site, f"no sample site of that name; expected one of {names}")
    return read_toml(path)


def sample_sites():
    return sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
