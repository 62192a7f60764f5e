"""The command line of docs/conventions.md §4, end to end: files, exit status, one-line messages."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.geometry.rotation import quat_as_rotvec, quat_conjugate, quat_multiply


def run(args, capsys):
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def max_angle_deg(q1, q2):
    return float(np.degrees(np.linalg.norm(quat_as_rotvec(quat_multiply(q1, quat_conjugate(q2))), axis=1)).max())


def test_simulate_estimate_round_trip(tmp_path, capsys):
    d = tmp_path / "sim"
    status, _, err = run(["simulate", "--out", d, "--seed", 4, "--duration", 10], capsys)
    assert status == 0, err
    for f in ("layout.toml", "log.csv", "truth.csv", "truth-layout.toml"):
        assert (d / f).is_file()
    status, _, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "--out", d / "att.csv"], capsys)
    assert status == 0, err
    t, q = osp.read_attitude(d / "att.csv")
    t0, q0 = osp.read_attitude(d / "truth.csv")
    np.testing.assert_array_equal(t, t0)
    header = (d / "att.csv").read_text().splitlines()[0].split(",")
    assert header[:8] == ["t", "qw", "qx", "qy", "qz", "psi_z_deg", "psi_y_deg", "psi_x_deg"]
    sigma = np.loadtxt(d / "att.csv", delimiter=",", skiprows=1, usecols=header.index("sigma_deg"))
    # 10 s of the paper's noise: error within 5 sigma of the reported uncertainty.
    assert max_angle_deg(q, q0) < 5 * sigma[-1]


def test_noise_free_round_trip_through_files_is_exact(tmp_path, capsys):
    d = tmp_path / "sim"
    assert run(["simulate", "--out", d, "--noise-mm", 0, "--misalignment-deg", "1,2,3,4,-1,-2,-3,-4",
                "--motion", "smooth", "--quiet"], capsys)[0] == 0
    assert run(["estimate", d / "log.csv", "--layout", d / "truth-layout.toml", "--out", d / "att.csv.gz",
                "--quiet"], capsys)[0] == 0
    _, q = osp.read_attitude(d / "att.csv.gz")
    _, q0 = osp.read_attitude(d / "truth.csv")
    assert max_angle_deg(q, q0) <= 1e-9


def test_simulate_own_instrument_with_rounding(tmp_path, capsys):
    layout = osp.Layout.from_positions([[60.0, 0, 0], [0, 60.0, 0], [0, 0, 60.0], [-35, -35, -35]],
                                       names=["n", "e", "up", "back"], cpi=1600)
    layout.to_toml(tmp_path / "mine.toml")
    d = tmp_path / "sim"
    assert run(["simulate", "--out", d, "--layout", tmp_path / "mine.toml", "--rounding", "--gzip",
                "--duration", 5, "--dt", 0.001, "--quiet"], capsys)[0] == 0
    log = osp.read_log(d / "log.csv.gz", layout)
    assert log.counts.shape == (5000, 4, 2)
    np.testing.assert_array_equal(log.counts, np.round(log.counts))


@pytest.mark.parametrize(
    "args, words",
    [
        (["estimate", "{d}/missing.csv", "--layout", "{d}/layout.toml", "--out", "{d}/a.csv"], ["missing.csv", "no such file"]),
        (["estimate", "{d}/bad.csv", "--layout", "{d}/layout.toml", "--out", "{d}/a.csv"], ["bad.csv", "line 3", "s2_dx"]),
        (["estimate", "{d}/log.csv", "--layout", "{d}/broken.toml", "--out", "{d}/a.csv"], ["broken.toml", "TOML"]),
        (["estimate", "{d}/log.csv"], ["--layout"]),
        (["simulate", "--out", "{d}/x", "--misalignment-deg", "1,2"], ["2 values", "8 sensors"]),
        (["simulate", "--out", "{d}/x", "--dt", "-1"], ["--dt", "positive"]),
        (["frobnicate"], ["invalid choice"]),
        ([], ["usage"]),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, words):
    d = tmp_path
    osp.Layout.octant().to_toml(d / "layout.toml")
    osp.simulate(duration_s=0.2).log.write_csv(d / "log.csv")
    lines = (d / "log.csv").read_text().splitlines()
    cells = lines[2].split(",")
    cells[3] = "oops"  # line 3, column s2_dx
    lines[2] = ",".join(cells)
    (d / "bad.csv").write_text("\n".join(lines) + "\n")
    (d / "broken.toml").write_text("[[sensor]\nname=")
    before = set(p.name for p in d.iterdir())
    status, out, err = run([a.format(d=d) for a in args], capsys)
    assert status == 2
    assert "Traceback" not in err
    if args:
        assert len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err
    assert set(p.name for p in d.iterdir()) == before


def test_entry_point_and_exit_codes(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "optosphere.cli", "--help"], capture_output=True, text=True)
    assert ok.returncode == 0 and "simulate" in ok.stdout and "estimate" in ok.stdout
    for cmd in ("simulate", "estimate", "reproduce"):
        r = subprocess.run([sys.executable, "-m", "optosphere.cli", cmd, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "optosphere.cli", "estimate", str(tmp_path / "no.csv"),
                          "--layout", str(tmp_path / "no.toml"), "--out", str(tmp_path / "a.csv")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no.toml" in bad.stderr


def test_reproduce_writes_report_and_figures(tmp_path, capsys):
    status, out, err = run(["reproduce", "--out", tmp_path / "rep"], capsys)
    assert status == 0, err
    for f in ("fig4.png", "fig5.png", "report.md"):
        assert (tmp_path / "rep" / f).stat().st_size > 1000
    assert "0.04" in out and "Section 4.1" in out
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "fig4.png" in report and "| quantity | paper | optosphere |" in report


@pytest.mark.parametrize(
    "args, words",
    [
        (["simulate", "--out", "{d}/x", "--seed", "-1"], ["--seed", ">= 0"]),
        (["simulate", "--out", "{d}/x", "--dt", "10", "--duration", "1"], ["shorter than one interval"]),
        (["simulate", "--out", "{d}/x", "--duration", "1e12"], ["samples", "at most"]),
        (["simulate", "--out", "{d}/x", "--noise-mm", "1e300"], ["noise_mm", "beyond"]),
        (["estimate", "{d}/log.csv", "--layout", "{d}/layout.toml", "--out", "{d}"], ["is a folder"]),
        (["estimate", "{d}/log.csv", "--layout", "{d}/huge.toml", "--out", "{d}/a.csv"], ["huge.toml", "counts_per_mm"]),
        (["calibrate", "{d}/log.csv", "--layout", "{d}/named.toml", "--out", "{d}/c.toml"], ["named.toml", "name must be a string"]),
    ],
)
def test_more_bad_input(tmp_path, capsys, args, words):
    d = tmp_path
    osp.Layout.octant().to_toml(d / "layout.toml")
    osp.simulate(duration_s=0.2).log.write_csv(d / "log.csv")
    text = (d / "layout.toml").read_text()
    (d / "huge.toml").write_text(text.replace("counts_per_mm = 393.7007874015748", "counts_per_mm = 1" + "0" * 400, 1))
    (d / "named.toml").write_text(text.replace('name = "octant-100mm"', "name = 5"))
    before = sorted(p.name for p in d.iterdir())
    status, out, err = run([a.format(d=d) for a in args], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, err
    assert sorted(p.name for p in d.iterdir()) == before


def test_the_shipped_example_log(tmp_path, capsys):
    # examples/logs/: a logger's file (CRLF, a comment, whole counts, squal, lost tracking).
    ex = Path(__file__).resolve().parent.parent / "examples" / "logs"
    truth_deg = np.array([1.5, -2.0, 0.7, 3.0])  # examples/logs/README.md
    status, _, err = run(["calibrate", ex / "trackball.csv", "--layout", ex / "trackball-layout.toml",
                          "--out", tmp_path / "cal.toml", "--quiet"], capsys)
    assert status == 0, err
    rep = osp.calibrate_report(osp.read_log(ex / "trackball.csv", osp.Layout.from_toml(ex / "trackball-layout.toml")),
                               osp.Layout.from_toml(ex / "trackball-layout.toml"))
    cal = osp.Layout.from_toml(tmp_path / "cal.toml")
    np.testing.assert_allclose(cal.misalignment_deg, rep.misalignment_deg)
    assert np.all(np.abs(cal.misalignment_deg - truth_deg) < 4 * rep.sigma_misalignment_deg)
    status, _, err = run(["estimate", ex / "trackball.csv", "--layout", tmp_path / "cal.toml",
                          "--out", tmp_path / "att.csv", "--quiet"], capsys)
    assert status == 0, err
    t = np.loadtxt(tmp_path / "att.csv", delimiter=",", skiprows=1, usecols=(0, 16))
    lost = (t[:, 0] > 3.02) & (t[:, 0] < 3.5)
    assert np.all(t[lost, 1].astype(int) & 4)  # sw excluded while it reports zeros
    # ... and its truth ships with it: the calibrated estimate is within its own 3 sigma.
    cmp = osp.compare(tmp_path / "att.csv", ex / "trackball-truth.csv")
    assert len(cmp) == 3000 and cmp.max_angle_deg < 1.0 and np.all(cmp.within_3sigma == 1.0)
    assert np.all(t[~lost & (t[:, 0] < 3.0), 1] == 0)  # before the loss nothing is excluded
