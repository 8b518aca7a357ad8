"""``lunarshape adjust SITE_DIR``: a Lunar Orbiter site by the bundle with its stations bound to the
orbit, beside Jones' reduction — outputs, contract, accuracy against the truth, bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline import cli
from pipeline.commands.adjust_site import AdjustOptions, bundle_of
from pipeline.geometry.camera import JONES_ANGLES

from conftest import SHARED

CONTRACT = SHARED / "checks" / "contract.py"


@pytest.fixture(scope="module")
def adjusted(sites, tmp_path_factory):
    """IP-9.2 (two side-lapping sequences) with truncated times, through the command line."""
    d = sites.site_dir("IP-9.2", exact=False)
    out = tmp_path_factory.mktemp("adjust") / "out"
    cli.main(["-q", "adjust", str(d), "--out", str(out)])
    return d, out


def test_adjust_writes_both_sets(adjusted):
    d, out = adjusted
    for f in ("features.csv", "summary.json", "attitude.json", "adjustment.json", "screening.csv", "contour.png",
              "contour.svg", "depth.tif", "convergence.png", "sigma_mean.png", "residuals.png",
              "bundle_minus_jones.png", "report.html", "jones/attitude.json", "jones/features.csv",
              "jones/summary.json", "jones/report.html"):
        assert (out / f).is_file(), f
    if CONTRACT.exists():
        p = subprocess.run([sys.executable, str(CONTRACT), str(out), str(out / "jones")], capture_output=True, text=True)
        assert p.returncode == 0, p.stdout + p.stderr
    # the same summary keys as reduce (plus the bundle's own)
    s = json.loads((out / "summary.json").read_text())
    j = json.loads((out / "jones" / "summary.json").read_text())
    assert set(j) <= set(s)
    assert s["method"] == "bundle" and s["converged"] and abs(s["sigma0"] - 1) < 0.1
    # IP-9.2's two rolls are solved from the side-lap and are most of its σ_site (see
    # test_side_lap_site_mean_is_limited_by_the_sequences_rolls)
    assert 0 < s["sigma_site_mean_rolls_known_m"] < s["sigma_site_mean_m"] / 5
    # every link of the report names a file of the set
    import re
    html = (out / "report.html").read_text()
    for link in re.findall(r'(?:href|src)="([^"#:]+)"', html):
        assert (out / link).is_file(), link


def test_adjust_is_within_its_sigma_of_the_truth(adjusted):
    d, out = adjusted
    truth = json.loads((d / "truth.json").read_text())
    s = json.loads((out / "summary.json").read_text())
    import csv
    with open(out / "features.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    true_r = np.array([truth["features"][r["feature_id"]]["radius_km"] for r in rows])
    err_m = (np.array([float(r["radius_km"]) for r in rows]).mean() - true_r.mean()) * 1e3
    assert abs(err_m) < 3 * s["sigma_site_mean_m"], (err_m, s["sigma_site_mean_m"])
    att = json.loads((out / "attitude.json").read_text())["sequences"]
    for name, a in att.items():
        for ang in ("swing", "tilt"):
            z = (a[f"{ang}_rad"] - truth["attitude"][name][f"{ang}_rad"]) / a[f"sigma_{ang}_rad"]
            assert abs(z) < 3.5, (name, ang, z)


@pytest.mark.parametrize("site,exact", [("IP-5", True), ("IP-2", False)])
@pytest.mark.parametrize("per", ["sequence", "photograph"])
def test_bundle_radii_follow_their_covariance(sites, site, exact, per):
    """The radius errors against the truth, tested with the full covariance (own readings + the part
    common to the site through the cameras): χ²/n within 4 of its σ √(2/n) of 1, the site mean
    within 3.5 σ_site, both attitude modes."""
    d = sites.site_dir(site, exact=exact)
    jones = sites.reduction(site, exact=exact)
    red = bundle_of(jones, d, AdjustOptions(per=per, charts=False, progress=False))
    truth = sites.truth(site, exact=exact)
    true_r = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
    err = (red.radii.radius_km - true_r) * 1e3
    n = err.size
    assert abs(red.radii.chi2(err) / n - 1) < 4 * np.sqrt(2 / n)
    assert abs(err.mean()) < 3.5 * red.radii.sigma_site_mean_m
    assert np.all(red.radii.sigma_mean_m >= red.radii.sigma_independent_m)
    assert red.summary["sigma_site_mean_rolls_known_m"] is None         # one sequence: its roll held already
    # where Jones holds the roll (one sequence), so does the bundle; per-feature RMS then comparable
    # to Jones' (measured 0.95–1.2× over the six sites, both modes)
    tj = np.array([truth["features"][f]["radius_km"] for f in jones.feature_ids])
    rms_j = np.sqrt(np.mean(((jones.radii.radius_km - tj) * 1e3) ** 2))
    assert np.sqrt(np.mean(err ** 2)) < 1.3 * rms_j
    if per == "sequence":
        # the same model as Jones' (one attitude per sequence, stations on the orbit): the rigorous
        # adjustment's σ_site is at most Jones' (Gauss–Markov); 1 % for the bundle's 0.1 m station priors
        assert red.radii.sigma_site_mean_m <= 1.01 * jones.radii.sigma_site_mean_m
        for i, name in enumerate(red.sequences):
            for k, ang in enumerate(JONES_ANGLES[:2]):
                seq = red.document["sequences"][name]
                z = (seq[f"{ang}_rad"] - truth["attitude"][name][f"{ang}_rad"]) / seq[f"sigma_{ang}_rad"]
                assert abs(z) < 3.5, (name, ang, z)
            if not jones.attitude.solved[i, 2]:
                assert abs(red.document["sequences"][name]["roll_rad"]) < 1e-5       # held at Jones' 0


def test_bundle_sigmas_are_the_error_models_not_scaled_by_sigma0(sites):
    """The radii's σ are those of the readings' stated σ (as Jones'): stating every σ twice as large
    doubles σ_site and every radius σ, and halves σ̂₀ (scaled by σ̂₀ they would not move). Not
    exactly: the priors (stations, ties) keep their σ, so weigh twice as much against the readings —
    σ̂₀ moved by 8e-4 and σ_site by 1.4 % relative from that; the test tells 2 from 1."""
    from pipeline.commands.adjust_site import site_block_of
    from pipeline.bundle.siteblock import adjust_site, site_results
    jones = sites.reduction("IP-5", exact=True)
    out = []
    for k in (1.0, 2.0):
        sb = site_block_of(jones)
        sb.block.sigma_mm = sb.block.sigma_mm * k
        res = adjust_site(sb)
        out.append((res.sigma0, site_results(sb, res)))
    (s1, r1), (s2, r2) = out
    np.testing.assert_allclose(s2, s1 / 2, rtol=0.05)
    np.testing.assert_allclose(r2.sigma_site_mean_m, 2 * r1.sigma_site_mean_m, rtol=0.05)
    np.testing.assert_allclose(r2.sigma_radius_m, 2 * r1.sigma_radius_m, rtol=0.05)
    np.testing.assert_allclose(r2.sigma_angles_rad[:, :2], 2 * r1.sigma_angles_rad[:, :2], rtol=0.05)
    # the estimates move only by the priors' changed weight: a small part of their σ
    assert np.all(np.abs(r2.radius_km - r1.radius_km) * 1e3 < 0.1 * r1.sigma_radius_m)


def test_side_lap_site_mean_is_limited_by_the_sequences_rolls(sites):
    """IP-9.2 with truncated times: the rolls of A and B, solved from the side-lap, leave σ_site
    at about 7 m on the camera cycle (11 m with independent time errors; a relative roll δ moves the
    heights by H²/B·δ, H 46 km, B 12 km); held at their
    true values the site mean is within 3 of its σ_site, which falls below 1.5 m, and rolls
    observed to 15″ (a stellar camera) give a σ_site between the two."""
    from pipeline.commands.adjust_site import site_block_of
    from pipeline.bundle.siteblock import adjust_site, site_results
    jones = sites.reduction("IP-9.2", exact=False)
    truth = sites.truth("IP-9.2", exact=False)
    true_r = np.array([truth["features"][str(f)]["radius_km"] for f in jones.feature_ids[jones.radii.feature]])
    held = np.ones(2, bool)
    att = jones.attitude.angles_rad.copy()
    att[:, 2] = [truth["attitude"][s]["roll_rad"] for s in jones.site.sequences]
    sig = {}
    for case, kw in (("free", {}), ("true", {"hold_roll": held, "attitude_rad": att}),
                     ("15as", {"hold_roll": held, "attitude_rad": att, "roll_sigma_rad": np.radians(15 / 3600)})):
        sb = site_block_of(jones, **kw)
        sr = site_results(sb, adjust_site(sb))
        sig[case] = sr.sigma_site_mean_m
        err = (sr.radius_km - true_r) * 1e3
        assert abs(err.mean()) < 3 * sr.sigma_site_mean_m, (case, err.mean(), sr.sigma_site_mean_m)
    assert sig["free"] < jones.radii.sigma_site_mean_m
    assert sig["true"] < 1.5 and sig["free"] > 5 * sig["true"]
    assert sig["true"] < sig["15as"] < sig["free"]


def test_constant_cycle_must_be_a_boolean(sites, tmp_path, capsys):
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(sites.site_dir("IP-5", exact=False), bad)
    text = (bad / "site.toml").read_text()
    assert "constant_cycle = true" in text
    (bad / "site.toml").write_text(text.replace("constant_cycle = true", 'constant_cycle = "yes"'))
    code, err = _run(["adjust", bad, "--out", tmp_path / "o"], capsys)
    assert code == 2 and "site.toml" in err and "timing.constant_cycle" in err and "true or false" in err, err
    assert not (tmp_path / "o").exists()


def _run(args, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["-q", *map(str, args)])
    return e.value.code, capsys.readouterr().err


def test_adjust_bad_input(sites, tmp_path, capsys):
    code, err = _run(["adjust", tmp_path / "nowhere", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "nowhere" in err and "site directory" in err
    code, err = _run(["adjust", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "SITE_DIR" in err
    code, err = _run(["adjust", sites.site_dir("IP-5"), "--simulate", "apollo15-strip", "--out", tmp_path / "o"],
                     capsys)
    assert code == 2 and "not both" in err
    # a measurement line that is not a number: the file and line named, nothing written
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(sites.site_dir("IP-5"), bad)
    lines = (bad / "measurements.csv").read_text().splitlines()
    cols = lines[5].split(",")
    cols[2] = "twelve"
    lines[5] = ",".join(cols)
    (bad / "measurements.csv").write_text("\n".join(lines) + "\n")
    code, err = _run(["adjust", bad, "--out", tmp_path / "o"], capsys)
    assert code == 2 and f"{bad / 'measurements.csv'}:6:" in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_short_strip_on_one_camera_cycle_has_an_honest_sigma(tmp_path):
    """IP-7 (15 photographs, interval 3.1955 s: its truncation errors ramp along the strip) over eight
    seeds: with independent errors of Δ/√12 the site means were at 2.46 σ RMS; on the camera's cycle
    (the simulation declares constant_cycle) the RMS of error/σ must be within the 99 % bound of
    χ²₈/8 (√(20.09/8) = 1.58)."""
    import json
    from pipeline.jones.procedure import ReduceOptions, reduce_site
    from pipeline.synthetic.simulate import SimOptions, simulate
    z = []
    for seed in range(1, 9):
        d = simulate("IP-7", tmp_path / f"s{seed}", SimOptions(seed=seed, truncate_times=True))
        jones = reduce_site(d, ReduceOptions(charts=False, progress=False))
        red = bundle_of(jones, d, AdjustOptions(charts=False, progress=False))
        assert set(red.summary["timing_model"].values()) == {"cycle"}
        truth = json.loads((d / "truth.json").read_text())
        true_r = np.array([truth["features"][f]["radius_km"] for f in red.feature_ids])
        z.append((red.radii.radius_km - true_r).mean() * 1e3 / red.radii.sigma_site_mean_m)
    assert np.sqrt(np.mean(np.square(z))) < 1.58, z
