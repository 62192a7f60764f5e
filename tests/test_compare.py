"""`compare` (API and command) against an independent scipy.spatial.transform computation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

import optosphere as osp
from optosphere.cli import main


def _scipy(q_wxyz):
    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]])  # scipy: scalar last


def _scipy_errors(q_est, q_ref):
    """Error angle and Euler errors written with scipy alone (docs/conventions.md §1)."""
    est, ref = _scipy(q_est), _scipy(q_ref)
    angle = np.degrees((est * ref.inv()).magnitude())
    d = est.as_euler("ZYX", degrees=True) - ref.as_euler("ZYX", degrees=True)
    return angle, (d + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=10.0, seed=7, motion_kind="smooth", rate_dps=40.0)
    layout.to_toml(d / "layout.toml")
    sim.log.write_csv(d / "log.csv")
    osp.io.attitude.write_attitude(d / "truth.csv", sim.t, sim.quat, sim.euler_deg)
    track = osp.estimate(sim.log, layout)
    track.write_csv(d / "att.csv")
    return d, sim, track


def test_errors_equal_an_independent_scipy_computation(run):
    d, sim, track = run
    cmp = osp.compare(track, sim)
    angle, eul = _scipy_errors(track.quat, sim.quat)
    np.testing.assert_allclose(cmp.angle_deg, angle, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cmp.euler_err_deg, eul, rtol=0, atol=1e-9)
    assert cmp.max_angle_deg == pytest.approx(angle.max(), abs=1e-9)
    assert cmp.rms_angle_deg == pytest.approx(np.sqrt(np.mean(angle**2)), abs=1e-9)
    np.testing.assert_allclose(cmp.rms_euler_deg, np.sqrt(np.mean(eul**2, axis=0)), atol=1e-9)
    # NEES from the reported 1-sigma, written out.
    nees = np.sum((eul / track.sigma_euler_deg) ** 2, axis=1)
    np.testing.assert_allclose(cmp.nees, nees, rtol=1e-9)
    # Files give the same as arrays (the attitude file keeps 1e-15 in q, 1e-12 deg in sigma).
    from_files = osp.compare(d / "att.csv", d / "truth.csv")
    np.testing.assert_allclose(from_files.angle_deg, angle, atol=1e-9)
    np.testing.assert_allclose(from_files.nees, nees, rtol=1e-6)


def test_the_reported_sigma_is_honest_over_seeds():
    # The NEES's mean is 3 for an honest sigma; over 12 seeds of 5 s the mean over all rows of the
    # per-run means is within ±30 % of 3 (its scatter, measured, ~10 % for 12 runs).
    layout = osp.Layout.octant()
    means = []
    for seed in range(12):
        sim = osp.simulate(layout, duration_s=5.0, seed=100 + seed)
        means.append(osp.compare(osp.estimate(sim.log, layout, monitor=False), sim).nees_mean)
    assert 0.7 * 3 < np.mean(means) < 1.3 * 3, means


def test_a_reference_at_other_times_is_interpolated(run):
    d, sim, track = run
    # A reference at a third of the rate, offset by half a sample: slerp (scipy's) to the attitude's times.
    t_ref, q_ref = sim.t[::3] + 0.01, sim.quat[::3]
    cmp = osp.compare(track, (t_ref, q_ref))
    assert cmp.interpolated and cmp.dropped > 0
    inside = (track.t >= t_ref[0]) & (track.t <= t_ref[-1])
    ref_i = Slerp(t_ref, _scipy(q_ref))(track.t[inside])
    q_i = ref_i.as_quat()[:, [3, 0, 1, 2]]
    angle, eul = _scipy_errors(track.quat[inside], q_i)
    np.testing.assert_allclose(cmp.angle_deg, angle, atol=1e-9)
    np.testing.assert_allclose(cmp.euler_err_deg, eul, atol=1e-9)
    assert cmp.dropped == int((~inside).sum())


def test_compare_command_table_on_stdout_errors_file_and_figure(run, capsys, tmp_path):
    d, sim, track = run
    status = main(["compare", str(d / "att.csv"), str(d / "truth.csv"), "-o", str(tmp_path / "err.csv"),
                   "--plot", str(tmp_path / "err.png")])
    out, err = capsys.readouterr()
    assert status == 0, err
    angle, _ = _scipy_errors(track.quat, sim.quat)
    assert "error angle" in out and f"{angle.max():.6g}" in out and "NEES mean" in out
    assert all(line.startswith("optosphere compare: ") for line in err.splitlines())
    table = np.genfromtxt(tmp_path / "err.csv", delimiter=",", names=True)
    np.testing.assert_allclose(table["angle_deg"], angle, atol=1e-9)
    assert (tmp_path / "err.png").read_bytes()[:4] == b"\x89PNG"
    # Not the same run: one line, exit 2.
    osp.io.attitude.write_attitude(tmp_path / "late.csv", sim.t + 100.0, sim.quat, sim.euler_deg)
    status = main(["compare", str(d / "att.csv"), str(tmp_path / "late.csv")])
    err = capsys.readouterr().err
    assert status == 2 and "same run" in err and len(err.strip().splitlines()) == 1


def test_estimate_plot_draws_the_run(run, capsys, tmp_path):
    d, sim, track = run
    fig = tmp_path / "att.png"
    status = main(["estimate", str(d / "log.csv"), "--layout", str(d / "layout.toml"), "-o", str(tmp_path / "a.csv"),
                   "--plot", str(fig)])
    out, err = capsys.readouterr()
    assert status == 0 and out == "", err
    assert fig.read_bytes()[:4] == b"\x89PNG"
    # The figure is an output like any other: never an input, never another kind of file.
    status = main(["estimate", str(d / "log.csv"), "--layout", str(d / "layout.toml"), "-o", str(tmp_path / "b.csv"),
                   "--plot", str(d / "log.csv")])
    assert status == 2 and "destroy the input" in capsys.readouterr().err


def test_track_figure_shows_exclusions_and_missing_readings():
    # What the bottom panel is drawn from: the sensor states binned over time.
    from optosphere.reports.figures import plot_track
    from optosphere.simulation.faults import parse_fault

    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=4.0, seed=3,
                       faults=(parse_fault("stuck:s3:1:1.5"), parse_fault("nan:s6:2.5:1")))
    track = osp.estimate(sim.log, layout)
    fig = plot_track(track, layout.names, valid=sim.log.valid, title="t")
    mesh = fig.axes[-1].collections[0]
    state = np.asarray(mesh.get_array()).reshape(8, -1)
    assert state[2].max() == 2 and state[5].max() == 1 and state[[0, 1, 3, 4, 6, 7]].max() == 0
    assert "excluded: s3" in fig.axes[0].get_title()


def test_the_example_log_ships_with_its_truth():
    # With the true mounting (examples/logs/README.md) and before sw loses tracking at 3 s, the
    # estimate stays within 5 of its own 1-sigma of trackball-truth.csv: the truth is this log's.
    from pathlib import Path

    ex = Path(__file__).resolve().parent.parent / "examples" / "logs"
    design = osp.Layout.from_toml(ex / "trackball-layout.toml")
    truth = design.with_errors(misalignment_deg=[1.5, -2.0, 0.7, 3.0])
    track = osp.estimate(osp.read_log(ex / "trackball.csv", design), truth, monitor=False)
    cmp = osp.compare(track, ex / "trackball-truth.csv")
    assert len(cmp) == len(track) and not cmp.interpolated
    before = cmp.t < 3.0
    assert np.all(cmp.angle_deg[before] < 5 * np.maximum(cmp.sigma_deg[before], 0.01))
