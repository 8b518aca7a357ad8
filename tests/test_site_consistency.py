"""A site whose files are each well formed but disagree with one another (a state off the orbit
through the others, the datum against its row, times out of order, the camera named against the
camera file) is refused, naming the file and line, the previous output set untouched."""
from helpers import edit_toml, reduce_fails, rows_of, write_rows


def test_site_camera_and_camera_file_must_agree(site, out, capsys):
    # site.toml names one camera, the site's camera.toml is another: refused, not silently used
    p = site / "site.toml"
    p.write_text(p.read_text().replace('camera = "lo-moderate-80mm"', 'camera = "lo-high-610mm"'))
    reduce_fails(site, out, capsys, "site.toml:", "camera.toml is 'lo-moderate-80mm'")


def test_one_state_off_its_orbit(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    r[5][r[0].index("y_km")] = str(float(r[5][r[0].index("y_km")]) + 30.0)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:6", "lies 30.0", "from the orbit through")


def test_all_positions_scaled(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    for row in r[1:]:
        for c in ("x_km", "y_km", "z_km"):
            row[r[0].index(c)] = str(float(row[r[0].index(c)]) * 1000)
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:2", "expected a lunar orbit")


def test_datum_disagrees_with_its_row(site, out, capsys):
    edit_toml(site / "site.toml", lambda d: d["datum"].__setitem__(
        "position_km", [x + (5.0 if i == 0 else 0.0) for i, x in enumerate(d["datum"]["position_km"])]))
    reduce_fails(site, out, capsys, "states.csv:", "from the orbit through site.toml [datum]")


def test_datum_time_disagrees_with_its_row(site, out, capsys):
    edit_toml(site / "site.toml", lambda d: d["datum"].__setitem__("time_s", d["datum"]["time_s"] + 2.0))
    reduce_fails(site, out, capsys, "states.csv:", "differs from site.toml [datum] time_s by -2.0000 s")


def test_times_out_of_order(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    c = r[0].index("time_s")
    r[3][c], r[4][c] = r[4][c], r[3][c]
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:5", "expected times increasing along sequence")


def test_all_stations_at_one_place(site, out, capsys):
    p = site / "states.csv"
    r = rows_of(p)
    for row in r[2:]:
        row[2:] = [row[2]] + r[1][3:]
    write_rows(p, r)
    reduce_fails(site, out, capsys, "states.csv:", "from the orbit through")
