"""Output sets: ``--out`` that is a file, too long, not writable, holding files lunarshape did not
write or containing the input is refused; a directory another live run holds is refused, a dead
run's lock and staging are taken over; a published set is complete (its manifest names every file
at its size) and readable under the user's umask."""
import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import assert_untouched as untouched
from helpers import run


def test_out_is_a_file(site, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    code, err = run(["reduce", str(site), "--out", str(f)], capsys)
    assert code == 2 and "exists and is not a directory" in err
    code, err = run(["reduce", str(site), "--out", str(f / "below")], capsys)
    assert code == 2 and "which is a file" in err
    assert f.read_text() == "x"


def test_out_name_too_long(site, tmp_path, capsys):
    code, err = run(["reduce", str(site), "--out", str(tmp_path / ("n" * 300))], capsys)
    assert code == 2 and "the filesystem allows 255" in err


def test_out_holds_foreign_files(site, tmp_path, capsys):
    o = tmp_path / "mine"
    o.mkdir()
    (o / "thesis.tex").write_text("precious")
    code, err = run(["reduce", str(site), "--out", str(o), "--no-charts"], capsys)
    assert code == 2 and "holds files lunarshape did not write (thesis.tex)" in err
    assert (o / "thesis.tex").read_text() == "precious"


def test_out_containing_the_input_is_refused(site, capsys):
    (site / ".lunarshape.json").write_text("{}")
    code, err = run(["reduce", str(site), "--out", str(site), "--no-charts"], capsys)
    assert code == 2 and "contains the input" in err
    assert (site / "measurements.csv").exists()


def test_out_not_writable(site, capsys):
    # as root permissions do not bite; a read-only filesystem does
    ro = Path("/proc/lunarshape-test-out")
    code, err = run(["reduce", str(site), "--out", str(ro / "o")], capsys)
    assert code == 2 and "lunarshape-test-out" in err and "Traceback" not in err


def test_out_in_use_by_another_run(site, out, capsys):
    from pipeline.io.publish import OutputSet
    holder = OutputSet(out, "reduce")            # this process holds the lock, as a live run would
    try:
        code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
        assert code == 2 and "is in use by another lunarshape run (reduce, pid" in err
    finally:
        holder.abort()
    untouched(out)


def test_stale_lock_of_a_dead_run_is_taken_over(site, out, capsys):
    from pipeline.io.publish import OutputSet
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    probe = OutputSet(out, "probe")
    lock = probe._lock_path()
    probe.abort()
    lock.write_text(json.dumps({"pid": int(dead), "host": os.uname().nodename, "command": "reduce"}))
    stage = out.parent / f".lunarshape-stage-{dead}-x"
    stage.mkdir()
    code, err = run(["reduce", str(site), "--out", str(out), "--no-charts"], capsys)
    assert code == 0, err
    assert not stage.exists() and not lock.exists()
    assert (out / "features.csv").exists() and not (out / "attitude.json").read_text().startswith("previous")


def test_published_set_is_complete_and_readable(site, tmp_path, capsys):
    o = tmp_path / "o"
    code, err = run(["reduce", str(site), "--out", str(o)], capsys)
    assert code == 0, err
    man = json.loads((o / ".lunarshape.json").read_text())
    assert {"attitude.json", "features.csv", "report.html", "depth.tif", "contour.png"} <= set(man["files"])
    for f, size in man["files"].items():
        assert (o / f).stat().st_size == size
        assert (o / f).stat().st_mode & 0o044 == 0o044 & ~_umask()     # the user's umask, not 0600
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".lunarshape-")]


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m
