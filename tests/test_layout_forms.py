"""Layouts as people write them (docs/conventions.md §3.1): cpi, position-only sensors with the
standard axes (and a designed spin), one meaning of radius, messages that say what to fix."""

import warnings

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main

TRACKBALL = """\
name = "trackball-4"
radius_mm = 25.0

[[sensor]]
name = "east"
position_mm = [25.0, 0.0, 0.0]
cpi = 1600

[[sensor]]
name = "north"
position_mm = [0.0, 25.0, 0.0]
cpi = 1600
spin_deg = 30.0

[[sensor]]
name = "top"
position_mm = [0.0, 0.0, 25.0]
cpi = 1600

[[sensor]]
name = "back"
position_mm = [-14.434, -14.434, -14.434]
cpi = 1600
noise_mm = 0.01
"""


def test_cpi_and_position_only_sensors_get_the_standard_axes_and_round_trip(tmp_path):
    (tmp_path / "tb.toml").write_text(TRACKBALL)
    lay = osp.Layout.from_toml(tmp_path / "tb.toml")
    r = np.array([[25.0, 0, 0], [0, 25.0, 0], [0, 0, 25.0], [-14.434, -14.434, -14.434]])
    api = osp.Layout.from_positions(r, names=["east", "north", "top", "back"], cpi=1600,
                                    spin_deg=[0.0, 30.0, 0.0, 0.0])
    np.testing.assert_allclose(lay.counts_per_mm, 1600 / 25.4, rtol=1e-15)
    for name in ("east", "top", "back"):  # no spin: exactly Layout.from_positions' axes
        i = lay.index(name)
        np.testing.assert_allclose(lay.x_axis[i], api.x_axis[i], atol=1e-15)
        np.testing.assert_allclose(lay.y_axis[i], api.y_axis[i], atol=1e-15)
    # The standard axes (§2), written out: z towards the centre, y = e_z x r (e_x near the z axis).
    i = lay.index("east")
    np.testing.assert_allclose(lay.y_axis[i], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(np.cross(lay.x_axis[i], lay.y_axis[i]), [-1, 0, 0], atol=1e-15)
    # spin_deg = 30 turns x towards y about the optical axis, which stays put.
    i = lay.index("north")
    from optosphere.geometry.layout import default_axes

    x0, y0 = (a[0] for a in default_axes(r[1:2]))
    assert np.dot(lay.x_axis[i], x0) == pytest.approx(np.cos(np.radians(30)), abs=1e-14)
    assert np.dot(lay.x_axis[i], y0) == pytest.approx(np.sin(np.radians(30)), abs=1e-14)
    np.testing.assert_allclose(np.cross(lay.x_axis[i], lay.y_axis[i]), [0, -1, 0], atol=1e-14)
    np.testing.assert_allclose(api.x_axis, lay.x_axis, atol=1e-15)  # spin_deg: the same in the API
    np.testing.assert_allclose(api.y_axis, lay.y_axis, atol=1e-15)
    # Written out (explicit axes and counts_per_mm) and read back: the same instrument.
    lay.to_toml(tmp_path / "out.toml")
    assert osp.Layout.from_toml(tmp_path / "out.toml").equals(lay, atol=1e-15)


@pytest.mark.parametrize("edit, words", [
    (("cpi = 1600\nspin_deg", "counts_per_m = 62.99\nspin_deg"), ["line 12", "'counts_per_m'", "did you mean 'counts_per_mm'"]),
    (("noise_mm = 0.01", "nosie_mm = 0.01"), ["line 24", "did you mean 'noise_mm'"]),
    (('radius_mm = 25.0', 'raduis_mm = 25.0'), ["line 2", "did you mean 'radius_mm'"]),
    (("cpi = 1600\nspin_deg", "cpi = 1600\ncounts_per_mm = 63\nspin_deg"), ["both counts_per_mm and cpi"]),
    (("position_mm = [0.0, 0.0, 25.0]\ncpi = 1600", "position_mm = [0.0, 0.0, 25.0]"), ["top", "cpi"]),
    (("position_mm = [25.0, 0.0, 0.0]", "position_mm = [25.0, 0.0, 0.0]\nx_axis = [0, 0, 1]"), ["x_axis without y_axis"]),
])
def test_layout_messages_say_what_to_fix(tmp_path, capsys, edit, words):
    text = TRACKBALL.replace(*edit, 1)
    assert text != TRACKBALL
    (tmp_path / "L.toml").write_text(text)
    with pytest.raises(osp.InputError) as exc:
        osp.Layout.from_toml(tmp_path / "L.toml")
    for w in words:
        assert w in str(exc.value), str(exc.value)
    # The same one line from the command line, exit 2.
    osp.simulate(osp.Layout.octant(), duration_s=0.1).log.write_csv(tmp_path / "log.csv")
    assert main(["estimate", str(tmp_path / "log.csv"), "--layout", str(tmp_path / "L.toml"), "-o",
                 str(tmp_path / "a.csv")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and words[0] in err


def test_radius_means_the_distance_to_the_observed_points(tmp_path):
    (tmp_path / "ok.toml").write_text(TRACKBALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        osp.Layout.from_toml(tmp_path / "ok.toml")  # radius_mm = |position_mm|: nothing to say
    (tmp_path / "diameter.toml").write_text(TRACKBALL.replace("radius_mm = 25.0", "radius_mm = 50.0"))
    with pytest.warns(UserWarning, match=r"radius_mm = 50 .* \|position_mm\| = 25 mm \(a diameter\?"):
        osp.Layout.from_toml(tmp_path / "diameter.toml")


def test_the_shipped_layouts_use_one_meaning_of_radius():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lay = osp.Layout.from_toml(root / "examples" / "logs" / "trackball-layout.toml")
    np.testing.assert_allclose(np.linalg.norm(lay.position_mm, axis=1), lay.radius_mm, rtol=1e-3)
