"""``lunarshape run``: a sample site simulated and reduced in one published set, optionally from
its rendered scans (render, film reduction, measuring: nothing of the truth read after rendering)."""
import logging
from pathlib import Path

from pipeline.commands.argtypes import scan_scale
from pipeline.commands.reduce import add_reduce_args, print_result, reduce_options
from pipeline.io.samples import sample_sites

log = logging.getLogger("lunarshape")


def register(sub):
    """Add ``lunarshape run`` to the command line."""
    sites = ", ".join(sample_sites())
    s = sub.add_parser("run", help="simulate and reduce one sample site (make SITE)",
                       description=f"Simulate a sample site ({sites}) into OUT/input and reduce it into OUT.")
    s.add_argument("site", help=f"a sample site: {sites}")
    s.add_argument("--out", help="output directory (default out/SITE; replaced whole)")
    s.add_argument("--seed", type=int, default=1, help="seed of the simulation and of the rendering (default 1)")
    s.add_argument("--exact-times", action="store_true", help="do not truncate exposure times")
    s.add_argument("--from-scans", action="store_true",
                   help="render the framelet scans, reduce their film and measure the features on them "
                        "(lunarshape measure: nothing of the truth is read after rendering)")
    s.add_argument("--scale", type=scan_scale, default=0.25,
                   help="scan resolution for --from-scans, relative to 25 µm per pixel (default 0.25: 100 µm, "
                        "about 5 min a site; 1: 25 µm, about an hour)")
    add_reduce_args(s)
    s.set_defaults(func=_cmd_run)


def _cmd_run(a):
    from pipeline.io.publish import OutputSet
    from pipeline.io.samples import sample_recipe
    from pipeline.commands.site_outputs import published_input, write_outputs
    from pipeline.jones.procedure import reduce_site
    from pipeline.synthetic.simulate import SimOptions, simulate
    sample_recipe(a.site)
    out = Path(a.out or Path("out") / a.site)
    with OutputSet(out, "run") as stage:
        inp = simulate(a.site, stage / "input", SimOptions(seed=a.seed, truncate_times=not a.exact_times))
        log.info("simulated %s into %s", a.site, out / "input")
        site_dir, measured = inp, None
        if a.from_scans:
            from contour.measure_plots import write_pictures
            from pipeline.measuring.measure import measure_site
            from pipeline.measuring.options import MeasureOptions
            from pipeline.synthetic.render import RenderOptions, render_site
            render_site(inp, RenderOptions(scale=a.scale, seed=a.seed))
            inp, problems, _ = measure_site(inp, stage / "from-scans", a.scale, MeasureOptions(pictures=write_pictures))
            measured = inp
            log.info("film reduction of the scans: %d problem(s) reported in %s", len(problems),
                     out / "from-scans" / "film_reduction.json")
        opts = reduce_options(a)
        red = reduce_site(inp, opts)
        # the reduction is done: now, and only now, the truth of what it measured
        from pipeline.synthetic.truth_check import compare_site
        truth = compare_site(red, site_dir, measured)
        published_input(red, stage, out)      # the input as found in the published set
        write_outputs(red, stage, opts, truth=truth)
    print_result(red, out, truth)
