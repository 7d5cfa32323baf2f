"""Tests of the yoke clearance table (paper, Joint Kinematics / figure 3): hexapod_ros/core/clearance/ and io/clearance_file.py.

The tables here use coarse grids (1 and 2 degrees, and 0.5 degree once) so that the whole file runs in seconds; the
paper's 0.1 degree table is exercised by bench/bench_clearance_table.py.
"""
from __future__ import annotations

import math
import os

import fcl
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexapod_ros.core import clearance as C
from hexapod_ros.io import clearance_file as CF

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def geom():
    return C.YokeGeometry.from_mapping(C.DEFAULT_YOKE)


@pytest.fixture(scope="module")
def table1(geom):
    """1 degree table (91 x 91 nodes)."""
    return C.build_table(geom, step_deg=1.0, progress=False)


@pytest.fixture(scope="module")
def random_angles():
    rng = np.random.default_rng(20240613)
    return rng.uniform(0.0, 90.0, size=(250, 2)) * DEG


@pytest.fixture(scope="module")
def direct_at_random(geom, random_angles):
    return C.clearance_direct(geom, random_angles[:, 0], random_angles[:, 1])


# --------------------------------------------------------------------------------------------- (1) accuracy
def test_nodes_are_the_fcl_result(geom, table1):
    """Every node checked is the direct FCL distance of that pose, on both halves of the (mirrored) grid."""
    rng = np.random.default_rng(7)
    idx = rng.integers(0, table1.values.shape[0], size=(150, 2))
    direct = C.clearance_direct(geom, idx[:, 0] * table1.step_rad, idx[:, 1] * table1.step_rad)
    np.testing.assert_allclose(table1.values[idx[:, 0], idx[:, 1]], direct, rtol=0, atol=1e-12)
    # and the look-up reproduces the nodes
    np.testing.assert_allclose(table1.lookup(idx[:, 0] * table1.step_rad, idx[:, 1] * table1.step_rad),
                               table1.values[idx[:, 0], idx[:, 1]], rtol=0, atol=1e-12)


def test_half_grid_build_equals_full_build(geom):
    half = C.build_table(geom, step_deg=2.0, progress=False)
    full = C.build_table(geom, step_deg=2.0, progress=False, use_symmetry=False)
    np.testing.assert_allclose(half.values, full.values, rtol=0, atol=1e-12)
    assert half.fcl_calls < full.fcl_calls


def _max_node_step(table):
    v = table.values
    return max(np.abs(np.diff(v, axis=0)).max(), np.abs(np.diff(v, axis=1)).max())


def test_interpolation_error_within_the_bounds(table1, random_angles, direct_at_random):
    """Bilinear look-up at 1 degree vs direct FCL at 250 random poses in 0..90 degrees.

    Bounds:
    - proved (ClearanceTable.error_bound): the clearance is Lipschitz with constant r_max (largest distance of a yoke
      point from the cross centre, 59.4 mm) in each angle, so the interpolation errs by at most r_max h = 1.04 mm
      at h = 1 degree;
    - data-driven: no error may exceed the largest difference between neighbouring nodes of the table (0.36 mm here):
      the clearance cannot stray further from its bilinear patch than it changes across a cell;
    - second order, on average: where the clearance is smooth its second derivatives are about r_max (points turning
      on circles), so the bilinear error is at most about h^2 (|c_aa| + |c_bb|) / 8 = r_max h^2 / 4 = 4.5 micrometres;
      larger errors occur only on the few cells where the nearest pair of features changes or contact begins
      (kinks), so the mean error must stay below that figure.
    """
    err = np.abs(table1.lookup(random_angles[:, 0], random_angles[:, 1]) - direct_at_random)
    bound = table1.error_bound()
    assert 0.9e-3 < bound < 1.1e-3
    assert err.max() <= bound
    assert err.max() <= _max_node_step(table1)
    r_max = bound / table1.step_rad
    assert err.mean() < r_max * table1.step_rad ** 2 / 4


def test_finer_table_is_more_accurate(geom, table1, random_angles, direct_at_random):
    fine = C.build_table(geom, step_deg=0.5, progress=False)
    err_coarse = np.abs(table1.lookup(random_angles[:, 0], random_angles[:, 1]) - direct_at_random)
    err_fine = np.abs(fine.lookup(random_angles[:, 0], random_angles[:, 1]) - direct_at_random)
    assert err_fine.max() <= fine.error_bound()
    assert err_fine.max() < err_coarse.max()
    assert err_fine.mean() < 0.5 * err_coarse.mean()  # bilinear: error ~ h^2 where the clearance is smooth


