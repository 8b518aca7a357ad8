"""lunarshape: Lunar Orbiter film to the shape of the Moon.

The rooms: :mod:`pipeline.geometry` (frames, orbit, camera, rays, figure), :mod:`pipeline.io`
(files, publication, progress), :mod:`pipeline.jones` (Jones' 1969 reduction),
:mod:`pipeline.bundle` (the self-calibrating bundle adjustment with Light's constraints),
:mod:`pipeline.measuring` (measuring on the scans), :mod:`pipeline.synthetic` (simulated sites and
film) and :mod:`pipeline.commands` (the ``lunarshape`` subcommands); the film in :mod:`framelets`,
the pictures in :mod:`contour`.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("lunarshape")    # one source: pyproject.toml's [project] version
except PackageNotFoundError:                # a source tree that was never installed
    __version__ = "0+unknown"
