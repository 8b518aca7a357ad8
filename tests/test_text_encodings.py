"""Text encodings of the input files: bytes that are not UTF-8, UTF-16, NUL are refused naming the
file (and the line where there is one); a UTF-8 byte-order mark is accepted."""
from helpers import reduce_fails, run


def test_non_utf8_byte_names_file_and_line(site, out, capsys):
    p = site / "measurements.csv"
    lines = p.read_bytes().split(b"\n")
    lines[4] = lines[4].replace(b",", b"\xff,", 1)
    p.write_bytes(b"\n".join(lines))
    reduce_fails(site, out, capsys, "measurements.csv:5", "0xff is not UTF-8")


def test_utf16_file_is_named(site, out, capsys):
    p = site / "site.toml"
    p.write_bytes(p.read_text().encode("utf-16"))
    reduce_fails(site, out, capsys, "site.toml:1", "UTF-16")


def test_non_utf8_camera_file(site, out, capsys):
    p = site / "camera.toml"
    p.write_bytes(p.read_bytes() + b"\n# \xe9t\xe9\n")
    reduce_fails(site, out, capsys, "camera.toml:", "not UTF-8")


def test_utf8_bom_is_accepted(site, tmp_path, capsys):
    for f in ("measurements.csv", "states.csv", "site.toml"):
        p = site / f
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    code, err = run(["reduce", str(site), "--out", str(tmp_path / "o"), "--no-charts"], capsys)
    assert code == 0, err


def test_nul_character(site, out, capsys):
    p = site / "states.csv"
    p.write_bytes(p.read_bytes().replace(b"A", b"A\x00", 1))
    reduce_fails(site, out, capsys, "states.csv", "NUL")
