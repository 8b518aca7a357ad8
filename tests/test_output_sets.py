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


# ----------------------------------------------------------------------- issue 28: as promised
def test_a_set_holding_a_file_lunarshape_did_not_write_is_refused(site, tmp_path, capsys):
    """A published set with a file the user added: replacing the set would delete it, so the run is
    refused naming it (the manifest knows the set's files), and nothing is touched."""
    o = tmp_path / "o"
    assert run(["reduce", str(site), "--out", str(o), "--no-charts"], capsys)[0] == 0
    (o / "notes.txt").write_text("mine")
    (o / "sub").mkdir()
    (o / "sub" / "draft.md").write_text("mine too")
    before = sorted(p.name for p in o.rglob("*"))
    code, err = run(["reduce", str(site), "--out", str(o), "--no-charts"], capsys)
    assert code == 2 and "holds 2 file(s) lunarshape did not write" in err and "notes.txt" in err, err
    assert "sub/draft.md" in err and sorted(p.name for p in o.rglob("*")) == before
    (o / "notes.txt").unlink()
    (o / "sub" / "draft.md").unlink()
    assert run(["reduce", str(site), "--out", str(o), "--no-charts"], capsys)[0] == 0


def test_scans_rendered_into_a_simulated_set_are_lunarshapes(tmp_path, capsys):
    """``render`` writes SITE/scans/ into a set ``simulate`` published, and records them in
    scans/.lunarshape.json: a later ``simulate`` into SITE replaces the whole set, scans and all
    (they were of the old simulation), while a file the user put among the scans is refused."""
    from pipeline.io.publish import foreign_files
    s = tmp_path / "IP-5"
    assert run(["simulate", "IP-5", "--out", str(s)], capsys)[0] == 0
    assert run(["render", str(s), "--photos", "A10", "--scale", "0.1"], capsys)[0] == 0
    assert (s / "scans" / ".lunarshape.json").is_file() and foreign_files(s) == []
    (s / "scans" / "A10" / "my-notes.txt").write_text("x")
    code, err = run(["simulate", "IP-5", "--out", str(s)], capsys)
    assert code == 2 and "scans/A10/my-notes.txt" in err, err
    (s / "scans" / "A10" / "my-notes.txt").unlink()
    assert run(["simulate", "IP-5", "--out", str(s)], capsys)[0] == 0
    assert not (s / "scans").exists()
    # a file the user put in a photograph's directory before render: render records only its own
    (s / "scans" / "A10").mkdir(parents=True)
    (s / "scans" / "A10" / "my-notes.txt").write_text("x")
    assert run(["render", str(s), "--photos", "A10", "--scale", "0.1"], capsys)[0] == 0
    code, err = run(["simulate", "IP-5", "--out", str(s)], capsys)
    assert code == 2 and "scans/A10/my-notes.txt" in err, err


def test_a_copy_of_another_set_inside_out_is_the_users(tmp_path, capsys):
    """Another set copied into OUT carries its own manifest; only what is written in place (render's
    scans) is trusted below OUT's own, so the copy is named, not deleted."""
    import shutil
    a, b = tmp_path / "a", tmp_path / "b"
    assert run(["simulate", "IP-1", "--out", str(a)], capsys)[0] == 0
    assert run(["simulate", "IP-2", "--out", str(b)], capsys)[0] == 0
    shutil.copytree(b, a / "my_backup_of_ip2")
    code, err = run(["simulate", "IP-1", "--out", str(a)], capsys)
    assert code == 2 and "my_backup_of_ip2/" in err and (a / "my_backup_of_ip2" / "site.toml").exists(), err


def test_a_loop_of_links_as_out_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "la").symlink_to(tmp_path / "lb")
    (tmp_path / "lb").symlink_to(tmp_path / "la")
    code, err = run(["simulate", "IP-1", "--out", str(tmp_path / "la")], capsys)
    assert code == 2 and "loop of symbolic links" in err, err
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".lunarshape-")]


def test_a_symlinked_out_is_published_where_it_points(site, tmp_path, capsys):
    """--out a symbolic link to a directory: the set is published in the directory it points to,
    the link kept, and no staging left beside either (swapping the link itself left it behind as a
    staging directory rmtree would not remove)."""
    real = tmp_path / "real"
    link = tmp_path / "link"
    for _ in range(2):                                   # new, then replaced
        if not link.exists():
            real.mkdir()
            link.symlink_to(real)
        assert run(["reduce", str(site), "--out", str(link), "--no-charts"], capsys)[0] == 0
        assert link.is_symlink() and (real / "summary.json").is_file()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".lunarshape-")]


def test_a_killed_runs_temporary_directories_are_swept(tmp_path):
    """What a SIGKILL leaves in the temporary directory (measure's scratch site) is removed by the next
    run; a live process's is kept."""
    from pipeline.io.publish import sweep_temporary
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    dead = tmp_path / f"lunarshape-measure-{p.pid}-abc"
    live = tmp_path / f"lunarshape-measure-{os.getpid()}-def"
    for d in (dead, live):
        d.mkdir()
        (d / "measurements.csv").write_text("x")
    assert sweep_temporary("lunarshape-measure-", tmp_path) == 1
    assert not dead.exists() and live.exists()


def test_an_error_after_a_progress_bar_begins_a_line(site, tmp_path, capsys, monkeypatch):
    """An error raised while a bar is drawn: the bar is closed first, so the message is on a line of
    its own (it followed the half-drawn bar)."""
    import argparse
    from tqdm import tqdm
    from pipeline import cli
    from pipeline.errors import InputError

    def failing(a):
        bar = tqdm(total=10, file=sys.stderr, disable=False)
        bar.update(3)
        raise InputError(site, "the error")
    args = argparse.Namespace(func=failing, quiet=False, verbose=False)
    monkeypatch.setattr(cli, "build_parser", lambda: _Fixed(args))
    code, err = run(["reduce", str(site), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    line = next(ln for ln in err.replace("\r", "\n").split("\n") if "the error" in ln)
    assert line.startswith("lunarshape: error: "), repr(err)


class _Fixed:
    def __init__(self, args):
        self.args = args

    def parse_args(self, argv=None):
        return self.args
