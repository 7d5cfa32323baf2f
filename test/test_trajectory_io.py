"""Trajectory and pose-sequence files (hexapod_ros/io/trajectory.py) and the set-up YAML (hexapod_ros/io/setup.py)."""
from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.setup import default_setup_text, load_setup, parse_setup
from hexapod_ros.io.trajectory import (PoseSequence, Trajectory, TrajectoryFileError, read_trajectory_file,
                                       write_csv)

DEG = math.pi / 180.0


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


# ---------------------------------------------------------------------------------------------- CSV
def test_csv_units_are_converted_to_si(tmp_path):
    p = _write(tmp_path, "traj.csv", """\
        # a comment line, then the header with units in brackets
        t [ms], x [mm], yaw [deg], z, roll [rad], pitch [deg], y [cm]
        0, 0, 0, 0, 0, 0, 0

        10, 5, 90, 0.25, 0.1, -45, 2
        # comments may come anywhere
        20.5, -1.5, 1, -0.125, 0, 180, -0.5
        """)
    tr = read_trajectory_file(p)
    assert isinstance(tr, Trajectory) and tr.source == str(p)
    np.testing.assert_allclose(tr.times, [0.0, 0.010, 0.0205], rtol=1e-15)
    expected = np.array([
        [0, 0, 0, 0, 0, 0],
        [0.005, 0.02, 0.25, 0.1, -math.pi / 4, math.pi / 2],
        [-0.0015, -0.005, -0.125, 0.0, math.pi, DEG],
    ])
    np.testing.assert_allclose(tr.poses, expected, rtol=1e-15, atol=1e-18)


def test_csv_missing_dofs_are_zero(tmp_path):
    p = _write(tmp_path, "surge.csv", "t [s],x [mm]\n0,0\n0.001,0.5\n0.002,1\n")
    tr = read_trajectory_file(p)
    assert tr.poses.shape == (3, 6)
    np.testing.assert_allclose(tr.poses[:, 0], [0, 0.0005, 0.001])
    assert not tr.poses[:, 1:].any()


@pytest.mark.parametrize("text, match", [
    ("t [s],x [furlong]\n0,0\n", r"column 'x': unknown unit 'furlong'"),
    ("t [min],x\n0,0\n", r"column 't': unknown unit 'min'"),
    ("t,roll [mm]\n0,0\n", r"column 'roll': unknown unit 'mm'"),
    ("t,surge\n0,0\n", r"unknown column 'surge'"),
    ("t,x,x [mm]\n0,0,0\n", r"column\(s\) x appear more than once"),
    ("x,y\n0,0\n", r"no 't' column"),
    ("t,x [mm\n0,0\n", r"a unit goes in brackets"),
    ("t,x\n0,0\n0.001,abc\n", r"line 3: 'abc' is not a number"),
    ("# header next\nt,x\n\n0,0\n0.001,\n", r"line 5: '' is not a number"),
    ("t,x\n0,0\n0.001,nan\n", r"line 3: NaN or infinite value"),
    ("t,x\n0,0\n0.001,inf\n", r"line 3: NaN or infinite value"),
    ("t,x,y\n0,0,0\n0.001,1\n", r"line 3: expected 3 values, got 2"),
    ("t,x\n0,0,0\n", r"line 2: expected 2 values, got 3"),
    ("", r"empty file"),
    ("# only a comment\n\n", r"empty file"),
    ("t,x\n", r"a header but no samples"),
])
def test_csv_errors(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(TrajectoryFileError, match=match) as e:
        read_trajectory_file(p)
    assert str(p) in str(e.value)  # the message names the file


def test_missing_file_and_unknown_suffix(tmp_path):
    with pytest.raises(TrajectoryFileError, match="no such file"):
        read_trajectory_file(tmp_path / "nope.csv")
    p = tmp_path / "traj.txt"
    p.write_text("t,x\n0,0\n")
    with pytest.raises(TrajectoryFileError, match=r"unknown trajectory format '\.txt'"):
        read_trajectory_file(p)


def test_write_csv_round_trip(tmp_path):
    t = np.arange(2001) / 1000.0
    rng = np.random.default_rng(4)
    P = rng.uniform(-1, 1, (t.size, 6)) * [0.3, 0.3, 0.2, 0.5, 0.5, 1.0]
    p = tmp_path / "out.csv"
    write_csv(p, t, P)
    header = p.read_text().splitlines()[0]
    assert header.replace(" ", "") == "t[s],x[m],y[m],z[m],roll[rad],pitch[rad],yaw[rad]"
    back = read_trajectory_file(p)
    np.testing.assert_allclose(back.times, t, rtol=0, atol=1e-12)  # k / 1000 is written exactly
    np.testing.assert_allclose(back.poses, P, rtol=1e-8, atol=1e-12)  # 9 significant digits


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(st.floats(-10, 10, allow_subnormal=False), min_size=6, max_size=6), min_size=1,
                max_size=20))