@settings(max_examples=200, deadline=None)
@given(a=st.floats(0.0, 90.0), b=st.floats(0.0, 90.0))
def test_lookup_is_a_mean_of_the_cell_corners(table1, a, b):
    i, j = min(int(a), 89), min(int(b), 89)
    corners = table1.values[i:i + 2, j:j + 2]
    v = float(table1.lookup(a * DEG, b * DEG))
    assert corners.min() - 1e-15 <= v <= corners.max() + 1e-15


# --------------------------------------------------------------------------------------------- (2) symmetry
def test_sign_symmetry_direct(geom, random_angles, direct_at_random):
    a, b = random_angles[:60, 0], random_angles[:60, 1]
    ref = direct_at_random[:60]
    for sa, sb in ((-1, 1), (1, -1), (-1, -1)):
        np.testing.assert_allclose(C.clearance_direct(geom, sa * a, sb * b), ref, rtol=0, atol=1e-12)
    # and the two angles can be swapped (the same yokes on both sides)
    np.testing.assert_allclose(C.clearance_direct(geom, b, a), ref, rtol=0, atol=1e-12)


def test_sign_symmetry_lookup(table1, random_angles):
    a, b = random_angles[:, 0], random_angles[:, 1]
    ref = table1.lookup(a, b)
    for sa, sb in ((-1, 1), (1, -1), (-1, -1)):
        np.testing.assert_array_equal(table1.lookup(sa * a, sb * b), ref)
    np.testing.assert_allclose(table1.values, table1.values.T, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------- (3) the landscape
def test_clearance_at_zero_is_the_arm_gap(geom):
    """At zero angles the nearest features are the edges of neighbouring arms: (gap - arm_width) / sqrt 2."""
    expected = (geom.gap - geom.arm_width) / math.sqrt(2.0)
    assert C.clearance_direct(geom, 0.0, 0.0) == pytest.approx(expected, abs=1e-9)


def test_large_clearance_at_small_angles_and_contact_at_large(geom, table1):
    ang = np.arange(table1.values.shape[0]) * table1.step_deg
    within40 = np.maximum.outer(ang, ang) <= 40.0 + 1e-9
    assert table1.values[within40].min() > 5e-3
    contact = table1.values <= 0.0
    assert contact.any()
    first = np.maximum.outer(ang, ang)[contact].min()
    assert 50.0 <= first <= 80.0
    # direct FCL: contact (penetration reported as exactly 0.0, never negative) at 60/60 degrees
    assert C.clearance_direct(geom, 60 * DEG, 60 * DEG) == 0.0
    assert C.clearance_direct(geom, 90 * DEG, -90 * DEG) == 0.0
    assert C.clearance_direct(geom, 10 * DEG, 20 * DEG) > 5e-3
    assert float(table1.lookup(60 * DEG, -60 * DEG)) == 0.0
    assert (table1.values >= 0.0).all()


def test_clearance_direct_shapes_and_nan(geom):
    assert isinstance(C.clearance_direct(geom, 0.1, 0.2), float)
    out = C.clearance_direct(geom, np.zeros((2, 3)), 0.3)
    assert out.shape == (2, 3)
    assert np.isnan(C.clearance_direct(geom, np.nan, 0.0))


# --------------------------------------------------------------------------------------------- (4) cache
def test_load_or_build_caches(tmp_path, geom):
    t1 = CF.load_or_build(geom, step_deg=2.0, cache_dir=tmp_path, progress=False)
    assert t1.built
    assert t1.path is not None and t1.path.is_file()
    assert t1.path.parent == tmp_path and t1.key in t1.path.name
    mtime = t1.path.stat().st_mtime_ns
    t2 = CF.load_or_build(geom, step_deg=2.0, cache_dir=tmp_path, progress=False)
    assert not t2.built
    np.testing.assert_array_equal(t2.values, t1.values)
    assert t2.key == t1.key and t2.step_rad == t1.step_rad
    assert t2.path.stat().st_mtime_ns == mtime  # not rewritten
    assert [p.name for p in tmp_path.iterdir()] == [t1.path.name]  # no temporary files left behind
    # the loaded table interpolates like the built one
    a = np.linspace(0, 1.6, 50)
    np.testing.assert_array_equal(t2.lookup(a, a[::-1]), t1.lookup(a, a[::-1]))


def test_keys(geom):
    other = C.YokeGeometry.from_mapping({"pin_height": 0.036})
    assert other.key(2.0) != geom.key(2.0)
    assert geom.key(1.0) != geom.key(2.0)  # the grid is part of the key
    assert len(geom.key()) == 16 and int(geom.key(), 16) >= 0
    # equal dimensions from another source (e.g. YAML floats) give the same key
    same = C.YokeGeometry.from_mapping({k: (float(v) if not isinstance(v, float) else v)
                                        for k, v in C.DEFAULT_YOKE.items()})
    assert same.key(0.1) == geom.key(0.1)
    assert C.YokeGeometry().key(0.1) == geom.key(0.1)


def test_different_geometry_gets_its_own_file(tmp_path, geom):
    t1 = CF.load_or_build(geom, step_deg=3.0, cache_dir=tmp_path, progress=False)
    other = C.YokeGeometry.from_mapping({"pin_height": 0.036})
    t2 = CF.load_or_build(other, step_deg=3.0, cache_dir=tmp_path, progress=False)
    assert t2.built and t2.path != t1.path and t2.key != t1.key
    assert not np.array_equal(t1.values, t2.values)


def test_unwritable_cache_still_gives_a_table(tmp_path, geom):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder should be")  # unwritable even for root
    with pytest.warns(RuntimeWarning, match="not cached"):
        t = CF.load_or_build(geom, step_deg=3.0, cache_dir=blocker, progress=False)
    assert t.built and t.path is None
    assert t.values.shape == (31, 31)


def test_cache_dir_from_environment(tmp_path, monkeypatch, geom):
    monkeypatch.setenv("HEXAPOD_CACHE", str(tmp_path / "envcache"))
    assert CF.default_cache_dir() == tmp_path / "envcache"
    t = CF.load_or_build(geom, step_deg=3.0, progress=False)
    assert t.path.parent == tmp_path / "envcache"
    monkeypatch.delenv("HEXAPOD_CACHE")
    assert CF.default_cache_dir() == CF.Path.home() / ".cache" / "hexapod_ros"


def test_stale_or_broken_cache_file_is_rebuilt(tmp_path, geom):
    t1 = CF.load_or_build(geom, step_deg=3.0, cache_dir=tmp_path, progress=False)
    # a table for another geometry saved under this key's name: the stored key does not match
    other = C.build_table({"pin_height": 0.036}, step_deg=3.0, progress=False)
    CF.save_table(other, t1.path)
    with pytest.raises(ValueError, match="does not match"):
        CF.load_table(t1.path, expected_key=t1.key)
    t2 = CF.load_or_build(geom, step_deg=3.0, cache_dir=tmp_path, progress=False)
    assert t2.built
    np.testing.assert_array_equal(t2.values, t1.values)
    # a truncated file
    t1.path.write_bytes(t1.path.read_bytes()[:100])
    with pytest.raises(ValueError, match="not a clearance table"):
        CF.load_table(t1.path)
    t3 = CF.load_or_build(geom, step_deg=3.0, cache_dir=tmp_path, progress=False)
    assert t3.built
    assert not CF.load_or_build(geom, step_deg=3.0, cache_dir=tmp_path, progress=False).built


def test_tampered_file_is_refused(tmp_path, geom):
    t = C.build_table(geom, step_deg=3.0, progress=False)
    path = CF.save_table(t, tmp_path / "t.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["step_deg"] = np.float64(1.0)  # the stored key no longer matches the stored grid
    np.savez(path, **data)
    with pytest.raises(ValueError, match="does not match"):
        CF.load_table(path)


# --------------------------------------------------------------------------------------------- (5) validation
@pytest.mark.parametrize("key, value", [
    ("gap", -0.01),
    ("gap", 0.07),  # not smaller than the rod diameter
    ("arm_width", "wide"),
    ("pin_height", float("nan")),
    ("rod_diameter", float("inf")),
    ("base_thickness", 0.0),
    ("arm_thickness", 0.02),  # the arms would stick out of the rod
    ("arm_width", 0.045),  # wider than the gap
    ("pin_height", 0.010),  # arm tips would touch the other floor at zero
    ("chamfer", -0.001),
    ("chamfer", 0.02),
    ("n_sides", 7),
    ("n_sides", 20.5),
    ("n_sides", float("nan")),
    ("tip_segments", float("inf")),
    ("tip_segments", True),
    ("no_such_dimension", 1.0),
])
def test_validation_names_the_key(key, value):
    with pytest.raises(ValueError) as exc:
        C.YokeGeometry.from_mapping({key: value}, where="config/hexapod.yaml: hexapod.yoke")
    msg = str(exc.value)
    assert msg.startswith("config/hexapod.yaml: hexapod.yoke: ")
    assert f": {key}: " in msg


def test_validation_on_construction_and_types():
    with pytest.raises(ValueError, match="gap"):
        C.YokeGeometry(gap=0.1)
    g = C.YokeGeometry.from_mapping({"n_sides": 24.0, "rod_diameter": 0.0635})  # YAML may give floats
    assert g.n_sides == 24 and isinstance(g.n_sides, int)
    assert C.YokeGeometry.from_mapping(None) == C.YokeGeometry()
    with pytest.raises(ValueError, match="mapping"):
        C.YokeGeometry.from_mapping([1, 2])


@pytest.mark.parametrize("step", [0.0, -1.0, 0.7, float("nan")])
def test_bad_grid_step(step, geom):
    with pytest.raises(ValueError, match="step_deg"):
        C.build_table(geom, step_deg=step, progress=False)


# --------------------------------------------------------------------------------------------- (6) shapes
def test_lookup_keeps_shapes(table1):
    rng = np.random.default_rng(3)
    a = rng.uniform(-1.6, 1.6, size=(40, 12))
    b = rng.uniform(-1.6, 1.6, size=(40, 12))
    out = table1.lookup(a, b)
    assert out.shape == (40, 12) and out.dtype == np.float64
    np.testing.assert_array_equal(out.ravel(), table1.lookup(a.ravel(), b.ravel()))
    assert table1.lookup(a.reshape(4, 10, 12), b.reshape(4, 10, 12)).shape == (4, 10, 12)
    assert table1.lookup(0.3, 0.2).shape == ()
    assert table1.lookup(a[:, :1], b[:1, :]).shape == (40, 12)  # broadcasting
    assert table1.lookup(np.empty((0, 12)), np.empty((0, 12))).shape == (0, 12)
    assert table1(a, b).shape == (40, 12)
    # beyond 90 degrees: clamped to the edge; NaN in, NaN out
    assert float(table1.lookup(2.5, 0.3)) == float(table1.lookup(math.pi / 2, 0.3))
    assert float(table1.lookup(-np.inf, 0.3)) == float(table1.lookup(math.pi / 2, 0.3))
    res = table1.lookup(np.array([np.nan, 0.1]), np.array([0.1, np.nan]))
    assert np.isnan(res).all()
    # long inputs go through several chunks
    n = 3 * table1._CHUNK + 5
    a = np.linspace(0, 1.5, n)
    ref = np.array([float(table1.lookup(x, 1.5 - x)) for x in a[:: 997]])
    np.testing.assert_allclose(table1.lookup(a, 1.5 - a)[:: 997], ref, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------------------------- mesh, frames
def test_mesh_is_small_closed_and_inside_the_rod(geom):
    verts, tris = C.yoke_mesh(geom)
    assert verts.shape[1] == 3 and tris.shape[1] == 3
    assert 20 <= len(tris) <= 250
    assert tris.min() >= 0 and tris.max() < len(verts)
    for v, t in C.yoke_parts(geom):  # each piece is a closed surface: every edge in exactly two triangles
        edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert (counts == 2).all()
    r_poly = geom.rod_diameter / 2 / math.cos(math.pi / geom.n_sides)
    assert np.hypot(verts[:, 0], verts[:, 1]).max() <= r_poly + 1e-12
    assert verts[:, 2].min() == pytest.approx(-(geom.pin_height + geom.base_thickness))


def test_moving_yoke_frame_follows_the_convention():
    a, b = 0.4, -0.25
    R = C.moving_yoke_rotation(a, b)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    v = np.array([0.0, math.cos(a), math.sin(a)])  # second axis: y turned by alpha about x
    np.testing.assert_allclose(R[:, 0], v, atol=1e-12)  # the moving yoke's pin axis
    actuator = np.array([math.sin(b), -math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)])
    np.testing.assert_allclose(R[:, 2], -actuator, atol=1e-12)  # its fork points back down the actuator
    np.testing.assert_allclose(C.moving_yoke_rotation(0, 0), [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-15)
    # the quaternions used with FCL are the same rotation
    q = C.moving_yoke_quaternions(a, b)
    np.testing.assert_allclose(fcl.Transform(q).getRotation(), R, atol=1e-12)


def test_table_save_load_roundtrip(tmp_path, table1):
    path = CF.save_table(table1, tmp_path / "sub" / "t.npz")
    t = CF.load_table(path, expected_key=table1.key)
    np.testing.assert_array_equal(t.values, table1.values)
    assert t.step_deg == table1.step_deg and t.geometry == table1.geometry and not t.built
    assert os.listdir(tmp_path / "sub") == ["t.npz"]
