"""The fake DMC-4080 in a process of its own, as the real controller is hardware of its own.

    ros2 run hexapod_ros fake_galil --ros-args -p port:=23023
    ros2 run hexapod_ros galil_bridge --ros-args -p host:=127.0.0.1 -p port:=23023

Owns a :class:`~hexapod_ros.hardware.fake_galil.FakeGalil` serving its ASCII protocol on ``127.0.0.1:port`` and
publishes, on the fake rig's clock (:mod:`~hexapod_ros.hardware.fake_timeline`; never on hardware), the simulated
true actuator lengths on ``/fake/actuator_truth`` (every servo sample, indexed by servo sample) for the fake DAQ's
twin, and every rising edge of the trigger output (``trigger_output``, the bridge's) on ``/fake/trigger_line``
(TriggerEdge: stream ``/fake/galil_servo``, ``sample_index`` the servo sample at which the output rose, stamp its
CLOCK_MONOTONIC time, reliable, depth 100, not latched): the wire the fake DAQ's edge counter sees. The edges are
taken from the fake's own record (``FakeGalil.output_edges``) in a timer, so a late timer delays the message, never
the edge's sample or stamp. Its servo simulation then never shares an interpreter (and its lock)
with the bridge's streaming loop: a stall of one cannot look like a host stall to the other's heartbeat check.
``hexapod-run --fake`` starts it before the bridge.
"""
from __future__ import annotations

import gc
import sys
from functools import partial

from rclpy.node import Node

from hexapod_ros.contract import TRIGGER_LINE_TOPIC, TRUTH_TOPIC
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.realtime import make_realtime
from hexapod_ros.nodes.common import ParameterError, declare_parameters, run_node
from hexapod_ros.nodes.fake_rig import FakeTriggerLine, FakeTruth

__all__ = ["FakeGalilNode", "main"]

PARAMETERS = {
    "port": (0, "TCP port on 127.0.0.1 (0 = an ephemeral one, logged)"),
    "motion_delay_s": (0.0411, "s between the trigger and the start of motion"),
    "homed": (False, "start as if homed before (tests); else the bridge's ~/home"),
    "hexapod_config": ("", "hexapod YAML ('' = config/hexapod.yaml)"),
    "truth_period_s": (0.05, f"publishing period of {TRUTH_TOPIC}, s"),
    "trigger_output": (1, f"output bit whose rising edges go out on {TRIGGER_LINE_TOPIC} (the bridge's "
                          "trigger_output)"),
    "trigger_period_s": (0.01, f"how often the fake's edge record is read for {TRIGGER_LINE_TOPIC}, s"),
    "realtime_priority": (30, "SCHED_FIFO priority of the fake's threads (0 = the default policy): a controller is "
                              "real-time hardware, its servo clock must not wait for a loaded host's scheduler"),
}
RANGES = {"port": (0, 65535, "", True), "motion_delay_s": (0, 10.0, "s", True), "truth_period_s": (0, 1.0, "s"),
          "trigger_output": (1, 16, "(an output bit)", True), "trigger_period_s": (0, 1.0, "s"),
          "realtime_priority": (0, 99, "", True)}


class FakeGalilNode(Node):
    def __init__(self, own_process: bool = False, **kwargs):
        super().__init__("fake_galil", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS, RANGES)
        try:
            hexapod = load_hexapod(p["hexapod_config"] or None)
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameter 'hexapod_config': {exc}") from exc
        # in a process of its own: before FakeGalil.start(), so that its threads inherit the policy
        rt = make_realtime(p["realtime_priority"]) if own_process else None
        if rt:
            self.get_logger().warning(f"fake controller not real-time: {rt}")
        self.fake = FakeGalil(hexapod, motion_delay=p["motion_delay_s"], homed=p["homed"])
        try:
            self.fake.start(p["port"])
        except OSError as exc:
            raise ParameterError(f"parameter 'port': cannot listen on 127.0.0.1:{p['port']}: {exc}") from exc
        self.truth = FakeTruth(self, self.fake, period_s=p["truth_period_s"])
        self.trigger_line = FakeTriggerLine(self, self.fake, p["trigger_output"], p["trigger_period_s"])
        gc.freeze()  # long-lived objects out of the collector's way: short pauses of the servo simulation
        self.get_logger().info(f"fake DMC-4080 listening on 127.0.0.1:{self.fake.port}")

    def destroy_node(self):
        self.fake.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(partial(FakeGalilNode, own_process=True), args, threads=1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
