"""The ``lunarshape`` command: one subcommand per stage of the pipeline, each in its own module of
:mod:`pipeline.commands` (``register(sub)`` adds its arguments; its work is imported when it runs,
so that ``--help`` answers without NumPy)."""
import argparse
import importlib
import logging
import sys

from pipeline.errors import InputError

log = logging.getLogger("lunarshape")

DESCRIPTION = """\
lunarshape — Lunar Orbiter film to the shape of the Moon.

Stages: simulate a sample site (or bring your own site directory: site.toml, states.csv,
measurements.csv), reduce it by Jones' (1969) condition equations to the camera attitude and the
selenocentric radius of every feature, fit the figure over any set of features, draw contour charts.
"""

#: the subcommands in the order ``--help`` lists them: each a module of pipeline.commands
COMMANDS = ("simulate", "reduce", "run", "batch", "figure", "render", "framelets", "marks", "measure",
            "calibrate", "adjust", "regression")


def build_parser():
    """The argument parser of ``lunarshape`` and of every subcommand."""
    from pipeline import __version__
    # -q / -v are accepted before or after the command (default SUPPRESS keeps the earlier one)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="log every step (and tracebacks of numerical failures)")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="warnings and errors only: no progress bars, no step log")
    p = argparse.ArgumentParser(prog="lunarshape", description=DESCRIPTION, parents=[common],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"lunarshape {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add = sub.add_parser

    def add_parser(name, **kw):
        return _add(name, parents=[common], **kw)
    sub.add_parser = add_parser
    for name in COMMANDS:
        importlib.import_module(f"pipeline.commands.{name}").register(sub)
    return p


def _terminate(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None):
    import signal
    import os
    args = build_parser().parse_args(argv)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    if quiet:
        os.environ["LUNARSHAPE_QUIET"] = "1"          # progress bars off, here and in Dask workers
    else:
        os.environ.pop("LUNARSHAPE_QUIET", None)
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    from pipeline.commands.progress import close_bars, tqdm_bar
    from pipeline.io import progress
    drawn_before = progress.use(tqdm_bar)              # the estimators' progress, drawn here
    logging.getLogger("distributed").setLevel(logging.WARNING)
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    for noisy in ("rasterio", "PIL", "fiona", "numba", "asyncio"):     # their DEBUG is not our steps
        logging.getLogger(noisy).setLevel(logging.INFO if verbose else logging.WARNING)
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)   # SIGTERM cleans up as Ctrl-C does
    except ValueError:                                          # not the main thread (tests, embedding)
        previous = None
    try:
        args.func(args)
    except InputError as e:
        close_bars()
        print(f"lunarshape: error: {e}", file=sys.stderr)
        sys.exit(2)
    except (KeyboardInterrupt, SystemError) as e:
        # a SystemError caused by Ctrl-C: acted on inside a short compiled call the deferral does not
        # wrap (numba's dispatcher reports "returned a result with an exception set")
        if isinstance(e, SystemError) and not isinstance(e.__cause__ or e.__context__, KeyboardInterrupt):
            raise
        close_bars()
        print("lunarshape: interrupted; the output directory is left as it was", file=sys.stderr)
        sys.exit(130)
    except BrokenPipeError:
        # the reader of our output went away (``lunarshape … | head``): the outputs are published
        # before anything is printed, so stop quietly, as a Unix tool does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        sys.exit(141)
    finally:
        from pipeline.io.publish import abort_unpublished
        abort_unpublished()          # a set an interrupt caught before its ``with`` took charge
        progress.use(drawn_before)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":
    main()
