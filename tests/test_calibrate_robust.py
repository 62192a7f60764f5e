"""Calibration on data as rigs produce it: faulty readings, reference glitches, wrong noise_mm,
mounting mistakes (issue 14 items 2, 8 and 9)."""

from pathlib import Path

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.estimation.noise_fit import measure_noise
from optosphere.geometry.rotation import quat_from_rotvec, quat_multiply

from _calib_helpers import PAPER_THETA_DEG, z_limit

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "logs"
#: The example's truth (examples/logs/README.md: the simulation's installed misalignment).
TRACKBALL_THETA_DEG = np.array([1.5, -2.0, 0.7, 3.0])


def _without_squal(src: Path, dst: Path) -> Path:
    lines = src.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    keep = [j for j, c in enumerate(lines[head].split(",")) if not c.endswith("_squal")]
    out = [ln if (k < head or not ln or ln.startswith("#")) else ",".join(ln.split(",")[j] for j in keep)
           for k, ln in enumerate(lines)]
    dst.write_text("\n".join(out) + "\n")
    return dst


def test_example_log_within_one_sigma_with_or_without_squal(tmp_path):
    # Without its squal columns the zeros `sw` reports from 3.0 to 3.5 s entered the fit:
    # `east` 0.68 deg for 1.5 (2.6 sigma), `top` 1.43 for 3.0 (3.9 sigma), exit 0, no warning.
    # Now the fault monitor leaves them out and says so; every angle is within its 1 sigma.
    layout = osp.Layout.from_toml(EXAMPLES / "trackball-layout.toml")
    for path in (EXAMPLES / "trackball.csv", _without_squal(EXAMPLES / "trackball.csv", tmp_path / "nosq.csv")):
        res = osp.calibrate_report(osp.read_log(path, layout), layout)
        z = (res.misalignment_deg - TRACKBALL_THETA_DEG) / res.sigma_misalignment_deg
        assert np.all(np.abs(z) < 1.0), (path.name, z)
        sw = layout.index("sw")
        # (the monitor needs a few rows to tell the zeros from a pause)
        assert res.left_out[1510:1750, sw].all() and not res.left_out[:1490].any()
        assert any(n.startswith("sensor sw:") and "left out" in n for n in res.left_out_notes)


def _glitched_reference(sim, frac, mag_deg, seed):
    rng = np.random.default_rng(seed)
    q = sim.quat.copy()
    k = rng.random(len(q)) < frac
    g = rng.standard_normal((int(k.sum()), 3))
    g *= np.radians(mag_deg) / np.linalg.norm(g, axis=1, keepdims=True)
    q[k] = quat_multiply(quat_from_rotvec(g), q[k])
    return q, np.flatnonzero(k)


def test_reference_glitches_are_left_out_and_named():
    # 0.5 % of the reference samples off by 0.05 deg: misalignment errors up to 19 sigma, and
    # the warning blamed noise_mm.  Now the rows whose every reading disagrees with the
    # reference are left out, the result is within its sigma, and the rows are named.
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=built, duration_s=30.0, seed=4)
    q, glitched = _glitched_reference(sim, 0.005, 0.05, 81)
    res = osp.calibrate_report(sim.log, design, reference=(sim.t, q))
    z = (res.misalignment_deg - PAPER_THETA_DEG) / res.sigma_misalignment_deg
    assert np.abs(z).max() < z_limit(8), z
    # A glitched sample spoils the two intervals it ends and starts: those rows are out.
    out_rows = np.flatnonzero(res.left_out.all(axis=1))
    assert set(glitched[glitched + 1 < len(sim.t)]) <= set(out_rows) | set(glitched[glitched == 0])
    assert len(out_rows) <= 2 * len(glitched) + 3
    assert any("the reference attitude jumps there" in n for n in res.left_out_notes)
    assert not any("noise_mm" in w for w in res.warnings)


