"""`optosphere calibrate` end to end, its bad-input messages, and `reproduce`'s Section 4.2."""

import csv
from pathlib import Path

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.io.attitude import write_attitude
from optosphere.reports.reproduce import TABLE2_COLUMNS, section_42

from _calib_helpers import PAPER_THETA_DEG, z_limit


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    design = osp.Layout.octant()
    k = 1.0 + 0.01 * np.random.default_rng(1).standard_normal((8, 2))
    truth = design.with_errors(misalignment_deg=PAPER_THETA_DEG, scale=k)
    sim = osp.simulate(design, truth_layout=truth, duration_s=30.0, seed=31)
    design.to_toml(d / "layout.toml")
    sim.log.write_csv(d / "log.csv")
    write_attitude(d / "truth.csv", sim.t, sim.quat, sim.euler_deg)
    return d, design, truth


def _read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_with_reference_full_model_and_report(run, capsys):
    d, design, truth = run
    rc = main(["calibrate", str(d / "log.csv"), "--layout", str(d / "layout.toml"), "--reference", str(d / "truth.csv"),
               "--out", str(d / "cal.toml"), "--report", str(d / "rep"), "--model", "full", "--quiet"])
    assert rc == 0
    cal = osp.Layout.from_toml(d / "cal.toml")
    rows = _read_csv(d / "rep" / "summary.csv")
    sig_t = np.array([float(r["theta_sigma_deg"]) for r in rows])
    sig_k = np.array([[float(r["kx_sigma"]), float(r["ky_sigma"])] for r in rows])
    z = z_limit(24)
    assert np.all(np.abs(cal.misalignment_deg - truth.misalignment_deg) <= z * sig_t)
    assert np.all(np.abs(cal.scale - truth.scale) <= z * sig_k)
    hist = _read_csv(d / "rep" / "history.csv")
    assert len(hist) == 1500 and {"t", "s1_theta_deg", "s1_theta_sigma_deg", "s8_kx", "s8_ky_sigma"} <= set(hist[0])
    assert float(hist[-1]["s3_theta_deg"]) == pytest.approx(cal.misalignment_deg[2], abs=1e-9)
    for s in design.names:
        assert (d / "rep" / f"fig6-{s}.png").stat().st_size > 10_000
    # Increments measured with the calibrated layout are as good as with the true one (the
    # calibration's own error, ~1e-5 relative, is far below the noise), with the design's not.
    sim = osp.simulate(design, truth_layout=truth, duration_s=30.0, seed=32)
    err = lambda lay: np.sqrt(np.mean((osp.estimate(sim.log, lay, uncertainty=False, monitor=False).phi_c - sim.phi_c) ** 2))
    assert err(cal) < 1.01 * err(truth)
    assert err(design) > err(cal)


def test_without_reference(run):
    d, design, truth = run
    rc = main(["calibrate", str(d / "log.csv"), "--layout", str(d / "layout.toml"), "--out", str(d / "self.toml"),
               "--report", str(d / "rep-self"), "--model", "full", "--quiet"])
    assert rc == 0
    cal = osp.Layout.from_toml(d / "self.toml")
    rows = _read_csv(d / "rep-self" / "summary.csv")
    sig_t = np.array([float(r["theta_sigma_deg"]) for r in rows])
    sig_k = np.array([[float(r["kx_sigma"]), float(r["ky_sigma"])] for r in rows])
    z = z_limit(24)
    assert np.all(np.abs(cal.misalignment_deg - truth.misalignment_deg) <= z * sig_t)
    # without a reference the scales are known up to a common factor: the gauge fixes their mean
    assert np.all(np.abs(cal.scale - truth.scale / truth.scale.mean()) <= z * sig_k)
    assert cal.scale.mean() == pytest.approx(1.0, abs=1e-12)
    hist = _read_csv(d / "rep-self" / "history.csv")
    assert "t" in hist[0] and float(hist[-1]["t"]) == pytest.approx(30.0)
    assert (d / "rep-self" / "fig6-s8.png").exists()


def _bad(argv, capsys):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


