"""Progress by callback: the film, the measuring and the estimators report their progress here and
the command line draws it, as Ceres reports through its ``IterationCallback``.

Code that works through many items asks :func:`bar` for a progress object with tqdm's interface
(``bar(iterable=None, *, total=None, desc=None, unit=None, leave=True, disable=False)``, then
``update``, ``set_postfix``, ``close``, iteration). By default nothing is drawn; ``lunarshape``
installs its bars (:func:`use`, :mod:`pipeline.commands.progress`), and a notebook or another
program may install its own. The user's ``-q`` is carried in the environment (:func:`quiet`), so
that Dask workers see it too.
"""
import os

__all__ = ["bar", "use", "quiet"]


class _Silent:
    """A progress object that draws nothing (the default)."""

    def __init__(self, iterable=None, **_):
        self.iterable = iterable
        self.n = 0

    def __iter__(self):
        return iter(self.iterable)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def update(self, n=1):
        self.n += n

    def set_postfix(self, *_, **__):
        pass

    def set_postfix_str(self, *_, **__):
        pass

    def close(self):
        pass


_factory = _Silent


def use(factory):
    """Install ``factory`` (a callable with tqdm's signature; None: draw nothing) for every later
    :func:`bar`; returns the one it replaces."""
    global _factory
    previous, _factory = _factory, (factory or _Silent)
    return previous


def bar(iterable=None, **kw):
    """A progress object over ``iterable`` (or one counted by ``update``) from the installed factory."""
    return _factory(iterable, **kw)


def quiet():
    """True when the user asked for quiet output (``lunarshape -q``): no progress bars anywhere.

    Carried in the environment (``LUNARSHAPE_QUIET=1``) so that Dask worker processes see it too.
    """
    return os.environ.get("LUNARSHAPE_QUIET") == "1"
