"""Panel-code hydrodynamics (capytaine): hexapod_ros/core/hydro.py and io/hydro_file.py.

The contract (CONTRACT.md, the set-up YAML's ``hydrodynamics``): 6 x 6 blocks about motion_datum, rows/columns
``x y z roll pitch yaw``, linear interpolation between the given frequencies. The paper compares its wet tests with a
NEMOH prediction for the capped vertical cylinder with its top 17.5 cm below the free surface.

The physics checks use facts that do not come from the code under test: the 2-D added mass of a circle (rho pi r^2
per unit length, so about rho V for a long cylinder in sway/surge), the reciprocity (symmetry) of A and B, the
positive semi-definiteness of B (radiated power >= 0), the vanishing of radiation damping for a deeply submerged body
at low frequency, axisymmetry, and the rigid-body change of reference point A' = T^T A T (T written here). Meshes are
coarse (a few hundred panels) and frequencies few, so that the file runs in well under a minute.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.core import hydro as H
from hexapod_ros.io import hydro_file as HF
from hexapod_ros.io.setup import load_setup, parse_setup

RHO = 1000.0
COARSE = 0.045  # m, panel edge of the test meshes (a few hundred panels)

# the paper's cylinder
D_PAPER, L_PAPER = 0.2159, 0.6096


def skew(d):
    return np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])


def shift_rule(M, d):
    """A about Q = P + d from A about P (same axes): velocities u_P = u_Q + d x w, so A_Q = T^T A_P T."""
    T = np.eye(6)
    T[:3, 3:] = skew(np.asarray(d, dtype=float))
    return T.T @ M @ T


# ------------------------------------------------------------------------------------------ computed once
@pytest.fixture(scope="module")
def long_deep():
    """A long (L/D = 5) cylinder deep below the surface, infinite depth; datum at the top."""
    return H.vertical_cylinder(0.2, 1.0, top_depth=2.0, frequencies_hz=[0.02, 0.05, 0.5, 1.0], density=RHO,
                               panel_size=0.05)


@pytest.fixture(scope="module")
def paper_pair():
    """The paper's cylinder at 17.5 cm, 3 m tank, datum at the top and 0.3 m lower (same mesh)."""
    kw = dict(frequencies_hz=[0.4, 1.0, 2.35], density=RHO, water_depth=3.0, panel_size=COARSE)
    return (H.vertical_cylinder(D_PAPER, L_PAPER, 0.175, 0.0, **kw),
            H.vertical_cylinder(D_PAPER, L_PAPER, 0.175, 0.3, **kw))


# ------------------------------------------------------------------------------------------------ physics
def test_surge_added_mass_of_long_cylinder_near_displaced_mass(long_deep):
    """2-D strip theory: a circle's added mass is rho pi r^2 per unit length, so A_xx ~ rho V; the ends only lower
    it (3-D relief), and deep down the free surface hardly matters."""
    rho_v = RHO * math.pi * 0.1 ** 2 * 1.0
    for k in range(long_deep.frequencies_hz.size):
        ratio = long_deep.added_mass[k, 0, 0] / rho_v
        assert 0.75 < ratio < 1.02, (long_deep.frequencies_hz[k], ratio)
    # the axial (heave) added mass of a long body is far below the transverse one
    assert 0 < long_deep.added_mass[0, 2, 2] < 0.5 * long_deep.added_mass[0, 0, 0]


def test_paper_cylinder_surge_added_mass_near_displaced_mass(paper_pair):
    hd, _ = paper_pair
    rho_v = RHO * math.pi * (D_PAPER / 2) ** 2 * L_PAPER
    ratio = hd.added_mass[:, 0, 0] / rho_v
    assert np.all((ratio > 0.75) & (ratio < 1.05)), ratio
    assert hd.added_mass_inf is not None
    assert 0.75 < hd.added_mass_inf[0, 0] / rho_v < 1.05


