"""nodes.common.declare_parameters: a parameter's range is in its descriptor (what `ros2 param describe` shows) and
a value out of it stops the node with the project's one line, not rclpy's exception."""
import math

import pytest
import rclpy
from rclpy.parameter import Parameter

from hexapod_ros.nodes.common import ParameterError, declare_parameters

SPECS = {"rate_hz": (400.0, "output data rate"), "depth": (10, "queue depth"), "name": ("x", "a string"),
         "offset": (0.0, "no lower bound")}
RANGES = {"rate_hz": (0, 2000.0, "Hz"), "depth": (0, 1000, "messages", True), "offset": (None, 5.0, "m")}


@pytest.fixture
def ctx(ros_domain):
    c = rclpy.context.Context()
    rclpy.init(context=c, domain_id=ros_domain.id)
    yield c
    rclpy.try_shutdown(context=c)


def _node(ctx, **overrides):
    return rclpy.create_node("ranges_test", context=ctx,
                             parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_the_ranges_are_in_the_descriptors(ctx):
    node = _node(ctx)
    try:
        p = declare_parameters(node, SPECS, RANGES)
        assert p == {"rate_hz": 400.0, "depth": 10, "name": "x", "offset": 0.0}
        d = {n: node.describe_parameter(n) for n in SPECS}
        assert all(x.read_only for x in d.values())
        r = d["rate_hz"].floating_point_range[0]
        assert (r.from_value, r.to_value) == (0.0, 2000.0)
        i = d["depth"].integer_range[0]
        assert (i.from_value, i.to_value) == (0, 1000)
        assert d["offset"].floating_point_range[0].from_value == -math.inf
        assert not d["name"].floating_point_range and not d["name"].integer_range
    finally:
        node.destroy_node()


@pytest.mark.parametrize("name, value, words", [
    ("rate_hz", 2500.0, "parameter 'rate_hz': expected a number more than 0 and at most 2000 Hz, got 2500.0"),
    ("rate_hz", 0.0, "parameter 'rate_hz': expected a number more than 0 and at most 2000 Hz, got 0.0"),
    ("depth", -1, "parameter 'depth': expected a number 0 to 1000 messages, got -1"),
    ("offset", 7.5, "parameter 'offset': expected a number at most 5 m, got 7.5"),
])
def test_a_value_out_of_range_is_one_line(ctx, name, value, words):
    node = _node(ctx, **{name: value})
    try:
        with pytest.raises(ParameterError) as exc:
            declare_parameters(node, SPECS, RANGES)
        assert str(exc.value) == words
    finally:
        node.destroy_node()
