"""``hexapod-plan`` run in-process (hexapod_ros/cli/plan.py): exit status 0 safe, 1 refused, 2 bad input.

All runs but one use ``--no-clearance`` (the configured 0.1 degree table takes ~30 s to build); the one that uses
the table points HEXAPOD_CACHE at the session's cache, pre-populated with the 1 degree table, and a config copy
with that grid step.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from hexapod_ros.cli.plan import main
from hexapod_ros.core.workspace import range_of_motion
from hexapod_ros.io.setup import default_setup_text
from hexapod_ros.io.trajectory import read_trajectory_file, write_csv

DOF_KEYS = ("x", "y", "z", "roll", "pitch", "yaw")


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def safe_csv(tmp_path, ref):
    traj = ref.move([0.01, -0.005, 0.008, 0.01, 0.0, 0.02], 1.0, 500.0, hold=0.2)
    p = tmp_path / "safe.csv"
    write_csv(p, traj.times, traj.poses())
    return p


@pytest.fixture
def unsafe_csv(tmp_path, ref, hexapod):
    """A slow z move well past the upper end of the stroke (legs too short)."""
    legs = hexapod.platform_joints + [0, 0, hexapod.platform_home_z] - hexapod.base_joints
    d, hz = math.hypot(legs[0, 0], legs[0, 1]), legs[0, 2]
    dz = -math.sqrt((hexapod.actuator.min_length - 0.02) ** 2 - d ** 2) - hz
    traj = ref.move([0, 0, dz, 0, 0, 0], 4.0, 200.0)
    p = tmp_path / "unsafe.csv"
    write_csv(p, traj.times, traj.poses())
    return p


def test_workspace_json(capsys, hexapod):
    code, out, err = run(capsys, "workspace", "--json", "--no-clearance")
    assert code == 0
    d = json.loads(out)
    assert set(d) == set(DOF_KEYS)
    rom = range_of_motion(hexapod)
    for k in DOF_KEYS:
        assert set(d[k]) == {"max", "min", "max_limited_by", "min_limited_by"}
        assert d[k]["max"] > 0 > d[k]["min"]
        assert d[k]["max_limited_by"] in ("actuator", "ujoint", "clearance", "none")
        assert d[k]["max"] == pytest.approx(rom[k]["max"], abs=1e-9)
        assert d[k]["min_limited_by"] == rom[k]["min_limited_by"]


def test_workspace_text(capsys):
    code, out, err = run(capsys, "workspace", "--no-clearance")
    assert code == 0
    lines = out.splitlines()
    for dof in DOF_KEYS:
        assert any(line.split()[:1] == [dof] for line in lines), dof
    assert " m " in out and " deg " in out


def test_check_safe_csv(capsys, safe_csv):
    code, out, err = run(capsys, "check", safe_csv, "--no-clearance")
    assert code == 0, err
    rows = {line.split()[0]: line for line in out.splitlines() if line.strip()}
    for name in ("stroke", "speed", "acceleration", "thrust", "ujoint_base", "ujoint_platform", "continuity"):
        assert name in rows and " pass " in rows[name], name
    assert "FAIL" not in out and "safe" in out


def test_check_unsafe_csv(capsys, unsafe_csv):
    code, out, err = run(capsys, "check", unsafe_csv, "--no-clearance")
    assert code == 1
    stroke = next(line for line in out.splitlines() if line.startswith("stroke"))
    assert "FAIL" in stroke and "actuator" in stroke
    assert "REFUSED" in out and "stroke" in out.splitlines()[-1]


@pytest.mark.parametrize("name, text, needle", [
    ("bad.csv", "t,x\n0,0\n0.001,oops\n", "line 3: 'oops' is not a number"),
    ("bad.csv", "t,q\n0,0\n", "unknown column 'q'"),
    ("bad.csv", "", "empty file"),
    ("bad.yaml", "poses: [[0, 0, 0]]\n", "poses[0]: expected 6 numbers"),
    ("bad.npz", "not a zip", "not a readable .npz"),
    ("bad.txt", "t,x\n", "unknown trajectory format"),
])
def test_check_malformed_file(capsys, tmp_path, name, text, needle):
    p = tmp_path / name
    p.write_text(text)
    code, out, err = run(capsys, "check", p, "--no-clearance")
    assert code == 2
    assert "error" in err and needle in err and str(p) in err
    assert out == ""


def test_check_non_monotonic_times_is_refused(capsys, tmp_path):
    p = tmp_path / "back.csv"
    p.write_text("t,x\n0,0\n0.002,0\n0.001,0\n")
    code, out, err = run(capsys, "check", p, "--no-clearance")
    assert code == 1 and "time" in out


def test_check_json(capsys, safe_csv, unsafe_csv):
    code, out, err = run(capsys, "check", safe_csv, "--json", "--no-clearance")
    d = json.loads(out)
    assert code == 0 and d["passed"] is True and d["results"]["stroke"]["passed"] is True
    code, out, err = run(capsys, "check", unsafe_csv, "--json", "--no-clearance")
    d = json.loads(out)
    assert code == 1 and d["passed"] is False and d["results"]["stroke"]["passed"] is False
    assert d["max_amplitude_scale"] is not None and 0 < d["max_amplitude_scale"] < 1
    assert "stroke" in d["message"]


def _seq(tmp_path, poses, name="seq.yaml", **extra):
    p = tmp_path / name
    p.write_text(yaml.safe_dump({"units": {"translation": "mm", "rotation": "deg"}, "poses": poses, **extra}))
    return p


def test_move_then_check(capsys, tmp_path):
    seq = _seq(tmp_path, [[20, 0, 0, 0, 0, 0], [0, -10, 15, 0, 0, 5], [0, 0, 0, 0, 0, 0]])
    out_csv = tmp_path / "out.csv"
    code, out, err = run(capsys, "move", seq, "--out", out_csv, "--rate", 500, "--no-clearance")
    assert code == 0, err
    assert out_csv.is_file() and f"wrote {out_csv}" in err and "pass" in out
    tr = read_trajectory_file(out_csv)
    np.testing.assert_allclose(np.diff(tr.times), 1 / 500.0, rtol=1e-6)
    assert np.abs(tr.poses - [0.02, 0, 0, 0, 0, 0]).max(axis=1).min() < 1e-9  # the first waypoint is visited
    np.testing.assert_allclose(tr.poses[-1], 0.0, atol=1e-12)
    code, out, err = run(capsys, "check", out_csv, "--no-clearance")
    assert code == 0, out
    code, out, err = run(capsys, "move", seq, "--out", tmp_path / "o2.csv", "--json", "--no-clearance")
    assert code == 0 and json.loads(out)["passed"] is True


def test_move_unsafe_writes_nothing(capsys, tmp_path):
    seq = _seq(tmp_path, [[0, 0, 0, 80, 0, 0]])  # an 80 degree roll
    out_csv = tmp_path / "out.csv"
    code, out, err = run(capsys, "move", seq, "--out", out_csv, "--no-clearance")
    assert code == 1 and not out_csv.exists()
    assert "nothing written" in err and "FAIL" in err


def test_move_needs_a_pose_sequence(capsys, safe_csv, tmp_path):
    code, out, err = run(capsys, "move", safe_csv, "--out", tmp_path / "o.csv", "--no-clearance")
    assert code == 2 and "'move' takes a pose sequence" in err


def test_check_of_a_pose_sequence_plans_it(capsys, tmp_path):
    code, out, err = run(capsys, "check", _seq(tmp_path, [[10, 0, 0, 0, 0, 0]]), "--json", "--no-clearance")
    assert code == 0 and json.loads(out)["passed"] is True


def test_setup_payload(capsys, tmp_path, safe_csv, hexapod):
    setup = tmp_path / "setup.yaml"
    setup.write_text(default_setup_text(hexapod.platform_home_z))
    code, out, err = run(capsys, "check", safe_csv, "--setup", setup, "--json", "--no-clearance")
    d = json.loads(out)
    assert code == 0 and d["passed"]
    code2, out2, _ = run(capsys, "check", safe_csv, "--json", "--no-clearance")
    # the payload loads the legs more than the bare platform does
    assert d["results"]["thrust"]["worst"] > json.loads(out2)["results"]["thrust"]["worst"] + 10
    bad = tmp_path / "bad_setup.yaml"
    doc = yaml.safe_load(default_setup_text(hexapod.platform_home_z))
    del doc["payload"]["mass"]
    bad.write_text(yaml.safe_dump(doc))
    code, out, err = run(capsys, "check", safe_csv, "--setup", bad, "--no-clearance")
    assert code == 2 and "payload.mass" in err and str(bad) in err


def test_bad_config(capsys, variant, safe_csv):
    cfg = variant({"actuator.stroke": -1.0})
    code, out, err = run(capsys, "check", safe_csv, "--config", cfg, "--no-clearance")
    assert code == 2 and "hexapod.actuator.stroke" in err and str(cfg) in err


def test_usage_errors(capsys):
    with pytest.raises(SystemExit) as e:
        main([])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["move", "x.yaml"])  # --out is required
    capsys.readouterr()


def test_sine(capsys, tmp_path, hexapod):
    out_csv = tmp_path / "sine.csv"
    code, out, err = run(capsys, "sine", "--dof", "y", "--amplitude", 0.01, "--frequency", 1.0, "--periods", 2,
                         "--ramp", 0.5, "--out", out_csv, "--no-clearance")
    assert code == 0, err
    tr = read_trajectory_file(out_csv)
    assert tr.times[-1] == pytest.approx(3.0) and np.abs(tr.poses[:, 1]).max() == pytest.approx(0.01, rel=1e-3)
    assert not np.delete(tr.poses, 1, axis=1).any()
    np.testing.assert_allclose(tr.poses[[0, -1]], 0.0, atol=1e-12)
    assert run(capsys, "check", out_csv, "--no-clearance")[0] == 0
    code, out, err = run(capsys, "sine", "--amplitude", 0.01, "--frequency", 600, "--out", tmp_path / "n.csv",
                         "--no-clearance")
    assert code == 2 and "Nyquist" in err


def test_check_with_the_cached_clearance_table(capsys, monkeypatch, variant, table, cache_dir, safe_csv):
    """Clearance on: a config copy with the 1 degree grid, and HEXAPOD_CACHE at the session cache that already holds
    that table, so that nothing is built."""
    assert table.step_deg == 1.0
    before = sorted(p.name for p in cache_dir.iterdir())
    cfg = variant({"clearance.table_step_deg": 1.0})
    monkeypatch.setenv("HEXAPOD_CACHE", str(cache_dir))
    code, out, err = run(capsys, "check", safe_csv, "--config", cfg, "--quiet")
    assert code == 0, out + err
    row = next(line for line in out.splitlines() if line.startswith("clearance"))
    assert " pass " in row and "yokes of joint" in row
    assert sorted(p.name for p in cache_dir.iterdir()) == before  # read from the cache, not rebuilt
    # and with an impossible clearance requirement the same table refuses the same file
    cfg2 = variant({"clearance.table_step_deg": 1.0, "clearance.min_clearance": 1.0})
    code, out, err = run(capsys, "check", safe_csv, "--config", cfg2, "--quiet", "--json")
    assert code == 1 and json.loads(out)["results"]["clearance"]["passed"] is False