def test_noise_measured_from_the_data_goes_into_the_layout(tmp_path):
    # noise_mm 40 % too small: the residual check only warned, the layout kept the wrong value
    # and the monitor then excluded healthy sensors in most rows.  Now the calibrated layout
    # carries the measured noise with its 1 sigma, and the monitor is quiet with it.
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=built, duration_s=20.0, seed=12)
    wrong = design.with_errors(noise_mm=design.noise_mm * 0.6)
    res = osp.calibrate_report(sim.log, wrong, reference=(sim.t, sim.quat))
    cal = res.layout
    true_noise = design.noise_mm
    assert cal.noise_mm_sigma is not None
    assert np.all(np.abs(cal.noise_mm - true_noise) < 4 * cal.noise_mm_sigma), (cal.noise_mm, cal.noise_mm_sigma)
    assert np.all(cal.noise_mm_sigma < 0.02 * true_noise)
    assert any("reading noise is" in w and "carries the measured noise_mm" in w for w in res.warnings)
    cal.to_toml(tmp_path / "cal.toml")
    back = osp.Layout.from_toml(tmp_path / "cal.toml")
    np.testing.assert_array_equal(back.noise_mm_sigma, cal.noise_mm_sigma)
    # The monitor with the measured noise: false alarms at its configured rate (1e-4 per row:
    # 0.2 expected in these 2000 rows; at most 3 with probability 1 - 6e-5).
    check = osp.simulate(design, truth_layout=built, duration_s=40.0, seed=13)
    with pytest.warns():
        bad = osp.estimate(check.log, wrong.with_errors(misalignment_deg=cal.misalignment_deg))
    good = osp.estimate(check.log, cal)
    assert np.count_nonzero(bad.flags & osp.estimation.FLAG_ALARM) > 100 and np.mean(bad.excluded != 0) > 0.3
    assert np.count_nonzero(good.flags & osp.estimation.FLAG_ALARM) <= 3


def test_measure_noise_and_the_estimate_option(tmp_path, capsys):
    design = osp.Layout.octant()
    sim = osp.simulate(design, duration_s=20.0, seed=14)
    for k in (0.5, 2.0):
        est = measure_noise(sim.log, design.with_errors(noise_mm=design.noise_mm * k))
        assert np.all(np.abs(est.noise_mm - design.noise_mm) < 4 * est.sigma_mm), est.noise_mm
    sim.log.write_csv(tmp_path / "log.csv")
    design.with_errors(noise_mm=design.noise_mm * 0.5).to_toml(tmp_path / "small.toml")
    args = ["estimate", tmp_path / "log.csv", "--layout", tmp_path / "small.toml", "--out", tmp_path / "a.csv"]
    assert main([str(a) for a in args + ["--noise-from-data"]]) == 0
    err = capsys.readouterr().err
    assert "s1: noise" in err and "times the layout's" in err and "no sensor fault detected" in err


#: Mistakes a rig is assembled with, applied to sensor s3's readings: (name, what the message says).
MISTAKES = {
    "swap": (lambda c: c[:, ::-1], "dx and dy are swapped"),
    "flip_x": (lambda c: c * [-1, 1], "dx has the wrong sign"),
    "turn_90": (lambda c: np.stack([-c[:, 1], c[:, 0]], -1), "turned by -90 deg"),
    "turn_180": (lambda c: -c, "turned by 180 deg"),
    "mirror": (lambda c: -c[:, ::-1], "swapped and both have the wrong sign"),
    "cpi": (lambda c: 2 * c, "reads 2 times"),
}


@pytest.mark.parametrize("reference", [False, True])
@pytest.mark.parametrize("mistake", sorted(MISTAKES))
def test_gross_mounting_mistakes_are_named_with_the_fix(mistake, reference):
    # A swapped or sign-flipped sensor made calibrate print 117.8 and 66.4 deg and write them.
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    sim = osp.simulate(design, truth_layout=built, duration_s=10.0, seed=30)
    apply, words = MISTAKES[mistake]
    counts = sim.log.counts.copy()
    counts[:, 2] = apply(counts[:, 2])
    log = osp.Log(sim.t, counts, names=design.names)
    ref = (sim.t, sim.quat) if reference else None
    with pytest.raises(osp.InputError, match=rf"sensor s3: .*{words}") as info:
        osp.calibrate(log, design, reference=ref)
    assert "sensor s1" not in str(info.value) and "sensor s4" not in str(info.value)
    # What the message says to change makes the layout right: then it calibrates.
    from optosphere.calibration.mounting import detect_mounting_errors

    (m,) = detect_mounting_errors(log, design)
    x, y, cpm = design.x_axis.copy(), design.y_axis.copy(), design.counts_per_mm.copy()
    x[2], y[2] = m.x_axis, m.y_axis
    cpm[2] *= m.gain if mistake == "cpi" else 1.0
    fixed = osp.Layout(design.names, design.position_mm, x, y, cpm, noise_mm=design.noise_mm)
    res = osp.calibrate_report(log, fixed, reference=ref)
    others = np.r_[0:2, 3:8]
    z = (res.misalignment_deg[others] - PAPER_THETA_DEG[others]) / res.sigma_misalignment_deg[others]
    assert np.abs(z).max() < z_limit(7)
    assert abs(abs(res.misalignment_deg[2]) - PAPER_THETA_DEG[2]) < 0.05  # reflections turn the sign


