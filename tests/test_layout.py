"""Layouts: the octant preset of docs/conventions.md §2, TOML round trip, validation with reasons."""

import math

import numpy as np
import pytest

import optosphere as osp
from optosphere.geometry.layout import OCTANT_SIGNS, default_axes


def test_octant_matches_spec_example():
    L = osp.Layout.octant()
    assert L.names == tuple(f"s{i}" for i in range(1, 9))
    np.testing.assert_allclose(L.position_mm[0], [57.735, 57.735, 57.735], atol=1e-3)
    np.testing.assert_allclose(L.x_axis[0], [-0.408248, -0.408248, 0.816497], atol=1e-6)
    np.testing.assert_allclose(L.y_axis[0], [-0.707107, 0.707107, 0.0], atol=1e-6)
    np.testing.assert_allclose(L.counts_per_mm, 10000 / 25.4)
    np.testing.assert_allclose(np.sign(L.position_mm), OCTANT_SIGNS)
    np.testing.assert_allclose(np.linalg.norm(L.position_mm, axis=1), 100.0)
    # Optical axis towards the centre, right-handed sensor frame.
    np.testing.assert_allclose(L.z_axis, -L.position_mm / 100.0, atol=1e-15)


def test_default_axes_near_the_z_axis_use_e_x():
    r = np.array([[0.0, 0.0, 50.0], [0.0, 50 * math.sin(math.radians(4)), 50 * math.cos(math.radians(4))],
                  [0.0, 0.0, -50.0]])
    x, y = default_axes(r)
    for i in range(3):
        expected_y = np.cross([1.0, 0, 0], r[i])
        np.testing.assert_allclose(y[i], expected_y / np.linalg.norm(expected_y), atol=1e-15)
        np.testing.assert_allclose(np.cross(x[i], y[i]), -r[i] / np.linalg.norm(r[i]), atol=1e-15)


def irregular_layout(seed, n=6):
    rng = np.random.default_rng(seed)
    r = rng.standard_normal((n, 3))
    r *= rng.uniform(40, 120, (n, 1)) / np.linalg.norm(r, axis=1, keepdims=True)
    # Arbitrary (not the default) orthonormal axes, turned about the optical axis.
    x0, y0 = default_axes(r)
    ang = rng.uniform(0, 2 * np.pi, n)[:, None]
    x = np.cos(ang) * x0 + np.sin(ang) * y0
    y = -np.sin(ang) * x0 + np.cos(ang) * y0
    return osp.Layout([f"p{i}" for i in range(n)], r, x, y, rng.uniform(100, 800, n),
                      noise_mm=rng.uniform(0.0005, 0.002, n), misalignment_deg=rng.uniform(-5, 5, n),
                      scale=rng.uniform(0.95, 1.05, (n, 2)), name="irregular")


def test_toml_round_trip(tmp_path):
    for L in (osp.Layout.octant(radius_mm=42.0, cpi=1600), irregular_layout(3)):
        path = tmp_path / "l.toml"
        L.to_toml(path)
        back = osp.Layout.from_toml(path)
        assert back.equals(L, atol=0.0)
        assert back.name == L.name and back.radius_mm == L.radius_mm


def test_toml_optional_fields_and_unnormalised_axes(tmp_path):
    p = tmp_path / "l.toml"
    lines = []
    for i, (s, r) in enumerate(zip(osp.Layout.octant().names, osp.Layout.octant().position_mm)):
        x, y = default_axes(r[None])
        lines += ["[[sensor]]", f'name = "{s}"', f"position_mm = {r.tolist()}", f"x_axis = {(3 * x[0]).tolist()}",
                  f"y_axis = {(0.5 * y[0]).tolist()}", "counts_per_mm = 400"]
    p.write_text("\n".join(lines))
    L = osp.Layout.from_toml(p)
    np.testing.assert_allclose(np.linalg.norm(L.x_axis, axis=1), 1.0)
    np.testing.assert_allclose(L.misalignment_deg, 0.0)
    np.testing.assert_allclose(L.scale, 1.0)
    # No noise_mm: a whole-count sensor that carries its remainder, no further noise; one
    # reading's rounding noise is the difference of two rounding errors, 1/6 count^2.
    assert L.rounding.all() and np.all(L.noise_mm == 0.0)
    np.testing.assert_allclose(L.reading_sigma_mm, 1 / (400 * math.sqrt(6)))


