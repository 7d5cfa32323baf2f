"""Small helpers shared by the hexapod_ros nodes: parameters, QoS, stamps, SampleBlock, diagnostics, ``main``.

Nothing here knows about planning or hardware; each helper is a few lines that every node would otherwise repeat.

- :func:`declare_parameters` declares typed, read-only parameters with descriptions and returns their values;
  a wrong type raises :class:`ParameterError` naming the parameter.
- :func:`latched_qos`, :func:`stream_qos`: reliable QoS for "last value for late joiners" and for data streams.
- :func:`stamp_at`: a ``builtin_interfaces/Time`` some seconds after a time in nanoseconds.
- :func:`make_sample_block`, :func:`parse_sample_block` (from :mod:`hexapod_ros.nodes.sample_block`).
- :func:`diagnostic_status`: a ``diagnostic_msgs/DiagnosticStatus`` from a dict of key-values; :class:`Diagnostics`
  publishes one on ``/diagnostics``.
- :func:`qos`: the rclpy profile of a contract topic's QoS.
- :func:`run_node`: the body of a node's ``main()`` (init, spin, a quiet clean shutdown on Ctrl-C, SIGTERM or an
  external shutdown at any moment, construction included).
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from hexapod_ros.contract import DIAGNOSTICS_TOPIC, QOS, SETPOINT_CHANNELS, SETPOINT_UNITS, TopicQos, relative
from hexapod_ros.io.config import ConfigError, check_ranges
from hexapod_ros.nodes.node_main import run_node  # noqa: F401 - the nodes' main(), re-exported
from hexapod_ros.nodes.sample_block import (SampleBlockError, as_float64_array, make_sample_block,  # noqa: F401
                                            parse_sample_block)

__all__ = ["ParameterError", "SampleBlockError", "declare_parameters", "parameter_descriptor", "latched_qos", "stream_qos", "stamp_at",
           "make_sample_block", "parse_sample_block", "diagnostic_status", "as_float64_array", "run_node",
           "POSE_CHANNELS", "POSE_UNITS", "qos", "Diagnostics"]

#: a pose SampleBlock's channels and units (the contract's setpoint channels)
POSE_CHANNELS, POSE_UNITS = SETPOINT_CHANNELS, SETPOINT_UNITS


class ParameterError(ValueError):
    """A node parameter (or a file it names) is missing, of the wrong type or out of range."""


# --------------------------------------------------------------------------------------------------- parameters
def parameter_descriptor(default, description: str, rng: tuple | None = None,
                         read_only: bool = True) -> ParameterDescriptor:
    """The descriptor of a parameter (read-only unless told), with its range (``(lo, hi, unit[, lo included])`` as
    :func:`hexapod_ros.io.config.check_ranges` takes it) as a ``floating_point_range`` or ``integer_range`` so that
    ``ros2 param describe`` shows it. ROS ranges include both ends; an excluded ``lo`` is checked after."""
    d = ParameterDescriptor(description=description, read_only=read_only,
                            type=Parameter.Type.from_parameter_value(default).value)
    if rng is not None and isinstance(default, float):
        d.floating_point_range = [FloatingPointRange(from_value=-math.inf if rng[0] is None else float(rng[0]),
                                                     to_value=float(rng[1]), step=0.0)]
    elif rng is not None and isinstance(default, int) and not isinstance(default, bool):
        d.integer_range = [IntegerRange(from_value=-2**63 if rng[0] is None else int(math.ceil(rng[0])),
                                        to_value=int(rng[1]), step=0)]
    return d


def declare_parameters(node, specs: Mapping[str, tuple[Any, str]],
                       ranges: Mapping[str, tuple] | None = None, writable=()) -> dict[str, Any]:
    """Declare parameters ``{name: (default, description)}``, with the ``ranges`` of some
    (:func:`parameter_descriptor`); the type is the default's type. Read-only but for the names in ``writable``:
    those may be set at run time (``ros2 param set``), type and range checked; the returned dict follows them.

    Returns ``{name: value}``. A value of another type (e.g. ``sample_rate:=1000`` for a double) or out of its range
    raises :class:`ParameterError` that names the parameter, what was expected and what was given.
    """
    names = {bool: "bool", int: "integer", float: "double", str: "string"}
    ranges = ranges or {}
    writable = set(writable)
    unknown = writable - set(specs)
    if unknown:
        raise ValueError(f"writable parameters not declared: {sorted(unknown)}")
    out = {}
    for name, (default, description) in specs.items():
        ranged = ranges.get(name)
        try:  # a ranged parameter is declared writable and without its range, checked, then given its range
            p = node.declare_parameter(name, default, ParameterDescriptor(
                description=description, read_only=ranged is None and name not in writable))
        except InvalidParameterTypeException as exc:
            hint = " (write it with a decimal point, e.g. 1000.0)" if isinstance(default, float) else ""
            raise ParameterError(f"parameter '{name}': expected a {names.get(type(default), type(default).__name__)}"
                                 f"{hint}; {exc}") from exc
        except InvalidParameterValueException as exc:
            raise ParameterError(f"parameter '{name}': {exc}") from exc
        if ranged is not None:
            try:
                check_ranges("parameter", {name: p.value}, {name: ranged})
            except ConfigError as exc:
                raise ParameterError(str(exc)) from None
            node.set_descriptor(name, parameter_descriptor(default, description, ranged, name not in writable))
        out[name] = p.value
    if writable:
        _follow(node, out, {n: ranges.get(n) for n in writable})
    return out


def _follow(node, values: dict, ranges: Mapping[str, tuple | None]) -> None:
    """Keep ``values`` up to date with the run-time sets of the parameters in ``ranges`` (checked by
    :func:`check_ranges` first: the excluded lower bounds a ROS range cannot say)."""
    def check(params):
        for prm in params:
            rng = ranges.get(prm.name)
            if rng is not None:
                try:
                    check_ranges("parameter", {prm.name: prm.value}, {prm.name: rng})
                except ConfigError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def apply(params):
        for prm in params:
            if prm.name in ranges:
                values[prm.name] = prm.value
    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(apply)


def follow_period(node, timer, name: str = "diagnostics_period_s") -> None:
    """Give ``timer`` the period of the writable parameter ``name`` (s) whenever it is set."""
    def apply(params):
        for prm in params:
            if prm.name == name:
                timer.timer_period_ns = int(round(prm.value * 1e9))
    node.add_post_set_parameters_callback(apply)


# ---------------------------------------------------------------------------------------------------------- QoS
def latched_qos() -> QoSProfile:
    """Reliable, transient-local, depth 1: the last message waits for subscribers that join later."""
    return stream_qos(1, transient_local=True)


def stream_qos(depth: int = 1000, transient_local: bool = False) -> QoSProfile:
    """Reliable, keep-last ``depth``: for data streams that must not drop blocks (and for requests)."""
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE)


def qos(topic: str | TopicQos) -> QoSProfile:
    """The rclpy profile of a contract topic's QoS (:data:`hexapod_ros.contract.QOS`) or of a ``TopicQos``."""
    q = topic if isinstance(topic, TopicQos) else QOS[topic]
    return stream_qos(q.depth, transient_local=q.transient_local)


