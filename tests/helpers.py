"""Helpers shared by several test files: the command line run in-process on a damaged copy of a
site, the edits that damage it, and the bench scripts loaded as modules."""
import csv
import functools
import importlib.util
import tomllib
from pathlib import Path

import tomli_w

from conftest import assert_untouched
from pipeline.cli import main

REPO = Path(__file__).resolve().parents[1]


def run(args, capsys):
    """Run the command in-process; returns (exit code, stderr). A traceback fails the test."""
    try:
        main(["-q", *args])
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def reduce_fails(site, out, capsys, *needles):
    """``reduce`` of ``site`` into ``out`` exits 2 with every needle in its message, no traceback,
    and leaves the previous output set at ``out`` untouched; returns the message."""
    code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
    assert code == 2, err
    for n in needles:
        assert n in err, (n, err)
    assert "Traceback" not in err
    assert_untouched(out)
    return err


def rows_of(p):
    return list(csv.reader(p.open(encoding="utf-8")))


def write_rows(p, rows):
    with p.open("w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)


def edit_toml(p, fn):
    d = tomllib.loads(p.read_text())
    fn(d)
    p.write_text(tomli_w.dumps(d))


@functools.cache
def bench_module(name):
    """The bench script ``bench/<name>.py`` as a module (bench/ is not a package nor on the path)."""
    spec = importlib.util.spec_from_file_location(name, REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
