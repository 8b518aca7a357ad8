"""Arguments naming inputs: ``--camera`` by name or path, ``render`` of a site that is not
simulated or of photographs that are not the site's; exit 2 with the choices or the reason."""
from helpers import run


def test_camera_by_name_or_path(tmp_path, capsys):
    code, err = run(["framelets", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"), "--camera", "lo-hig"],
                    capsys)
    assert code == 2 and "expected a .toml file or one of ['lo-high-610mm', 'lo-moderate-80mm']" in err


def test_render_needs_a_simulated_site(site, capsys):
    (site / "truth.json").unlink()
    code, err = run(["render", str(site), "--scale", "0.1"], capsys)
    assert code == 2 and "truth.json: not found" in err


def test_render_unknown_photograph(site, capsys):
    code, err = run(["render", str(site), "--photos", "Z9", "--scale", "0.1"], capsys)
    assert code == 2 and "['Z9'] are not of this site" in err