def test_the_healthy_rig_is_not_accused():
    rng = np.random.default_rng(5)
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=rng.uniform(-8, 8, 8), scale=1 + rng.uniform(-0.05, 0.05, (8, 2)))
    from optosphere.calibration.mounting import detect_mounting_errors

    for seed in range(3):
        sim = osp.simulate(design, truth_layout=built, duration_s=5.0, seed=40 + seed, rounding=True)
        assert detect_mounting_errors(sim.log, sim.layout) == []


def test_layout_geometry_mistakes(tmp_path, capsys):
    good = osp.Layout.octant(radius_mm=50.0)
    r, x, y = good.position_mm.copy(), good.x_axis.copy(), good.y_axis.copy()
    with pytest.raises(osp.InputError, match=r"sensor s2: x_axis .* from the radius .* tangent"):
        x_bad = x.copy()
        x_bad[1] = r[1] / np.linalg.norm(r[1])
        y_bad = y.copy()
        y_bad[1] = np.cross(x_bad[1], x[1])
        osp.Layout(good.names, r, x_bad, y_bad, good.counts_per_mm)
    (tmp_path / "r.toml").write_text(good.to_toml().replace("radius_mm = 50.0", "radius_mm = 100.0"))
    with pytest.warns(UserWarning, match=r"radius_mm = 100 but sensor s1"):
        osp.Layout.from_toml(tmp_path / "r.toml")
    y_m = y.copy()
    y_m[4] = -y[4]  # z = x × y now points outward: a mirrored sensor (a warning: wiring may do that)
    osp.Layout(good.names, r, x, y_m, good.counts_per_mm).to_toml(tmp_path / "m.toml")
    with pytest.warns(UserWarning, match=r"m.toml: sensor s5: z = x_axis × y_axis points away .* mirrored"):
        osp.Layout.from_toml(tmp_path / "m.toml")
    # On the command line: exit 2, one line naming the file and the field.
    radial = [repr(float(v)) for v in (r[0] / np.linalg.norm(r[0]))]
    text = good.to_toml().replace(f"x_axis = [{', '.join(repr(float(v)) for v in x[0])}]",
                                  f"x_axis = [{', '.join(radial)}]", 1)
    assert text != good.to_toml()
    (tmp_path / "l.toml").write_text(text)
    sim = osp.simulate(good, duration_s=1.0, seed=1)
    sim.log.write_csv(tmp_path / "log.csv")
    status = main(["estimate", str(tmp_path / "log.csv"), "--layout", str(tmp_path / "l.toml"),
                   "--out", str(tmp_path / "a.csv"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "l.toml" in err[0] and "x_axis" in err[0]


def test_poor_excitation_is_explained_honestly():
    # A spin about z only: the full model's parameters are undetermined because the surface
    # under each sensor moved along one line, not because it "hardly moved".
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=PAPER_THETA_DEG)
    n, dt = 2000, 0.01
    phi = np.tile([0.0, 0.0, np.radians(10.0) * dt], (n, 1))
    rng = np.random.default_rng(3)
    counts = osp.simulation.readings_counts(built, phi) + rng.standard_normal((n, 8, 2)) * (
        built.noise_mm * built.counts_per_mm)[None, :, None]
    from optosphere.geometry.rotation import quat_chain

    t = (np.arange(n) + 1) * dt
    log = osp.Log(t, counts, names=design.names)
    res = osp.calibrate_report(log, design, reference=(t, quat_chain(quat_from_rotvec(phi))), model="full")
    assert res.unobservable and all("one line only" in m and "hardly moved" not in m for m in res.unobservable)