@pytest.mark.parametrize("which", ["long_deep", "paper_top", "paper_low"])
def test_reciprocity_and_positive_damping(which, long_deep, paper_pair):
    hd = {"long_deep": long_deep, "paper_top": paper_pair[0], "paper_low": paper_pair[1]}[which]
    blocks = [*hd.added_mass, hd.added_mass_inf]
    for A in blocks:
        scale = np.abs(A).max()
        assert np.abs(A - A.T).max() < 2e-3 * scale
        # the fluid's kinetic energy is >= 0; spinning an axisymmetric body about its axis moves no fluid (yaw-yaw
        # = 0), every other motion does
        assert abs(A[5, 5]) < 1e-9 * scale
        assert np.all(np.linalg.eigvalsh(0.5 * (A + A.T)[:5, :5]) > 1e-3 * scale)
    for B in hd.damping:
        scale = max(np.abs(B).max(), 1e-12)
        assert np.abs(B - B.T).max() < 2e-3 * scale + 1e-9
        assert np.linalg.eigvalsh(0.5 * (B + B.T)).min() > -2e-3 * scale - 1e-9  # radiated power >= 0
        assert B[0, 0] > 0 and B[2, 2] > 0


def test_damping_vanishes_at_low_frequency_deep_down(long_deep):
    """Radiated waves of a body 2 m down decay like exp(-2 k h), k = w^2 / g: nothing is radiated at 0.02 Hz."""
    f = long_deep.frequencies_hz
    w = 2 * np.pi * f
    ratio = long_deep.damping[:, 0, 0] / (w * long_deep.added_mass[:, 0, 0])
    assert ratio[0] < 1e-4
    assert ratio[0] < ratio[1] < ratio[2]  # grows with frequency in this range
    assert np.abs(long_deep.damping[0]).max() < 1e-3 * w[0] * np.abs(long_deep.added_mass[0]).max()


def test_axisymmetry(paper_pair):
    for hd in paper_pair:
        for A in [*hd.added_mass, hd.added_mass_inf, *hd.damping]:
            scale = np.abs(A).max()
            assert A[0, 0] == pytest.approx(A[1, 1], rel=1e-6, abs=1e-9 * scale)  # surge = sway
            assert A[3, 3] == pytest.approx(A[4, 4], rel=1e-6, abs=1e-9 * scale)  # roll = pitch
            # x-pitch and y-roll couplings have opposite signs (a +pitch and a +roll swing the body to -x and +y)
            assert A[0, 4] == pytest.approx(-A[1, 3], rel=1e-6, abs=1e-9 * scale)
            # nothing couples x with y, z or yaw, nor heave with anything
            for i, j in [(0, 1), (0, 2), (0, 5), (2, 3), (2, 4), (2, 5), (3, 4), (0, 3), (1, 4)]:
                assert abs(A[i, j]) < 1e-6 * scale


def test_coupling_follows_the_rotation_centre(paper_pair):
    """The x-pitch coupling about the top: the body hangs below the datum, so +pitch swings it to -x and
    A[x, pitch] ~ -A_xx * L/2. About a point 0.3 m lower the matrices obey A' = T^T A T (same mesh, so tightly)."""
    top, low = paper_pair
    for k in range(top.frequencies_hz.size):
        A = top.added_mass[k]
        assert A[0, 4] < 0
        assert -A[0, 4] / A[0, 0] == pytest.approx(L_PAPER / 2, rel=0.3)
        d = [0.0, 0.0, -0.3]
        for got, want in ((low.added_mass[k], shift_rule(A, d)), (low.damping[k], shift_rule(top.damping[k], d))):
            assert np.abs(got - want).max() < 1e-6 * np.abs(want).max() + 1e-9
    np.testing.assert_allclose(low.added_mass_inf, shift_rule(top.added_mass_inf, [0, 0, -0.3]),
                               rtol=0, atol=1e-6 * np.abs(top.added_mass_inf).max())
    # the library's own rule agrees with the one written here
    moved = top.moved([0.01, -0.02, -0.3])
    for k in range(top.frequencies_hz.size):
        np.testing.assert_allclose(moved.added_mass[k], shift_rule(top.added_mass[k], [0.01, -0.02, -0.3]),
                                   atol=1e-12)


