"""``lunarshape simulate``: a sample site of Jones' Table I simulated at the measurement level
(:func:`pipeline.synthetic.simulate.simulate`)."""

from pipeline.commands.argtypes import bounded
from pipeline.io.samples import sample_sites


def register(sub):
    """Add ``lunarshape simulate`` to the command line."""
    sites = ", ".join(sample_sites())
    s = sub.add_parser("simulate", help="write a synthetic site directory for a sample site",
                       description=f"Simulate a Lunar Orbiter I site of samples/ ({sites}) at the "
                                   "measurement level: states, readings, truth.json.")
    s.add_argument("site", help=f"a sample site: {sites}")
    s.add_argument("--out", required=True, help="site directory to write (replaced whole)")
    s.add_argument("--seed", type=int, default=1, help="seed of the pointing noise and of the features picked (default 1)")
    s.add_argument("--exact-times", action="store_true", help="do not truncate exposure times to 0.1 s")
    s.add_argument("--feature-scale", type=bounded(float, 0.0, 20.0, low_open=True), default=1.0,
                   help="multiply the number of features (default 1)")
    s.set_defaults(func=_cmd_simulate)


def _cmd_simulate(a):
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import sample_recipe
    from pipeline.synthetic.simulate import SimOptions, simulate
    sample_recipe(a.site)                  # an unknown site is an error before the output is touched
    with OutputSet(a.out, "simulate") as stage:
        simulate(a.site, stage, SimOptions(seed=a.seed, truncate_times=not a.exact_times,
                                           feature_scale=a.feature_scale))
    print(f"wrote synthetic site {a.site} to {a.out}")