def write_octant_with(tmp_path, edit):
    text = osp.Layout.octant().to_toml()
    p = tmp_path / "bad.toml"
    p.write_text(edit(text))
    return p


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda t: t.replace('name = "s2"', 'name = "s1"'), ["s1", "twice"]),
        (lambda t: t.replace('name = "s2"', 'name = "s 2"'), ["s 2", "letters"]),
        (lambda t: t.replace("y_axis = [-0.7071067811865476, 0.7071067811865476, 0.0]", "y_axis = [0.0, 0.7, 0.7]"),
         ["s1", "orthogonal"]),
        (lambda t: t.replace("counts_per_mm = 393.7007874015748", "counts_per_mm = 0", 1), ["s1", "positive"]),
        (lambda t: t.replace("noise_mm = 0.0009", "noise_mm = -1", 1), ["noise_mm", "positive"]),
        (lambda t: t.replace("scale = [1.0, 1.0]", "scale = [1.0]", 1), ["scale", "2 numbers"]),
        (lambda t: t.replace("counts_per_mm = 393.7007874015748", 'counts_per_mm = "fast"', 1), ["counts_per_mm", "number"]),
        (lambda t: t.replace("x_axis = ", "x_axs = ", 1), ["x_axs", "unknown"]),
        (lambda t: t.replace("position_mm = [57.73502691896258, 57.73502691896258, 57.73502691896258]\n", "", 1),
         ["position_mm", "missing"]),
        (lambda t: t + "\n[[sensor]\n", ["TOML"]),
        (lambda t: t.replace("radius_mm", "radius", 1), ["radius", "unknown"]),
    ],
)
def test_bad_layout_files_name_the_fault(tmp_path, edit, words):
    p = write_octant_with(tmp_path, edit)
    with pytest.raises(osp.InputError) as exc:
        osp.Layout.from_toml(p)
    msg = str(exc.value)
    assert str(p) in msg and "\n" not in msg
    for w in words:
        assert w in msg


def test_missing_layout_file(tmp_path):
    with pytest.raises(osp.InputError, match="no such layout file"):
        osp.Layout.from_toml(tmp_path / "nope.toml")


def test_unobservable_layouts_are_refused_with_the_axis():
    # Sensors only at the poles cannot see a turn about z: their points do not move.
    with pytest.raises(osp.InputError, match=r"cannot see rotations about the axis \[0.000, 0.000, 1.000\]"):
        osp.Layout.from_positions([[0, 0, 50.0], [0, 0, -50.0]])
    # A single sensor sees only two axes.
    with pytest.raises(osp.InputError, match="cannot see"):
        osp.Layout.from_positions([[50.0, 0, 0]])
    # Nearly at the poles: z is seen, but hundreds of times worse than x and y.
    a = math.radians(0.2)
    with pytest.raises(osp.InputError, match="barely sees"):
        osp.Layout.from_positions([[50 * math.sin(a), 0, 50 * math.cos(a)], [0, -50 * math.sin(a), -50 * math.cos(a)]])
    # Two sensors 90 degrees apart on the equator see everything.
    osp.Layout.from_positions([[50.0, 0, 0], [0, 50.0, 0]])


def test_sensitivity_is_papers_eq5():
    L = irregular_layout(5)
    phi = np.array([0.01, -0.02, 0.005])
    H = L.sensitivity_mm()
    for i in range(L.n_sensors):
        d = np.cross(phi, L.position_mm[i])  # surface displacement in C
        m = -np.array([L.x_axis[i] @ d, L.y_axis[i] @ d])  # paper eq. 2: opposite sign
        np.testing.assert_allclose(H[i] @ phi, m, atol=1e-15)
