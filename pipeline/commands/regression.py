"""``lunarshape regression``: every sample site's mean radius against ``samples/regression.json``
(:mod:`pipeline.commands.regression_sites`)."""
import sys

from pipeline.errors import InputError


def register(sub):
    """Add ``lunarshape regression`` to the command line."""
    s = sub.add_parser("regression", help="compare each site's mean radius with samples/regression.json",
                       description="Simulate and reduce every sample site and compare each site's mean radius "
                                   "and the all-site figure with the accepted results in samples/regression.json "
                                   "(a change larger than the result's σ fails, exit 1).")
    s.add_argument("--out", default="out/regression", help="where the sites are reduced (replaced whole; default out/regression)")
    s.add_argument("--seed", type=int, default=1, help="seed of the simulations (the accepted results use 1)")
    s.add_argument("--accept", action="store_true", help="record the current results as accepted")
    s.set_defaults(func=_cmd_regression)


def _cmd_regression(a):
    from pipeline.io.samples import SAMPLES
    from pipeline.io.publish import OutputSet
    from pipeline.commands.regression_sites import run_regression
    if a.accept and "site-packages" in SAMPLES.parts:
        raise InputError(SAMPLES / "regression.json", "--accept records the accepted results in a source "
                         "checkout's samples/regression.json; this is an installed copy's package data. "
                         "Expected a checkout (pip install -e .) to accept new results")
    with OutputSet(a.out, "regression") as stage:
        lines, failures = run_regression(stage, accept=a.accept, seed=a.seed)
    for ln in lines:
        print(ln)
    for f in failures:
        print(f"REGRESSION: {f}", file=sys.stderr)
    if failures:
        sys.exit(1)
    print("regression: all sites agree with the accepted results" if not a.accept else "")