# ------------------------------------------------------------------------------------------------------- stamps
def stamp_at(t0_ns: int, seconds: float = 0.0):
    """``builtin_interfaces/Time`` of ``t0_ns`` (nanoseconds) plus ``seconds``, rounded to the nanosecond."""
    ns = int(t0_ns) + int(round(float(seconds) * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# -------------------------------------------------------------------------------------------------- diagnostics
def diagnostic_status(name: str, hardware_id: str, level: str, message: str, values: Mapping[str, Any]):
    """``diagnostic_msgs/DiagnosticStatus``; ``level`` one of OK WARN ERROR STALE; values become strings
    (bools lowercase, lists/dicts as JSON, floats with repr)."""
    def text(v):
        if isinstance(v, (bool, np.bool_)):
            return "true" if v else "false"
        if isinstance(v, (list, tuple, dict, np.ndarray)):
            return json.dumps(np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
        return str(v)

    levels = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR,
              "STALE": DiagnosticStatus.STALE}
    return DiagnosticStatus(level=levels[level], name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=text(v)) for k, v in values.items()])


class DriverLifecycleShell:
    """The rclpy lifecycle callbacks of a driver node over its ``self.life``
    (:class:`hexapod_ros.app.driver_lifecycle.DriverLifecycle`): True is SUCCESS, False FAILURE. Put it before
    ``rclpy.lifecycle.Node`` among the bases."""

    @staticmethod
    def _result(ok: bool) -> TransitionCallbackReturn:
        return TransitionCallbackReturn.SUCCESS if ok else TransitionCallbackReturn.FAILURE

    def on_configure(self, state): return self._result(self.life.configure())  # noqa: E704
    def on_activate(self, state): return self._result(self.life.activate())  # noqa: E704
    def on_deactivate(self, state): return self._result(self.life.deactivate())  # noqa: E704
    def on_cleanup(self, state): return self._result(self.life.cleanup())  # noqa: E704
    def on_shutdown(self, state): return self._result(self.life.shutdown())  # noqa: E704

    def autostart(self, enabled: bool) -> None:
        """With ``enabled`` (the ``autostart`` parameter): configure and activate now; a failure destroys the node
        and raises :class:`ParameterError` with the transition's one line."""
        ok = TransitionCallbackReturn.SUCCESS
        if enabled and not (self.trigger_configure() == ok and self.trigger_activate() == ok):
            error = self.life.error
            self.destroy_node()
            raise ParameterError(error)


class Diagnostics:
    """A node's ``/diagnostics`` publisher: :meth:`publish` sends one status (see :func:`diagnostic_status`)
    stamped with the node's clock."""

    def __init__(self, node, name: str, hardware_id: str):
        self.node, self.name, self.hardware_id = node, name, hardware_id
        self._pub = node.create_publisher(DiagnosticArray, relative(DIAGNOSTICS_TOPIC), 10)

    def publish(self, level: str, message: str, values: Mapping[str, Any], hardware_id: str | None = None) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [diagnostic_status(self.name, hardware_id or self.hardware_id, level, message, values)]
        self._pub.publish(arr)
