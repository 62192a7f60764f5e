"""`simulate --fault`, `estimate` with monitoring, and the `faults` report, end to end."""

import numpy as np

import optosphere as osp
from optosphere.reports.faults import SCENARIOS, fault_section

from test_cli import run


def test_simulate_with_faults_and_estimate_excludes_them(tmp_path, capsys):
    d = tmp_path / "sim"
    status, _, err = run(["simulate", "--out", d, "--duration", 10, "--seed", 3,
                          "--fault", "stuck:s3:2:3", "--fault", "spike:s5,s6:8:0.02:80"], capsys)
    assert status == 0, err
    header = (d / "log.csv").read_text().splitlines()[0].split(",")
    assert "s3_squal" in header
    status, _, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "--out", d / "att.csv"], capsys)
    assert status == 0, err
    # Each excluded sensor is named with when it was out (the stuck s3 from 2 s on).
    for name, start in (("s3", "2.02-"), ("s5", "8.02-"), ("s6", "8.02-")):
        assert f"optosphere estimate: {name} excluded at {start}" in err, err
    cols = (d / "att.csv").read_text().splitlines()[0].split(",")
    ex = np.loadtxt(d / "att.csv", delimiter=",", skiprows=1, usecols=cols.index("excluded")).astype(int)
    t = np.loadtxt(d / "att.csv", delimiter=",", skiprows=1, usecols=0)
    assert np.all(ex[(t > 2.0001) & (t < 5.0)] & 4)
    status, _, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "--out", d / "raw.csv",
                          "--no-monitor"], capsys)
    assert status == 0 and "chi2" not in (d / "raw.csv").read_text().splitlines()[0]
    _, q_raw = osp.read_attitude(d / "raw.csv")
    _, q_mon = osp.read_attitude(d / "att.csv")
    _, q0 = osp.read_attitude(d / "truth.csv")
    assert np.abs(q_mon - q0).max() < np.abs(q_raw - q0).max()


def test_bad_fault_option_is_one_line_exit_2(tmp_path, capsys):
    for spec, words in (("melt:s3:1:1", "unknown fault kind"), ("zero:s9:1:1", "no sensor named 's9'"),
                        ("zero:s1:1", "KIND:SENSOR:START:DURATION")):
        status, _, err = run(["simulate", "--out", tmp_path / "x", "--fault", spec], capsys)
        assert status == 2 and words in err and len(err.strip().splitlines()) == 1, err


def test_fault_report_meets_the_goals(tmp_path, capsys):
    sec = fault_section(tmp_path, 0, seeds=1, fa_seeds=10)
    for f in ("faults_error.png", "faults_ratio.png", "faults.csv"):
        assert (tmp_path / f).stat().st_size > 0
    names = [r["scenario"] for r in sec.metrics["rows"]]
    assert names == [s.name for s in SCENARIOS]
    assert sec.metrics["worst_ratio_monitor"] <= 2.0
    for r in sec.metrics["rows"]:
        if r["scenario"] != "nan":  # no reading is harmless with or without monitoring
            assert r["off_max"] > 2.0, r["scenario"]
    assert sec.metrics["false_alarms"]["rate"] <= 1e-3
    rows = (tmp_path / "faults.csv").read_text().splitlines()
    assert rows[1].startswith("zero,") and len(rows) == len(SCENARIOS) + 1
    status, out, err = run(["faults", "--out", tmp_path / "cli", "--seeds", 0], capsys)
    assert status == 2 and "--seeds" in err and "at least 1" in err
