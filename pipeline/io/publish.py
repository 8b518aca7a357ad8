"""Publication of output sets: every command writes into a staging directory beside its output
and swaps it in whole when everything is computed (:class:`OutputSet`), so that an error, an
interrupt or a kill leaves the previous complete set."""
import json
import logging
import os
import tempfile
from pathlib import Path
from pipeline.errors import InputError
from pipeline.interrupts import signals_deferred
from pipeline.io.files import FILE_MODE, _umask, write_json


# ---------------------------------------------------------------------------------- output sets
MANIFEST = ".lunarshape.json"
_STAGE, _OLD, _LOCK = ".lunarshape-stage-", ".lunarshape-old-", ".lunarshape-lock-"
_LIVE = set()   # the OutputSets holding a lock: what :func:`abort_unpublished` cleans up
#: the commands that write into another's set in place, recording their files (:func:`record_files`)
IN_PLACE_WRITERS = ("render",)


def foreign_files(root):
    """The files under ``root`` (relative paths, sorted) that no lunarshape manifest lists: neither
    ``root``'s own nor that of a directory below it written in place (``render``'s scans inside a
    simulated site, :func:`record_files`). An unreadable manifest lists nothing."""
    root = Path(root)
    known = set()
    for man in root.rglob(MANIFEST):
        try:
            doc = json.loads(man.read_text())
            # below the set's own, only the manifests of what is written in place: a copy of
            # another set put inside OUT is the user's, and would be deleted with the set
            if man.parent != root and doc.get("command") not in IN_PLACE_WRITERS:
                continue
            rel = man.parent.relative_to(root)
            known |= {str(rel / f) for f in doc["files"]} | {str(man.relative_to(root))}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            continue
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if (p.is_file() or p.is_symlink()) and str(p.relative_to(root)) not in known)


def remove_tree(path):
    """Remove a directory tree as far as it can be removed, making a read-only directory of it
    writable first: an old set the user made read-only (``chmod -R a-w OUT``) was swapped out
    whole but could not be emptied, and stayed beside OUT as a staging directory."""
    import shutil
    import stat
    import sys

    def retry(func, p, _exc):
        try:
            os.chmod(os.path.dirname(p), stat.S_IRWXU)
            func(p)
        except OSError:
            pass                      # what cannot be removed even so is left, as before
    if sys.version_info >= (3, 12):
        shutil.rmtree(path, onexc=retry)
    else:
        shutil.rmtree(path, onerror=retry)
    if os.path.lexists(path):
        try:
            os.chmod(path, stat.S_IRWXU)
            shutil.rmtree(path, ignore_errors=True)
        except OSError:
            pass


def sweep_temporary(prefix, tmp_dir=None):
    """Remove ``<tmp>/<prefix><pid>-*`` directories whose process is gone (a run killed by SIGKILL
    cannot clean up after itself); those of live processes are kept. Returns how many it removed."""
    root = Path(tmp_dir or tempfile.gettempdir())
    gone = 0
    for p in root.glob(f"{prefix}*"):
        pid = p.name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and p.is_dir() and not _alive(int(pid)):
            remove_tree(p)
            gone += 1
    return gone


def record_files(directory, command, written):
    """Record files a command wrote in place (not as a published set) in ``directory``'s own
    manifest, with those it lists already that still exist: ``render`` writes SITE/scans/<photo>/
    into a simulated site, and a later ``simulate`` into SITE knows them as lunarshape's
    (:func:`foreign_files`). ``written``: paths of the files, under ``directory``."""
    directory = Path(directory)
    man = directory / MANIFEST
    try:
        files = json.loads(man.read_text())["files"] if man.exists() else {}
    except (OSError, ValueError, KeyError):
        files = {}
    files = {f: (directory / f).stat().st_size for f in files if (directory / f).is_file()}
    files.update({str(Path(p).relative_to(directory)): Path(p).stat().st_size for p in written})
    write_json(man, {"command": command, "written": _now(), "files": dict(sorted(files.items()))})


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
        # a symbolic link is followed: the set is published where it points (swapping the link itself
        # in and out left it behind as a staging directory that rmtree will not remove)
        self.out = Path(os.path.realpath(out_dir))
        if os.path.islink(self.out):          # realpath stops where links go round in a loop
            raise InputError(out_dir, "is a loop of symbolic links; expected a directory path")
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
            ip = Path(os.path.realpath(i))
            if ip == self.out or self.out in ip.parents:
                raise InputError(out_dir, f"contains the input {i}; the output directory is replaced whole, "
                                 "so choose one outside the input")
        if entries:
            foreign = foreign_files(self.out)
            if foreign:
                raise InputError(out_dir, f"holds {len(foreign)} file(s) lunarshape did not write, which replacing "
                                 f"the set would delete ({', '.join(foreign[:3])}{', …' if len(foreign) > 3 else ''}"
                                 "); move them out, or choose another --out")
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
            with signals_deferred():       # an interrupt between making it and knowing it would leave it behind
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
                with signals_deferred():   # made and owned at once: an interrupt must not leave it unowned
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
        if isinstance(pid, int):
            old = self.parent / f"{_OLD}{pid}-{self.out.name[:40]}"
            if old.exists() and not self.out.exists():
                os.rename(old, self.out)
            for p in self.parent.glob(f"{_STAGE}{pid}-*"):
                remove_tree(p)
            if old.exists():
                remove_tree(old)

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
        files = {str(p.relative_to(self.stage)): p.stat().st_size
                 for p in sorted(self.stage.rglob("*")) if p.is_file()}
        write_json(self.stage / MANIFEST, {"command": self.command, "written": _now(), "files": files})
        os.chmod(self.stage, 0o777 & ~_umask())          # mkdtemp makes it 0700
        try:
            # the swap and the removal of the set it put aside, as one step: an interrupt acted on
            # inside the removal left the old set's remains behind (seen once, a SIGTERM interrupt test)
            with signals_deferred():
                if not self.out.exists():
                    os.rename(self.stage, self.out)
                elif not _rename_exchange(self.stage, self.out):
                    old = self.parent / f"{_OLD}{os.getpid()}-{self.out.name[:40]}"
                    os.rename(self.out, old)
                    os.rename(self.stage, self.out)
                    os.rename(old, self.stage)
                if self.stage.exists():
                    remove_tree(self.stage)
        finally:
            self.stage = None
            self._release()
        logging.getLogger("lunarshape.io").info("published %s (%d files)", self.out, len(files) + 1)
        return self.out

    def abort(self):
        """Remove the staging directory; OUT stays as it was."""
        if self.stage is not None:
            remove_tree(self.stage)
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
    ``with`` cannot see it: a signal deferred over the staging's creation (:func:`~pipeline.interrupts.signals_deferred`)
    is acted on at the interpreter's next check, which can fall in the constructor's return or in
    ``__enter__``, before the ``with`` has taken charge. The command line calls this on every way
    out (:func:`pipeline.cli.main`). Returns how many sets it aborted."""
    live = list(_LIVE)
    for o in live:
        o.abort()
    return len(live)


def _now():
    import datetime
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