def test_bad_input(run, capsys, tmp_path):
    d, design, truth = run
    base = ["calibrate", str(d / "log.csv"), "--layout", str(d / "layout.toml"), "--out", str(tmp_path / "x.toml"),
            "--quiet"]
    rc, err = _bad(base + ["--reference", str(tmp_path / "missing.csv")], capsys)
    assert rc == 2 and len(err) == 1 and "missing.csv" in err[0] and "no such file" in err[0]
    # a reference that ends before the log
    t, q = osp.read_attitude(d / "truth.csv")
    write_attitude(tmp_path / "short.csv", t[:100], q[:100], osp.geometry.rotation.quat_as_euler_zyx_deg(q[:100]))
    rc, err = _bad(base + ["--reference", str(tmp_path / "short.csv")], capsys)
    assert rc == 2 and len(err) == 1 and "short.csv" in err[0] and "field t" in err[0] and "covers" in err[0]
    # a damaged cell
    lines = (d / "truth.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[2] = "abc"
    lines[5] = ",".join(cells)
    (tmp_path / "bad.csv").write_text("\n".join(lines) + "\n")
    rc, err = _bad(base + ["--reference", str(tmp_path / "bad.csv")], capsys)
    assert rc == 2 and len(err) == 1 and "bad.csv: line 6, column qx" in err[0]
    rc, err = _bad(base + ["--model", "affine"], capsys)
    assert rc == 2 and len(err) == 1 and "--model" in err[0]
    rc, err = _bad(base + ["--forgetting", "0.99"], capsys)
    assert rc == 2 and len(err) == 1 and "--reference" in err[0]
    rc, err = _bad(base + ["--reference", str(d / "truth.csv"), "--forgetting", "1.5"], capsys)
    assert rc == 2 and len(err) == 1 and "(0, 1]" in err[0]
    other = osp.Layout.from_positions(design.position_mm, names=[f"a{i}" for i in range(8)])
    other.to_toml(tmp_path / "other.toml")
    rc, err = _bad(["calibrate", str(d / "log.csv"), "--layout", str(tmp_path / "other.toml"), "--out",
                    str(tmp_path / "x.toml"), "--quiet"], capsys)
    # Both sets of names, so the user sees the layout is not this log's.
    assert rc == 2 and len(err) == 1 and "log.csv: line 1:" in err[0]
    assert "sensors s1, s2, s3" in err[0] and "a0, a1" in err[0]
    assert not (tmp_path / "x.toml").exists()


def test_reproduce_section_42(tmp_path):
    sec = section_42(tmp_path, seed=0, seeds=2)
    rows = _read_csv(tmp_path / "table2.csv")
    assert tuple(rows[0].keys()) == TABLE2_COLUMNS and len(rows) == 8
    ident = np.array([float(r["identified_deg"]) for r in rows])
    assert np.all(np.abs(ident - PAPER_THETA_DEG) < 0.005)
    assert [float(r["paper_identified_deg"]) for r in rows][0] == 3.117
    np.testing.assert_allclose([float(r["error_deg"]) for r in rows], np.abs(ident - PAPER_THETA_DEG), atol=1e-6)
    assert (tmp_path / "fig6.png").stat().st_size > 10_000
    assert "Table 2" in sec.markdown and "Settling time" in sec.markdown
    assert sec.metrics["reference"]["worst_deg"] < 0.005 and sec.metrics["self"]["worst_deg"] < 0.008


def test_a_log_without_motion_calibrates_nothing(tmp_path, capsys):
    # Only noise: nothing is determined, and the command says so instead of writing a
    # "calibrated" layout that is the input.
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=10.0, seed=1)
    still = osp.Log(sim.t, np.random.default_rng(0).standard_normal(sim.log.counts.shape) * 0.35, names=layout.names)
    still.write_csv(tmp_path / "still.csv")
    layout.to_toml(tmp_path / "l.toml")
    rc = main(["calibrate", str(tmp_path / "still.csv"), "--layout", str(tmp_path / "l.toml"),
               "--out", str(tmp_path / "c.toml"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "determines none of the installation errors" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c.toml").exists()
    assert not osp.calibrate_report(still, layout).identified.any()
