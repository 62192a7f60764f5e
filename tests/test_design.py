"""Sensor placement (geometry/design.py, ``optosphere design``) and the closed-form predictor."""

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.estimation.monitor import redundancy
from optosphere.geometry.design import DesignConstraints, design_layout, layout_figures, zones_from_text
from optosphere.simulation import motion_moment


def test_design_unconstrained_is_at_least_as_good_as_the_octant():
    res = design_layout(8, 100.0, starts=4, seed=1)
    octant = layout_figures(osp.Layout.octant(100.0))
    assert res.feasible
    # tr Q >= 9 sigma^2 / (2 N R^2) for any N sensors on the sphere (tr of (2N/3 R^2/sigma^2 I)^-1),
    # reached by the octant: the design must reach it too, to rounding.
    assert res.trace_q_rad2 <= octant["trace_q_rad2"] * (1 + 1e-9)
    assert res.loo_ratio >= 0.5 - 1e-9
    assert redundancy(res.layout).can_isolate


def test_design_under_a_hemisphere_constraint_is_valid():
    cons = DesignConstraints(zones_from_text(hemisphere=["+z"]), min_spacing_deg=20.0)
    res = design_layout(8, 60.0, starts=4, seed=2, constraints=cons)
    lay = res.layout
    assert res.feasible
    assert np.all(lay.position_mm[:, 2] >= -1e-6 * 60.0)
    assert np.allclose(np.linalg.norm(lay.position_mm, axis=1), 60.0)
    assert res.min_spacing_deg >= 20.0 - 1e-4
    assert res.loo_ratio >= 0.5 - 1e-6
    assert redundancy(lay).can_isolate
    # Folding antipodal pairs into one hemisphere keeps sum u u^T, so the bound is still reachable.
    bound = layout_figures(osp.Layout.octant(60.0))["trace_q_rad2"]
    assert res.trace_q_rad2 <= bound * (1 + 1e-6)
    # Sensors look at the centre (the optimum orientation) with orthogonal axes.
    assert np.allclose(np.cross(lay.x_axis, lay.y_axis), -lay.position_mm / 60.0, atol=1e-9)


def test_design_cli_writes_a_layout_and_refuses_impossible_zones(tmp_path, capsys):
    out = tmp_path / "d.toml"
    assert main(["design", "--sensors", "6", "--radius", "50", "--band=-40:40", "--keep-out", "+x@25",
                 "--starts", "3", "--out", str(out), "--quiet"]) == 0
    lay = osp.Layout.from_toml(out)
    assert lay.n_sensors == 6
    u = lay.position_mm / 50.0
    assert np.all(np.abs(np.degrees(np.arcsin(u[:, 2]))) <= 40 + 1e-4)
    assert np.all(np.degrees(np.arccos(u[:, 0])) >= 25 - 1e-4)
    assert "octant" in capsys.readouterr().out
    # A band 10..20 deg with a keep-out cone of 85 deg about +z leaves nothing.
    assert main(["design", "--sensors", "6", "--radius", "50", "--band", "10:20", "--keep-out", "+z@85",
                 "--starts", "1", "--out", str(tmp_path / "x.toml"), "--quiet"]) == 2
    assert "no room" in capsys.readouterr().err


def test_predict_identification_matches_the_calibrations_information():
    """The closed form (expected information of the paper's motion) against the Cramer-Rao
    bound the calibrators compute from one realised run: they differ by the run's sampling of
    the motion, about sqrt(2/(5 n)) relative in a sum of n squared uniform steps (<< 5 %)."""
    design = osp.Layout.octant()
    built = design.with_errors(misalignment_deg=np.linspace(-2, 2, 8))
    sim = osp.simulate(design, truth_layout=built, duration_s=40.0, seed=3)
    p = osp.predict(built, duration_s=40.0, dt_s=0.02, motion_cov=motion_moment("paper", 0.02))
    ref = osp.calibrate(sim.log, design, reference=(sim.t, sim.quat), full_output=True)
    slf = osp.calibrate(sim.log, design, full_output=True)
    assert np.allclose(p.sigma_misalignment_ref_deg, ref.sigma_misalignment_deg, rtol=0.05)
    assert np.allclose(p.sigma_misalignment_self_deg, slf.sigma_misalignment_deg, rtol=0.05)
    assert np.all(p.sigma_misalignment_self_deg > p.sigma_misalignment_ref_deg)


def test_predict_attitude_closed_form():
    lay = osp.Layout.octant(100.0, noise_mm=0.0009)
    p = osp.predict(lay, duration_s=100.0, dt_s=0.02, t_s=[1.0, 100.0])
    # Octant: F = 16/3 R^2 / sigma^2 I, so the per-axis increment 1-sigma is sigma/R sqrt(3/16).
    per_sample = 0.0009 / 100.0 * np.sqrt(3.0 / 16.0)
    assert np.allclose(np.radians(p.sigma_axis_deg), per_sample * np.sqrt([50, 5000]), rtol=1e-12)
    assert np.allclose(p.sigma_axes_at_rest_deg, p.sigma_axis_deg[:, None], rtol=1e-12)
    assert p.arw_deg_per_sqrt_h == pytest.approx(np.degrees(per_sample * np.sqrt(50.0)) * 60.0, rel=1e-12)


def test_design_spin_deg_turns_the_axes_as_the_layout_key_and_roll_deg_is_its_old_name(tmp_path):
    """``--spin-deg`` turns every sensor's axes about its optical axis as ``spin_deg`` in a
    layout file does; ``--roll-deg`` (the old name) gives the same layout."""
    from optosphere.geometry.layout import spin_axes

    common = ["design", "--sensors", "6", "--radius", "50", "--starts", "1", "--quiet"]
    for flag, name in (("--spin-deg", "spin.toml"), ("--roll-deg", "roll.toml"), (None, "plain.toml")):
        extra = [flag, "30"] if flag else []
        assert main(common + extra + ["--out", str(tmp_path / name)]) == 0
    spin, roll, plain = (osp.Layout.from_toml(tmp_path / n) for n in ("spin.toml", "roll.toml", "plain.toml"))
    assert np.array_equal(spin.x_axis, roll.x_axis) and np.array_equal(spin.y_axis, roll.y_axis)
    x, y = spin_axes(plain.x_axis, plain.y_axis, 30.0)
    assert np.allclose(spin.x_axis, x, atol=1e-12) and np.allclose(spin.y_axis, y, atol=1e-12)
    assert not np.allclose(spin.x_axis, plain.x_axis, atol=1e-3)
