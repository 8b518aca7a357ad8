"""Interrupts: SIGINT, SIGTERM or SIGKILL at any moment of a run leave the old output set or the new
one, never part of either, and a later run recovers what a SIGKILL left; a signal that arrives
before the ``with`` takes charge, or in another thread during ``signals_deferred``, is still acted on
only after the region, with the staging and lock removed."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from helpers import run


def _complete(o):
    """The set at ``o`` is whole: its manifest names every file at its size (or it is the old set)."""
    man = json.loads((o / ".lunarshape.json").read_text())
    files = {str(p.relative_to(o)) for p in o.rglob("*") if p.is_file()} - {".lunarshape.json"}
    assert files == set(man["files"]), files ^ set(man["files"])
    for f, size in man["files"].items():
        assert (o / f).stat().st_size == size
    return man


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_interrupt_leaves_old_or_new_set(site, tmp_path, sig):
    o = tmp_path / "o"
    cmd = [sys.executable, "-m", "pipeline.cli", "-q", "reduce", str(site), "--out", str(o), "--no-charts"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    whole_s = time.perf_counter() - t0
    first = _complete(o)
    seen = set()
    # before Python starts, then during the imports, the reduction, the writing, and after: fractions of
    # this machine's own run, since a fixed delay falls after the publication on a fast machine
    for delay in (0.0, 0.3 * whole_s, 0.6 * whole_s, 0.85 * whole_s, 2.0 * whole_s):
        # a shell's background job inherits SIGINT ignored; the child is given Python's usual Ctrl-C
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(delay)
        p.send_signal(sig)
        p.wait(timeout=120)
        man = _complete(o)
        seen.add("old" if man["written"] == first["written"] and p.returncode != 0 else "new")
        if sig != signal.SIGKILL and p.returncode == 130:        # cleaned up after itself
            assert not [x for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
        first = man
    # a later run recovers whatever a SIGKILL left (stale lock, staging) and publishes
    subprocess.run(cmd, check=True, capture_output=True)
    _complete(o)
    assert not [x for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
    assert "old" in seen     # at least one interrupt fell before the publication


def test_interrupt_before_the_with_takes_charge(site, tmp_path, capsys, monkeypatch):
    """A signal held over the staging's creation is acted on at the interpreter's next check,
    which can be ``__enter__`` itself, before the ``with`` can clean up (seen once in about 15
    SIGINT runs of the test above): the command line still removes the staging and the lock."""
    from pipeline.io import publish as io

    def interrupted(self):
        raise KeyboardInterrupt("signal 2")

    monkeypatch.setattr(io.OutputSet, "__enter__", interrupted)
    code, err = run(["reduce", str(site), "--out", str(tmp_path / "o")], capsys)
    assert code == 130 and "interrupted" in err, err
    assert not [x.name for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
    assert not (tmp_path / "o").exists() and not io._LIVE


def test_signals_deferred_defers_a_signal_another_thread_receives():
    """The mask is a thread's: a SIGINT the kernel hands to another thread (one that does not block
    it, started before the region) must still wait for the end of the region, then act."""
    import threading
    from pipeline.interrupts import signals_deferred
    go = threading.Event()

    def kill():
        go.wait(5)
        os.kill(os.getpid(), signal.SIGINT)

    t = threading.Thread(target=kill)
    t.start()
    done = []
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            go.set()
            t.join()
            time.sleep(0.05)                 # the interpreter checks for signals many times here
            done.append("the region ran to its end")
    assert done == ["the region ran to its end"]
