"""``lunarshape measure`` never publishes an empty success: fewer photographs with scans than a
feature needs (three) is exit 2 with the reason, and the output directory is not written."""
from pipeline import cli

SCALE = 0.25


def test_two_photographs_with_scans_are_refused(sites, tmp_path, capsys):
    d = sites.scans("IP-5", ["A10", "A11"], tmp_path / "IP-5", SCALE)
    out = tmp_path / "measured"
    try:
        cli.main(["-q", "measure", str(d), "--out", str(out)])
        code = 0
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2
    assert "2 photograph(s) could be measured: at least 3 are needed" in err
    assert "scans" in err and "lunarshape-measure-" not in err      # the user's path, not a temporary one
    assert not out.exists()
