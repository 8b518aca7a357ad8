"""A simulated site with truncated exposure times and its Jones reduction, for the bench scripts
that study the time corrections (``time_corrections.py``, ``side_lap_roll.py``)."""
import argparse
import json
import tempfile
from contextlib import contextmanager
from pathlib import Path

from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate


def arguments(doc, argv=None):
    """``--site`` (default IP-9.2) and ``--seed`` (default 1) of a bench script with docstring ``doc``."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--site", default="IP-9.2")
    ap.add_argument("--seed", type=int, default=1)
    return ap.parse_args(argv)


@contextmanager
def reduced_site(site, seed):
    """(site directory, truth, Jones' reduction) of ``site`` simulated with truncated times; the
    directory lasts as long as the context."""
    with tempfile.TemporaryDirectory() as root:
        d = simulate(site, Path(root) / "site", SimOptions(seed=seed, truncate_times=True))
        truth = json.loads((d / "truth.json").read_text())
        yield d, truth, reduce_site(d, ReduceOptions(charts=False, progress=False))
