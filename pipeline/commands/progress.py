"""The command line's progress bars (tqdm), installed into :mod:`pipeline.io.progress` by
:func:`pipeline.cli.main`; off with ``-q``."""
from pipeline.io.progress import quiet


def tqdm_bar(iterable=None, *, disable=False, **kw):
    """A tqdm bar, disabled when the user asked for quiet output."""
    from tqdm import tqdm
    return tqdm(iterable, disable=disable or quiet(), **kw)