def test_write_csv_round_trip_property(tmp_path_factory, rows):
    P = np.array(rows)
    t = np.arange(P.shape[0]) * 0.01
    p = tmp_path_factory.mktemp("rt") / "rt.csv"
    write_csv(p, t, P)
    back = read_trajectory_file(p)
    np.testing.assert_allclose(back.times, t, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(back.poses, P, rtol=1e-8, atol=1e-300)


# ---------------------------------------------------------------------------------------------- NPZ
def test_npz_good(tmp_path):
    t = np.arange(5) / 100.0
    P = np.arange(30, dtype=float).reshape(5, 6) * 1e-3
    p = tmp_path / "traj.npz"
    np.savez(p, t=t, poses=P, extra=np.zeros(3))
    tr = read_trajectory_file(p)
    np.testing.assert_array_equal(tr.times, t)
    np.testing.assert_array_equal(tr.poses, P)


@pytest.mark.parametrize("arrays, match", [
    (dict(t=np.arange(3.0)), r"missing array\(s\) poses"),
    (dict(time=np.arange(3.0), poses=np.zeros((3, 6))), r"missing array\(s\) t"),
    (dict(t=np.arange(3.0), poses=np.zeros((3, 5))), r"expected t \(N,\) and poses \(N, 6\)"),
    (dict(t=np.arange(4.0), poses=np.zeros((3, 6))), r"expected t \(N,\) and poses \(N, 6\)"),
    (dict(t=np.arange(3.0)[:, None], poses=np.zeros((3, 6))), r"expected t \(N,\)"),
    (dict(t=np.array([0, np.nan, 2]), poses=np.zeros((3, 6))), r"NaN or infinite"),
    (dict(t=np.arange(3.0), poses=np.full((3, 6), np.inf)), r"NaN or infinite"),
])
def test_npz_bad(tmp_path, arrays, match):
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    with pytest.raises(TrajectoryFileError, match=match) as e:
        read_trajectory_file(p)
    assert str(p) in str(e.value)


def test_npz_not_an_archive_or_pickled(tmp_path):
    p = tmp_path / "garbage.npz"
    p.write_bytes(b"this is not a zip file at all")
    with pytest.raises(TrajectoryFileError, match="not a readable .npz file"):
        read_trajectory_file(p)
    q = tmp_path / "objects.npz"
    np.savez(q, t=np.array([0.0, 1.0], dtype=object), poses=np.zeros((2, 6)))
    with pytest.raises(TrajectoryFileError, match="not a readable .npz file"):
        read_trajectory_file(q)  # object arrays need pickle, which is refused


# --------------------------------------------------------------------------------------- YAML poses
def test_yaml_pose_sequence(tmp_path):
    p = _write(tmp_path, "seq.yaml", """\
        units: {translation: mm, rotation: deg}
        move_time_s: 2.5
        poses:
          - [0, 0, 50, 0, 0, 0]
          - [10, -20, 0, 1.5, 0, -90]
        """)
    seq = read_trajectory_file(p)
    assert isinstance(seq, PoseSequence) and seq.move_time_s == 2.5
    np.testing.assert_allclose(seq.poses, [[0, 0, 0.05, 0, 0, 0], [0.01, -0.02, 0, 1.5 * DEG, 0, -math.pi / 2]],
                               rtol=1e-15)
    q = _write(tmp_path, "si.yml", "poses:\n  - [0.01, 0, 0, 0, 0, 0.1]\n")
    seq = read_trajectory_file(q)
    assert seq.move_time_s == 0.0
    np.testing.assert_array_equal(seq.poses, [[0.01, 0, 0, 0, 0, 0.1]])


@pytest.mark.parametrize("text, match", [
    ("poses: [[0, 0, 0, 0, 0, 0]]\nspeed: 3\n", r"unknown key\(s\) speed"),
    ("poses: [[0, 0, 0, 0, 0]]\n", r"poses\[0\]: expected 6 numbers"),
    ("poses: [[0, 0, 0, 0, 0, 0], [1, 2, 3, 4, 5, 6, 7]]\n", r"poses\[1\]: expected 6 numbers"),
    ("poses: [[0, 0, 0, 0, 0, x]]\n", r"poses\[0\]: expected 6 numbers"),
    ("poses: [[0, 0, 0, 0, 0, true]]\n", r"poses\[0\]: expected 6 numbers"),
    ("poses: [[0, 0, .nan, 0, 0, 0]]\n", r"poses\[0\]: NaN or infinite"),
    ("poses: []\n", r"poses: expected a non-empty list"),
    ("move_time_s: 1\n", r"poses: expected a non-empty list"),
    ("units: {translation: furlong}\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"units\.translation: unknown unit 'furlong'"),
    ("units: {rotation: grad}\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"units\.rotation: unknown unit 'grad'"),
    ("units: {length: mm}\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"units: expected"),
    ("units: mm\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"units: expected"),
    ("move_time_s: -1\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"move_time_s: expected a number >= 0"),
    ("move_time_s: soon\nposes: [[0, 0, 0, 0, 0, 0]]\n", r"move_time_s: expected a number >= 0"),
    ("- [0, 0, 0, 0, 0, 0]\n", r"expected a mapping with a 'poses' list"),
    ("", r"expected a mapping"),
    ("poses: [[0, 0, 0, 0, 0, 0]\n", r"malformed YAML"),
])
def test_yaml_pose_sequence_errors(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(TrajectoryFileError, match=match) as e:
        read_trajectory_file(p)
    assert str(p) in str(e.value)


# ------------------------------------------------------------------------------------- set-up YAML
def test_setup_default_text_parses():
    s = parse_setup(default_setup_text(-1.2))
    np.testing.assert_array_equal(s.platform_home_in_base, [0, 0, -1.2, 0, 0, 0])
    np.testing.assert_array_equal(s.motion_datum_in_platform, [0, 0, -0.375, 0, 0, 0])
    assert s.payload.mass == 16.67 and s.payload.cg_in_platform == (0.0, 0.0, -0.375)
    assert s.gravity == pytest.approx(9.80665) and s.fluid is None and s.hydrodynamics is None


def _setup_doc():
    return yaml.safe_load(default_setup_text(-1.0))


def test_setup_full_file(tmp_path):
    doc = _setup_doc()
    doc["fluid"] = {"density": 998.2, "free_surface_z_in_base": -0.5}
    doc["hydrodynamics"] = {"frequencies_hz": [0.5, 1.0], "added_mass": np.zeros((2, 6, 6)).tolist(),
                            "damping": np.ones((2, 6, 6)).tolist()}
    doc["operator"] = "someone"
    p = tmp_path / "setup.yaml"
    p.write_text(yaml.safe_dump(doc))
    s = load_setup(p)
    assert s.fluid["density"] == 998.2 and s.extra == {"operator": "someone"}
    assert s.text == p.read_text()


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["payload"].pop("mass"), r"payload\.mass: missing"),
    (lambda d: d["payload"].__setitem__("mass", -2.0), r"payload\.mass: expected a number >= 0"),
    (lambda d: d["payload"].__setitem__("inertia_at_cg", [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
     r"payload\.inertia_at_cg.*symmetric"),
    (lambda d: d["payload"].__setitem__("inertia_at_cg", [[1, 0, 0], [0, 1, 0]]), r"payload\.inertia_at_cg"),
    (lambda d: d["payload"].__setitem__("cg_in_platform", [0, 0]), r"payload\.cg_in_platform"),
    (lambda d: d.pop("payload"), r"payload: missing"),
    (lambda d: d.pop("motion_datum_in_platform"), r"motion_datum_in_platform: missing"),
    (lambda d: d.__setitem__("platform_home_in_base", [0, 0, "low", 0, 0, 0]), r"platform_home_in_base: expected"),
    (lambda d: d.__setitem__("gravity", -9.8), r"gravity: expected a number > 0"),
    (lambda d: d.__setitem__("fluid", {"density": 0}), r"fluid\.density: expected a number > 0"),
    (lambda d: d.__setitem__("hydrodynamics", {"frequencies_hz": [1.0], "added_mass": [[0] * 6] * 6,
                                               "damping": [[[0] * 6] * 6]}),
     r"hydrodynamics\.added_mass: expected 1 x 6 x 6"),
])
def test_setup_errors_name_the_key(tmp_path, edit, match):
    doc = _setup_doc()
    edit(doc)
    p = tmp_path / "setup.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=match) as e:
        load_setup(p)
    assert str(p) in str(e.value)


def test_setup_malformed_and_missing(tmp_path):
    with pytest.raises(ConfigError, match="malformed YAML"):
        parse_setup("payload: [1, 2\n", "x.yaml")
    with pytest.raises(ConfigError, match=r"expected a mapping"):
        parse_setup("- 1\n- 2\n", "x.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_setup(tmp_path / "absent.yaml")