def test_added_mass_scales_with_density(paper_pair):
    hd = H.vertical_cylinder(D_PAPER, L_PAPER, 0.175, 0.0, frequencies_hz=[1.0], density=1025.0, water_depth=3.0,
                             panel_size=COARSE)
    base = paper_pair[0]
    np.testing.assert_allclose(hd.added_mass[0], base.added_mass[1] * 1.025, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(hd.damping[0], base.damping[1] * 1.025, rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------------------------------------ results
def _synthetic(F=3):
    f = np.array([0.5, 1.0, 2.0][:F])
    A = np.stack([np.full((6, 6), 10.0 * (k + 1)) for k in range(F)])
    B = np.stack([np.eye(6) * (k + 1) for k in range(F)])
    return H.Hydrodynamics(f, A, B, "synthetic", np.full((6, 6), 5.0))


def test_at_interpolates_linearly_and_holds_outside():
    hd = _synthetic()
    A, B = hd.at(0.75)
    assert A.shape == B.shape == (6, 6)
    np.testing.assert_allclose(A, 15.0)
    np.testing.assert_allclose(B, np.eye(6) * 1.5)
    A, _ = hd.at(1.5)
    np.testing.assert_allclose(A, 25.0)
    A, B = hd.at([[0.1, 0.5], [2.0, 9.0]])
    assert A.shape == (2, 2, 6, 6)
    np.testing.assert_allclose(A[:, :, 0, 0], [[10.0, 10.0], [30.0, 30.0]])
    np.testing.assert_allclose(B[1, 1], np.eye(6) * 3)
    one = H.Hydrodynamics([1.0], np.ones((1, 6, 6)), np.zeros((1, 6, 6)))
    np.testing.assert_allclose(one.at([0.2, 7.0])[0], 1.0)


def test_setup_dict_round_trip_through_parse_setup():
    hd = _synthetic()
    d = hd.to_setup_dict()
    assert isinstance(d["added_mass"], list) and isinstance(d["added_mass"][0][0][0], float)
    text = (config_dir() / "setup_dry_cylinder.yaml").read_text().replace("hydrodynamics: null", "")
    doc = yaml.safe_load(text)
    doc["hydrodynamics"] = d
    setup = parse_setup(yaml.safe_dump(doc, sort_keys=False))  # the contract's validation accepts it
    back = H.Hydrodynamics.from_setup_dict(setup.hydrodynamics)
    np.testing.assert_array_equal(back.frequencies_hz, hd.frequencies_hz)
    np.testing.assert_array_equal(back.added_mass, hd.added_mass)
    np.testing.assert_array_equal(back.damping, hd.damping)
    np.testing.assert_array_equal(back.added_mass_inf, hd.added_mass_inf)
    assert back.source == "synthetic"
    assert HF.from_setup(setup).source == "synthetic"


@pytest.mark.parametrize("key,edit", [
    ("added_mass", lambda d: d.update(added_mass=np.zeros((2, 6, 6)).tolist())),
    ("damping", lambda d: d.update(damping=np.zeros((3, 6, 5)).tolist())),
    ("frequencies_hz", lambda d: d.pop("frequencies_hz")),
    ("frequencies_hz", lambda d: d.update(frequencies_hz=[1.0, 0.5, 2.0])),
    ("added_mass_inf", lambda d: d.update(added_mass_inf=[[1.0] * 6] * 5)),
    ("source", lambda d: d.update(source=3)),
])
def test_from_setup_dict_names_the_bad_key(key, edit):
    d = _synthetic().to_setup_dict()
    edit(d)
    with pytest.raises(ValueError, match=f"hydrodynamics.{key}"):
        H.Hydrodynamics.from_setup_dict(d)


def test_result_is_read_only():
    hd = _synthetic()
    with pytest.raises(ValueError):
        hd.added_mass[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        hd.source = "x"


# -------------------------------------------------------------------------------------------------- cache
def test_cache_second_call_loads(tmp_path, monkeypatch):
    kw = dict(frequencies_hz=[1.0], water_depth=None, panel_size=0.06, cache_dir=tmp_path)
    first = HF.cached_vertical_cylinder(D_PAPER, L_PAPER, 0.5, **kw)
    files = sorted(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz" and files[0].name.startswith("vertical_cylinder_")

    def boom(*a, **k):
        raise AssertionError("recomputed instead of loading the cache")

    monkeypatch.setattr(HF, "vertical_cylinder", boom)
    second = HF.cached_vertical_cylinder(D_PAPER, L_PAPER, 0.5, **kw)
    np.testing.assert_array_equal(second.added_mass, first.added_mass)
    np.testing.assert_array_equal(second.damping, first.damping)
    np.testing.assert_array_equal(second.added_mass_inf, first.added_mass_inf)
    assert second.source == first.source
    # any parameter change is another key: recomputed (here: refused by the patched solver)
    with pytest.raises(AssertionError, match="recomputed"):
        HF.cached_vertical_cylinder(D_PAPER, L_PAPER, 0.5, density=1025.0, **kw)
    # a corrupt file is recomputed, not trusted
    files[0].write_bytes(b"not an npz")
    with pytest.raises(AssertionError, match="recomputed"):
        HF.cached_vertical_cylinder(D_PAPER, L_PAPER, 0.5, **kw)
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXAPOD_CACHE", str(tmp_path))
    assert HF.default_hydro_cache_dir() == tmp_path / "hydro"
    monkeypatch.delenv("HEXAPOD_CACHE")
    assert HF.default_hydro_cache_dir() == Path.home() / ".cache" / "hexapod_ros" / "hydro"


def test_mesh_size_and_source(paper_pair):
    nr, nt, nz = H.cylinder_resolution(D_PAPER, L_PAPER, H.DEFAULT_PANEL_SIZE)
    assert 1000 <= (2 * nr + nz) * nt <= 2000  # the default mesh of the paper's cylinder: two disks and the side
    assert nt % 2 == 0
    nr, nt, nz = H.cylinder_resolution(D_PAPER, L_PAPER, COARSE)
    src = paper_pair[0].source
    assert f"{(2 * nr + nz) * nt} panels" in src and "capytaine" in src and "water depth 3 m" in src
    assert "top 0.175 m below the free surface" in src


# -------------------------------------------------------------------------------------- from the set-up
@pytest.fixture
def capture(monkeypatch):
    """Replace the cached solver by a recorder returning a trivial result."""
    calls = []

    def fake(diameter, length, top_depth, datum_below_top=0.0, **kw):
        calls.append(dict(diameter=diameter, length=length, top_depth=top_depth, datum_below_top=datum_below_top,
                          **kw))
        A = np.zeros((1, 6, 6))
        A[0, :3, :3] = np.eye(3)
        return H.Hydrodynamics([1.0], A, np.zeros((1, 6, 6)), "fake", np.zeros((6, 6)))

    monkeypatch.setattr(HF, "cached_vertical_cylinder", fake)
    return calls


def test_wet_setup_file(capture):
    setup = load_setup(config_dir() / "setup_wet_cylinder.yaml")
    assert setup.fluid["density"] == 1000.0 and setup.hydrodynamics is None
    assert setup.payload.mass == 16.67
    hd = HF.from_setup(setup)
    assert hd is not None and len(capture) == 1
    c = capture[0]
    assert c["top_depth"] == pytest.approx(0.175, abs=1e-9)  # the paper: 17.5 cm below the surface
    assert c["datum_below_top"] == pytest.approx(0.0, abs=1e-9)  # the cg is at the top
    assert c["diameter"] == D_PAPER and c["length"] == L_PAPER
    assert c["water_depth"] == 3.0 and c["density"] == 1000.0 and c["gravity"] == 9.80665


def test_dry_setup_has_no_prediction(capture):
    assert HF.from_setup(load_setup(config_dir() / "setup_dry_cylinder.yaml")) is None
    assert not capture


def _wet_doc():
    return yaml.safe_load((config_dir() / "setup_wet_cylinder.yaml").read_text())


def _from(doc):
    setup = parse_setup(yaml.safe_dump(doc, sort_keys=False))
    return HF.from_geometry(setup.extra["geometry"], setup)


def test_from_geometry_offsets_and_depth(capture):
    doc = _wet_doc()
    doc["motion_datum_in_platform"] = [0.02, 0.0, -0.475, 0, 0, 0]  # 10 cm below the top, 2 cm off the axis
    del doc["fluid"]["water_depth"]
    hd = _from(doc)
    assert capture[-1]["datum_below_top"] == pytest.approx(0.1)
    assert capture[-1]["water_depth"] is None  # no fluid.water_depth: infinite depth
    # the off-axis datum is handled by the rigid-body rule: A_Q = T^T A_P T with d = (0.02, 0, 0)
    A = np.zeros((6, 6))
    A[:3, :3] = np.eye(3)
    np.testing.assert_allclose(hd.added_mass[0], shift_rule(A, [0.02, 0.0, 0.0]), atol=1e-12)


@pytest.mark.parametrize("edit,key", [
    (lambda d: d["geometry"].update(kind="sphere"), "geometry.kind"),
    (lambda d: d["geometry"].pop("diameter"), "geometry.diameter"),
    (lambda d: d["geometry"].update(length=-1.0), "geometry.length"),
    (lambda d: d["geometry"].update(top_in_platform=[0, 0]), "geometry.top_in_platform"),
    (lambda d: d["geometry"].update(colour="red"), "geometry"),
    (lambda d: d["fluid"].update(free_surface_z_in_base=-1.5), "geometry.top_in_platform"),  # pierces the surface
    (lambda d: d["fluid"].update(water_depth=0.5), "fluid.water_depth"),  # deeper than the tank
    (lambda d: d["fluid"].update(water_depth="deep"), "fluid.water_depth"),
    (lambda d: d.update(platform_home_in_base=[0, 0, -1.0092, 0, 0, 0.1]), "platform_home_in_base"),
    (lambda d: d.update(motion_datum_in_platform=[0, 0, -0.375, 0.1, 0, 0]), "motion_datum_in_platform"),
])
def test_from_geometry_refuses(edit, key, capture):
    doc = _wet_doc()
    edit(doc)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        _from(doc)
    assert not capture


def test_dry_fluid_refused(capture):
    doc = _wet_doc()
    doc["fluid"] = None
    setup = parse_setup(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(ConfigError, match="fluid"):
        HF.from_geometry(setup.extra["geometry"], setup)
    assert HF.from_setup(setup) is None


@pytest.mark.parametrize("kw,key", [
    (dict(top_depth=-0.1), "top_depth"),
    (dict(water_depth=0.5), "water_depth"),
    (dict(diameter=0.0), "diameter"),
    (dict(frequencies_hz=[1.0, 0.5]), "frequencies_hz"),
    (dict(frequencies_hz=[0.0, 0.5]), "frequencies_hz"),
])
def test_vertical_cylinder_refuses(kw, key):
    args = dict(diameter=D_PAPER, length=L_PAPER, top_depth=0.175)
    args.update(kw)
    with pytest.raises(ValueError, match=key):
        H.vertical_cylinder(**args)
