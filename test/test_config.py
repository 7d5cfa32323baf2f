"""Loading and validating config/hexapod.yaml (hexapod_ros/io/config.py, hexapod_ros/core/geometry.py).

Every error must name the file and the dotted key. The geometry values are being retuned: the tests read them from
the shipped file and only edit copies of it.
"""
from __future__ import annotations

import numpy as np
import pytest

from hexapod_ros.io.config import ConfigError, Section
from hexapod_ros.io.hexapod_file import default_hexapod, load_hexapod


def test_shipped_file_loads(hexapod, config_doc, config_path):
    doc = config_doc["hexapod"]
    act, uj = doc["actuator"], doc["ujoint"]
    h = load_hexapod(config_path)
    assert h.digest() == hexapod.digest()
    np.testing.assert_array_equal(h.base_joints, hexapod.base_joints)
    assert h.platform_home_z == doc["platform_home_z"]
    assert h.actuator.stroke == act["stroke"] and h.actuator.retracted_length == act["retracted_length"]
    assert h.actuator.min_length == pytest.approx(act["retracted_length"] + act["stroke_margin"])
    assert h.actuator.max_length == pytest.approx(act["retracted_length"] + act["stroke"] - act["stroke_margin"])
    assert h.actuator.counts_per_metre == pytest.approx(act["encoder_counts_per_rev"] / act["screw_lead"])
    np.testing.assert_allclose(np.degrees(h.ab_max_angle), uj["base_max_angle_deg"])
    np.testing.assert_allclose(np.degrees(h.cd_max_angle), uj["platform_max_angle_deg"])
    assert h.min_clearance == doc["clearance"]["min_clearance"]
    assert h.min_sample_rate == doc["trajectory"]["min_sample_rate"]
    assert default_hexapod().digest() == hexapod.digest()


def test_joint_layout_from_the_file(hexapod, config_doc):
    """Base joints on a circle of the base radius, in pairs ``pair_separation_deg`` apart (CSSP, 20 / 100 degrees),
    platform joints likewise on the platform radius, at the configured heights."""
    doc = config_doc["hexapod"]
    b, p = hexapod.base_joints, hexapod.platform_joints
    np.testing.assert_allclose(np.hypot(b[:, 0], b[:, 1]), doc["base"]["attachment_radius"], rtol=1e-14)
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), doc["platform"]["attachment_radius"], rtol=1e-14)
    np.testing.assert_allclose(b[:, 2], doc["base"]["joint_z"])
    np.testing.assert_allclose(p[:, 2], doc["platform"]["joint_z"])
    ang = np.sort(np.degrees(np.arctan2(b[:, 1], b[:, 0])) % 360)
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360]))
    sep = doc["base"]["pair_separation_deg"]
    np.testing.assert_allclose(np.sort(gaps), [sep] * 3 + [120 - sep] * 3, atol=1e-9)
    # unit first axes in the plate plane, normals along z on opposite sides
    np.testing.assert_allclose(np.linalg.norm(hexapod.ab_axis, axis=1), 1.0)
    np.testing.assert_allclose(hexapod.ab_axis[:, 2], 0.0)
    np.testing.assert_allclose(hexapod.ab_normal, -hexapod.cd_normal)
    assert hexapod.ab_normal[2] == -1.0  # the platform hangs below the base joints


def test_variant_loads_and_differs(variant, hexapod):
    h = load_hexapod(variant({"actuator.stroke": 0.3}))
    assert h.actuator.stroke == 0.3 and h.digest() != hexapod.digest()


def _raises(path, *needles):
    with pytest.raises(ConfigError) as e:
        load_hexapod(path)
    msg = str(e.value)
    assert str(path) in msg, msg
    for n in needles:
        assert n in msg, (n, msg)
    return msg


@pytest.mark.parametrize("key", ["actuator.stroke", "platform_home_z", "base.attachment_radius",
                                 "platform.mass", "ujoint.platform_max_angle_deg", "trajectory.max_step"])
def test_missing_key(variant, key):
    _raises(variant(delete=[key]), f"hexapod.{key}: missing (required)")


@pytest.mark.parametrize("key, value, needle", [
    ("actuator.stroke", -0.475, "expected a number > 0, got -0.475"),
    ("actuator.stroke", "long", "expected a number, got 'long'"),
    ("actuator.stroke", True, "expected a number, got True"),
    ("actuator.max_thrust", 0, "expected a number > 0"),
    ("actuator.stroke_margin", 1.0, "expected a number <"),
    ("actuator.encoder_counts_per_rev", 2.5, "expected a whole number"),
    ("base.pair_separation_deg", 130, "expected a number < 120"),
    ("platform.cg", [0, 0], "expected a list of 3 numbers"),
    ("platform.inertia", [[1, 0, 0], [0, 1, 0]], "expected 3 rows of 3 numbers"),
    ("ujoint.base_max_angle_deg", [40.0, 95.0], "expected two angles between 0 and 90 degrees"),
    ("ujoint.platform_max_angle_deg", 40.0, "expected a list of 2 numbers"),
    ("clearance.table_step_deg", 0, "expected a number > 0"),
    ("trajectory.min_sample_rate", float("nan"), "expected a finite number"),
])
def test_bad_value(variant, key, value, needle):
    _raises(variant({key: value}), f"hexapod.{key}: ", needle)


