import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.jones.procedure import ReduceOptions, reduce_site
from pipeline.synthetic.simulate import SimOptions, simulate

pytest.register_assert_rewrite("helpers")     # its asserts report their values, as in a test file

SHARED = Path(__file__).resolve().parents[2] / "shared"


class SiteCache:
    """Simulated sites (and their reductions) shared across the tests of a session."""

    def __init__(self, root):
        self.root = Path(root)
        self._red = {}

    def site_dir(self, site, seed=1, exact=True, pointing_m=4.0):
        d = self.root / f"{site}-s{seed}-{'exact' if exact else 'trunc'}-p{pointing_m:g}"
        if not (d / "truth.json").exists():
            simulate(site, d, SimOptions(seed=seed, truncate_times=not exact, pointing_m=pointing_m))
        return d

    def reduction(self, site, seed=1, exact=True, time_correction=None, pointing_m=4.0):
        key = (site, seed, exact, time_correction, pointing_m)
        if key not in self._red:
            d = self.site_dir(site, seed, exact, pointing_m)
            self._red[key] = reduce_site(d, ReduceOptions(time_correction=time_correction, charts=False))
        return self._red[key]

    def truth(self, site, seed=1, exact=True, pointing_m=4.0):
        return json.loads((self.site_dir(site, seed, exact, pointing_m) / "truth.json").read_text())

    def scans(self, site, photos, dest, scale=0.25, exact=True):
        """A new site directory ``dest`` with scans of ``photos`` only, at ``scale``.

        Each photograph is rendered once per session (the renderer is deterministic per
        photograph: its seed does not depend on which others are rendered) and copied from
        there, so the tests that damage scans work on their own copies."""
        from pipeline.synthetic.render import RenderOptions, render_site
        src = self.root / f"{site}-scans-{scale:g}-{'exact' if exact else 'trunc'}"
        if not src.exists():
            shutil.copytree(self.site_dir(site, exact=exact), src)
        todo = [p for p in photos if not (src / "scans" / p / "scan_truth.json").exists()]
        if todo:
            render_site(src, RenderOptions(scale=scale, progress=False), photos=todo)
        dest = Path(dest)
        shutil.copytree(src, dest, ignore=lambda d, names: [n for n in names if n == "scans"] if Path(d) == src else [])
        for p in photos:
            shutil.copytree(src / "scans" / p, dest / "scans" / p)
        return dest


@pytest.fixture(scope="session")
def sites(tmp_path_factory):
    return SiteCache(tmp_path_factory.mktemp("sites"))


def truth_radii(red, truth):
    return np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])


@pytest.fixture
def site(sites, tmp_path):
    """A copy of simulated site IP-1 (exact times) to damage."""
    d = tmp_path / "site"
    shutil.copytree(sites.site_dir("IP-1", exact=True), d)
    return d


PREVIOUS = "previous result\n"


def previous_output_set(root):
    """A previous complete output set (manifest and one file) that a failed run must not touch."""
    o = Path(root) / "out"
    o.mkdir()
    (o / "attitude.json").write_text(PREVIOUS)
    (o / ".lunarshape.json").write_text('{"command": "reduce", "files": {"attitude.json": 16}}\n')
    return o


def assert_untouched(o):
    """The previous set is exactly as it was, and no staging directory or lock is left beside it."""
    assert sorted(p.name for p in o.iterdir()) == [".lunarshape.json", "attitude.json"]
    assert (o / "attitude.json").read_text() == PREVIOUS
    assert not [p for p in o.parent.iterdir() if p.name.startswith(".lunarshape-")]


@pytest.fixture
def out(tmp_path):
    return previous_output_set(tmp_path)
