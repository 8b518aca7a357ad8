"""The sample data shipped with lunarshape (``samples/``, installed as ``pipeline.samples``):
Jones' Table I sites, the cameras, the calibration and strip designs. Light: no NumPy, so that
``lunarshape --help`` can name the sample sites."""
from pathlib import Path
from pipeline.errors import InputError
from pipeline.io.text import read_toml


def _samples():
    """The sample data: ``pipeline.samples`` as installed (wheel), else the checkout's ``samples/``."""
    from importlib.resources import files
    try:
        p = Path(str(files("pipeline.samples")))
        if (p / "sites").is_dir():
            return p
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parent.parent / "samples"


SAMPLES = _samples()


def resolve_sample(arg, kind):
    """A file named on the command line: its path, or a name in the samples' ``kind`` folder.

    ``kind`` is ``"cameras"`` or ``"calibrate"``; a name works after ``pip install`` as in the
    checkout, since the samples are package data."""
    p = Path(arg)
    if p.suffix == ".toml" or p.exists():
        if p.is_file():
            return p
    else:
        q = SAMPLES / kind / f"{arg}.toml"
        if q.is_file():
            return q
    names = sorted(q.stem for q in (SAMPLES / kind).glob("*.toml"))
    raise InputError(arg, f"no file of that path, and no sample of that name; expected a .toml file or one "
                     f"of {names}")


def resolve_camera(arg):
    """A camera named on the command line: a camera file's path, or a name in ``samples/cameras``."""
    return resolve_sample(arg, "cameras")


def sample_recipe(site):
    """The recipe ``samples/sites/<site>.toml`` of a Table I site."""
    path = SAMPLES / "sites" / f"{site}.toml"
    if not path.exists():
        names = sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
        raise InputError(site, f"no sample site of that name; expected one of {names}")
    return read_toml(path)


def sample_sites():
    return sorted(p.stem for p in (SAMPLES / "sites").glob("*.toml"))