def test_matrix_row_is_named(variant):
    _raises(variant({"platform.inertia": [[1, 0, 0], [0, 1], [0, 0, 1]]}), "hexapod.platform.inertia[1]")


@pytest.mark.parametrize("section, typo", [("actuator", "strok"), ("ujoint", "base_max_angel_deg"), ("", "actuators"),
                                           ("base", "pair_centre_deg"), ("trajectory", "min_sample_rte")])
def test_unknown_key(variant, section, typo):
    key = f"{section}.{typo}" if section else typo
    msg = _raises(variant({key: 1.0}), "unknown key(s)", typo)
    assert ("hexapod." + section if section else "hexapod:") in msg


@pytest.mark.parametrize("key", ["base.mass", "platform.pair_center_deg"])
def test_key_of_the_other_plate_is_unknown(variant, key):
    _raises(variant({key: 30.0}), "unknown key(s)", key.split(".")[1])


def test_home_in_the_base_joint_plane(variant, config_doc):
    doc = config_doc["hexapod"]
    z = doc["base"]["joint_z"] - doc["platform"]["joint_z"]  # platform joints level with the base joints
    _raises(variant({"platform_home_z": z}), "hexapod.platform_home_z", "plane of the base joints")


def test_malformed_yaml(variant):
    path = variant(raw="hexapod:\n  base: [1, 2\n  platform: {}\n", name="broken.yaml")
    msg = _raises(path, "malformed YAML", "line ")
    assert "column" in msg


@pytest.mark.parametrize("raw, needles", [
    ("- 1\n- 2\n", ("expected a mapping at the top level, got list",)),
    ("42\n", ("expected a mapping at the top level, got int",)),
    ("", ("expected a mapping at the top level, got NoneType",)),
    ("hexapod: [1, 2]\n", ("hexapod: expected a mapping, got list",)),
    ("hexapod:\n  base: 3\n", ("hexapod.base: expected a mapping, got int",)),
    ("other: {}\n", ("hexapod: missing (required)",)),
])
def test_non_mapping(variant, raw, needles):
    _raises(variant(raw=raw), *needles)


def test_nested_non_mapping(variant):
    _raises(variant({"actuator": [1, 2, 3]}), "hexapod.actuator: expected a mapping, got list")


def test_unreadable_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read") as e:
        load_hexapod(tmp_path / "absent.yaml")
    assert "absent.yaml" in str(e.value)


def test_section_getters_directly():
    s = Section({"a": 1, "b": "x", "c": [1, 2, 3], "d": True, "e": {"f": 2}}, "f.yaml", "top")
    assert s.number("a", gt=0) == 1.0 and s.string("b", choices=["x", "y"]) == "x"
    assert s.vector("c", 3) == (1.0, 2.0, 3.0) and s.boolean("d") is True
    assert s.section("e").number("f") == 2.0 and s.number("zz", 5.0) == 5.0
    with pytest.raises(ConfigError, match=r"^f\.yaml: top\.b: expected one of x, y, got 'z'$"):
        Section({"b": "z"}, "f.yaml", "top").string("b", choices=["x", "y"])
    with pytest.raises(ConfigError, match=r"^f\.yaml: top\.e\.f: expected a number >= 3, got 2$"):
        s.section("e").number("f", ge=3)
    with pytest.raises(ConfigError, match=r"top\.d: expected a number, got True"):
        s.number("d")
    with pytest.raises(ConfigError, match=r"top\.a: expected true or false"):
        s.boolean("a")
    with pytest.raises(ConfigError, match=r"^f\.yaml: top: unknown key\(s\) b, c, d, e \(known: a\)$"):
        s.check_unknown(["a"])


def test_unknown_key_names_the_nearest_known_key():
    s = Section({"stroek": 0.475}, "f.yaml", "hexapod.actuator")
    with pytest.raises(ConfigError, match=r"^f\.yaml: hexapod\.actuator: unknown key\(s\) stroek \(did you mean "
                                          r"'stroke'\?\) \(known: stroke, max_speed\)$"):
        s.check_unknown(["stroke", "max_speed"])


def test_huge_integers_text_exponents_and_ranges_are_named():
    s = Section({"a": 10 ** 400, "b": "1e3", "c": [10 ** 400, 0, 0], "d": 20.0}, "f.yaml", "top")
    with pytest.raises(ConfigError, match=r"top\.a: expected a finite number, got a 401-digit integer"):
        s.number("a")
    with pytest.raises(ConfigError, match=r"top\.b: expected a number, got the text '1e3' .*1\.0e3"):
        s.number("b")
    with pytest.raises(ConfigError, match=r"top\.c: expected finite numbers"):
        s.vector("c", 3)
    with pytest.raises(ConfigError, match=r"top\.d: expected 9\.7 to 9\.9 m/s\^2 \(Earth\), got 20"):
        s.within("d", 9.7, 9.9, "m/s^2", "Earth")
