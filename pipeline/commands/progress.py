"""The command line's progress bars (tqdm), installed into :mod:`pipeline.io.progress` by
:func:`pipeline.cli.main`; off with ``-q``."""
from pipeline.io.progress import quiet


def tqdm_bar(iterable=None, *, disable=False, **kw):
    """A tqdm bar, disabled when the user asked for quiet output."""
    from tqdm import tqdm
    return tqdm(iterable, disable=disable or quiet(), **kw)


def close_bars():
    """Close every live bar, so that a message printed next (an error, "interrupted") begins on a
    line of its own rather than after a half-drawn bar."""
    import sys
    tqdm = sys.modules.get("tqdm")
    if tqdm is None:                     # no bar was ever made
        return
    for bar in list(getattr(tqdm.tqdm, "_instances", ())):
        try:
            bar.close()
        except Exception:                # a bar of a thread that is gone: nothing to tidy
            pass
