"""lunarshape.pipeline — geometry and estimation.

Frames, orbits and cameras; Jones' (1969) attitude reduction from the condition equations; the
selenocentric radius of every feature; figure fits; simulation of the Lunar Orbiter I sites; batch
execution on Dask; the ``lunarshape`` command line.
"""
__version__ = "0.1.0"
