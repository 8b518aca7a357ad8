"""The bundle's compiled path under faults (issue 28): a degenerate point gives inf / NaN, never a
``ZeroDivisionError`` out of numba; SIGINT and SIGTERM during compiled work end as "interrupted",
exit 130, the previous set untouched, never ``SystemError … returned a result with an exception
set``."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from numba import njit

from pipeline.interrupts import compiled, signals_deferred


@njit(cache=False)
def _spin(n):
    s = 0.0
    for i in range(n):
        s += np.sin(i * 1e-7)
    return s


def test_a_signal_during_a_kernel_is_raised_after_it():
    """SIGINT sent by another thread while a compiled loop runs: the loop runs to its end, then
    KeyboardInterrupt (not SystemError) is raised between kernel calls."""
    n = 30_000_000
    _spin(10)                                           # compiled before the clock starts
    t0 = time.perf_counter()
    _spin(n)
    spin_s = time.perf_counter() - t0
    done = []

    def kernel():
        out = _spin(n)
        done.append(out)
        return out

    threading.Timer(spin_s / 4, os.kill, (os.getpid(), signal.SIGINT)).start()
    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        compiled(kernel)
    assert len(done) == 1 and np.isfinite(done[0])
    # and the thread is as it was: the interrupt raised at the region's end left neither the signals
    # blocked (they were, once: a second Ctrl-C then went unheard) nor the recorder installed
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == set()
    assert signal.getsignal(signal.SIGINT) is handler


def test_nested_regions_act_at_the_outermost_end():
    """A signal in an inner region is acted on at the end of the outermost (the publication's
    regions hold compiled calls' results too)."""
    order = []
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            with signals_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)
                order.append("inner end")
            order.append("outer end")
    assert order == ["inner end", "outer end"]


def test_a_degenerate_point_gives_nan_not_zero_division():
    """A point whose readings carry no information (J_p = 0: its V is singular, det V = 0 exactly):
    the elimination divides by zero; compiled with numpy's error model it gives inf / NaN in that
    point's V⁻¹ (which the solver diagnoses as singular), and the other points' blocks stay finite."""
    from pipeline.bundle.normal import Structure, reduce_normals
    rng = np.random.default_rng(3)
    m, n, per = 3, 4, 3
    photo = np.tile(np.arange(m), n)
    point = np.repeat(np.arange(n), per)
    N = photo.size
    F = rng.normal(size=(N, 2))
    Ji, Je, Jp = rng.normal(size=(N, 2, 8)), rng.normal(size=(N, 2, 6)), rng.normal(size=(N, 2, 3))
    Jp[point == 2] = 0.0
    pri = {"C0": np.zeros((8, 8)), "g0": np.zeros(8), "U0": np.zeros((m, 6, 6)), "ge": np.zeros((m, 6)),
           "V0": np.zeros((n, 3, 3)), "gp": np.zeros((n, 3))}
    red = reduce_normals(F, Ji, Je, Jp, photo, point, Structure.of(photo, point, m, n), pri, 0.0, True)
    assert not np.isfinite(red.Vinv[2]).all()
    assert np.isfinite(red.Vinv[[0, 1, 3]]).all()


@pytest.fixture(scope="module")
def strip(tmp_path_factory):
    d = tmp_path_factory.mktemp("strip")
    subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "adjust", "--simulate", "apollo15-strip",
                    "--out", str(d / "sim")], check=True, capture_output=True)
    return d / "sim" / "block"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupting_the_bundle_ends_as_interrupted(strip, tmp_path, sig):
    """``adjust BLOCK`` on the Apollo strip, interrupted at fractions of its own run (most of which is
    compiled point elimination): every interrupted run exits 130 with "interrupted" and the previous
    set byte-identical (or the new one whole, when the signal fell after its publication), never
    exit 1 or a traceback; at least one interrupt falls in the bundle
    (before this issue, 4 in 10 Ctrl-C there ended in ``SystemError``, exit 1)."""
    o = tmp_path / "o"
    cmd = [sys.executable, "-m", "pipeline.cli", "-q", "adjust", str(strip), "--out", str(o)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    whole_s = time.perf_counter() - t0
    before = {p.name: p.read_bytes() for p in o.iterdir()}
    codes = []
    for frac in (0.5, 0.65, 0.8, 0.9):
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        time.sleep(frac * whole_s)
        p.send_signal(sig)
        _, err = p.communicate(timeout=300)
        err = err.decode()
        codes.append(p.returncode)
        # −sig: before the interpreter set its handlers (the imports), nothing begun
        assert p.returncode in (0, 130, -sig), err
        assert "Traceback" not in err and "SystemError" not in err, err
        if p.returncode != 0:
            assert p.returncode == -sig or "interrupted" in err
        now = {q.name: q.read_bytes() for q in o.iterdir()}
        if now != before:              # published (an interrupt after the swap still exits 130): whole
            man = json.loads(now[".lunarshape.json"])
            assert set(man["files"]) == set(now) - {".lunarshape.json"}
            assert all(len(now[f]) == n for f, n in man["files"].items())
            before = now
        assert not [x for x in tmp_path.iterdir() if x.name.startswith(".lunarshape-")]
    assert 130 in codes, codes
    json.loads((o / "adjust.json").read_text())


def test_a_systemerror_caused_by_an_interrupt_is_interrupted(monkeypatch, capsys):
    """The safety net for compiled calls the deferral does not wrap: numba's ``SystemError`` whose
    cause is a KeyboardInterrupt ends as "interrupted", exit 130; any other SystemError stays one."""
    import argparse
    from pipeline import cli

    def interrupted_inside(a):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as k:
            raise SystemError("CPUDispatcher(<function f>) returned a result with an exception set") from k

    class Fixed:
        def __init__(self, func):
            self.func = func

        def parse_args(self, argv=None):
            return argparse.Namespace(func=self.func, quiet=True, verbose=False)

    monkeypatch.setattr(cli, "build_parser", lambda: Fixed(interrupted_inside))
    with pytest.raises(SystemExit) as e:
        cli.main([])
    assert e.value.code == 130 and "interrupted" in capsys.readouterr().err

    def other(a):
        raise SystemError("something else")
    monkeypatch.setattr(cli, "build_parser", lambda: Fixed(other))
    with pytest.raises(SystemError, match="something else"):
        cli.main([])
