"""Interrupts deferred over regions that must not be cut: a few system calls of the publication, and
each call into compiled (numba) code.

A Ctrl-C or SIGTERM that Python acts on while a numba kernel runs is raised inside the dispatcher's
C code, which then returns a result *and* an exception: ``SystemError: CPUDispatcher(<function
eliminate_points …>) returned a result with an exception set`` (4 in 10 Ctrl-C during the bundle,
issue 28). Deferred to the kernel's end, the same signal is an ordinary ``KeyboardInterrupt``
between kernel calls, which the command line turns into "interrupted", exit 130.
"""
from contextlib import contextmanager

__all__ = ["signals_deferred", "compiled"]


@contextmanager
def signals_deferred():
    """Defer SIGINT and SIGTERM over the region; a signal that arrived in it is raised after it.

    Two layers, because the mask is a thread's: ``pthread_sigmask`` blocks them in this thread, but
    the kernel may hand a process's signal to another thread (BLAS, numba's workers, a progress
    bar's monitor), and Python then runs the handler in the main thread at once — inside the region
    (seen: a SIGINT acted on inside ``publish``'s removal of the old set left a staging directory,
    1 in ~100 interrupt tests). So in the main thread the handlers are also replaced by a recorder
    for the region, and a signal it caught is raised again after it. Nested regions are deferred to
    the outermost one's end."""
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
        # the mask first: a signal another thread took during the region is acted on at the first
        # check after the region's end, with whatever handler is then installed; were the user's
        # handlers restored first, its KeyboardInterrupt would be raised here before the mask was,
        # leaving SIGINT blocked for good (seen: the second Ctrl-C of a run ignored)
        try:
            if held:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)     # a blocked one is taken here
            _pending_handled()
        finally:
            for s, h in saved.items():
                signal.signal(s, h)
        if caught:
            signal.raise_signal(caught[0])


def _pending_handled():
    """Give the interpreter its check for pending signals while the recorder is installed: CPython
    runs the Python handlers of signals tripped in the C handler at a backward jump or a call."""
    for _ in range(2):
        pass


def compiled(kernel, *args):
    """``kernel(*args)`` with SIGINT and SIGTERM deferred to its return (:func:`signals_deferred`).

    For the long compiled kernels (the bundle's point elimination, its collinearity rows): an
    interrupt then lands between two kernel calls, never inside one."""
    with signals_deferred():
        return kernel(*args)
