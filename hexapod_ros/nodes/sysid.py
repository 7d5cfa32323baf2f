"""The sysid node: the offline identification (``hexapod-sysid identify``) on a bag, as a ROS 2 node.

    ros2 run hexapod_ros sysid --ros-args -p bag:=/data/siso_dry -p out_dir:=/data/siso_dry_id

Parameters: ``bag`` (identified once at start when set), ``out_dir`` (default ``<bag>_identification``),
``setup_file`` (overrides the bag's ``/hexapod/setup``), ``delay`` (``auto``, ``none`` or seconds), ``plots``.
Service ``~/identify`` (hexapod_msgs/Identify) runs it on any bag. With ``live: true`` the node also buffers what the
graph carries on the contract's four topics (the wire bytes, as the recorder does), so that it can be fed by the
live graph or by ``hexapod-replay``; a request with ``bag: live`` (or ``live_idle_s`` after the last END with no new
experiment) writes the buffer to ``<out_dir>/live.bag`` and identifies that. Each result is published on ``~/result``
(std_msgs/String, the identification.json text, transient local: late joiners get the last one); ``/diagnostics``
reports idle/busy, the last bag, its delay and mean diagonal total mass, or the last error.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.srv import Identify
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_msgs.msg import String

from hexapod_ros.io.config import ConfigError, check_ranges
from hexapod_ros.core.geometry import DOFS
from hexapod_ros.nodes.common import ParameterError, declare_parameters, diagnostic_status, latched_qos, run_node

__all__ = ["SysidNode", "main"]

PARAMETERS = {
    "bag": ("", "bag directory or .mcap to identify at start ('' = wait for ~/identify requests)"),
    "out_dir": ("", "output directory ('' = <bag>_identification next to the bag)"),
    "setup_file": ("", "set-up YAML overriding the bag's /hexapod/setup ('' = use the bag's)"),
    "delay": ("auto", "pure delay: auto (estimate from the phase), none, or seconds to remove"),
    "input": ("", "motion input: commanded, measured or imu ('' = measured where the bag has it, else commanded)"),
    "plots": (True, "write the PNG plots next to identification.json"),
    "diagnostics_period_s": (1.0, "s, period of /diagnostics (> 0)"),
    "live": (False, "buffer the contract's topics from the graph (live or hexapod-replay) for bag 'live'"),
    "live_idle_s": (0.0, "live: identify on its own this long after the last END with no new START (0 = only on "
                         "request)"),
}


class SysidNode(Node):
    def __init__(self, **kwargs):
        super().__init__("sysid", **kwargs)
        self.p = declare_parameters(self, PARAMETERS)
        self._check_parameters()
        self._lock = threading.Lock()
        self._busy = False
        self._last = {"bag": "", "message": "no identification yet", "ok": True}
        self._result_pub = self.create_publisher(String, "~/result", latched_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        work, timers = MutuallyExclusiveCallbackGroup(), MutuallyExclusiveCallbackGroup()
        self.create_service(Identify, "~/identify", self._on_identify, callback_group=work)
        self.create_timer(self.p["diagnostics_period_s"], self._diagnostics, callback_group=timers)
        self._live: list = []  # (topic, msgtype, receive time ns, bytes)
        self._live_lock = threading.Lock()
        self._last_end = None
        self._live_done = 0
        if self.p["live"]:
            self._subscribe_live(timers)
        if self.p["bag"]:
            self._start_timer = self.create_timer(0.0, self._identify_at_start, callback_group=work)
        self.get_logger().info("ready" + (f": identifying {self.p['bag']}" if self.p["bag"] else ""))

    def _check_parameters(self) -> None:
        """Refuse, before anything starts, what cannot work: periods NaN, infinite or <= 0, a delay that is not
        auto, none or 0 to 1 s, a missing bag or set-up, an out_dir that cannot be written (ParameterError: the
        process exits 2 naming the parameter). A bag that exists but cannot be identified is reported on
        ``/diagnostics`` and ``~/result`` instead: the node stays up for its service."""
        from hexapod_ros.cli.errors import check_in_path, check_out_dir
        from hexapod_ros.cli.sysid import MAX_DELAY_S, check_delay
        from hexapod_ros.io.setup import load_setup
        p = self.p
        try:
            check_ranges("parameter", p, {"diagnostics_period_s": (0, 3600.0, "s"),
                                          "live_idle_s": (0, 86400.0, "s (0 = only on request)", True)})
            if p["delay"] not in ("auto", "none"):
                try:
                    value = float(p["delay"])
                except ValueError:
                    raise ConfigError(f"parameter 'delay': expected auto, none or 0 to {MAX_DELAY_S:g} s (a "
                                      f"string: delay:=\"'0.0411'\"), got {p['delay']!r}") from None
                check_delay(value, "parameter 'delay'")
            if p["setup_file"]:
                try:
                    load_setup(p["setup_file"])
                except ConfigError as exc:
                    raise ConfigError(f"parameter 'setup_file': {exc}") from None
            if p["bag"] and p["bag"] != "live":
                check_in_path(p["bag"], "bag", directory_ok=True)
            if p["out_dir"]:
                check_out_dir(p["out_dir"], "parameter 'out_dir'")
        except ConfigError as exc:
            self.get_logger().error(str(exc))
            raise ParameterError(str(exc)) from None

    # ----------------------------------------------------------------------------------------------- live
    def _subscribe_live(self, group):
        from hexapod_msgs.msg import ExperimentEvent, SampleBlock
        from hexapod_ros.nodes.common import stream_qos
        for topic, cls, msgtype, qos in (
                ("/hexapod/setup", String, "std_msgs/msg/String", latched_qos()),
                ("/hexapod/experiment", ExperimentEvent, "hexapod_msgs/msg/ExperimentEvent", stream_qos(1000)),
                ("/hexapod/setpoint", SampleBlock, "hexapod_msgs/msg/SampleBlock", stream_qos(1000)),
                ("/loadcell/wrench", SampleBlock, "hexapod_msgs/msg/SampleBlock", stream_qos(1000))):
            self.create_subscription(cls, topic, lambda raw, t=topic, m=msgtype: self._on_live(t, m, raw), qos,
                                     raw=True)
        self.create_subscription(ExperimentEvent, "/hexapod/experiment", self._on_event, stream_qos(1000))
        if self.p["live_idle_s"] > 0:
            self.create_timer(0.2, self._live_idle, callback_group=group)

    def _on_live(self, topic, msgtype, raw):
        with self._live_lock:
            self._live.append((topic, msgtype, time.time_ns(), bytes(raw)))

    def _on_event(self, msg):
        from hexapod_msgs.msg import ExperimentEvent
        with self._live_lock:
            if msg.kind in (ExperimentEvent.END, ExperimentEvent.ABORT):
                self._last_end = time.monotonic()
            elif msg.kind == ExperimentEvent.START:
                self._last_end = None

    def _live_idle(self):
        with self._live_lock:
            due = self._last_end is not None and time.monotonic() - self._last_end > self.p["live_idle_s"]
            if due:
                self._last_end = None
        if due:
            self.run("live", self.p["out_dir"], self.p["delay"])

    def _write_live(self, out: Path) -> Path:
        from hexapod_ros.nodes.recorder import RawBagWriter
        with self._live_lock:
            msgs = list(self._live)
        if not msgs:
            raise ValueError("bag 'live': nothing received on the contract's topics (is live: true and the graph or "
                             "a replay running?)")
        out.mkdir(parents=True, exist_ok=True)
        self._live_done += 1
        bag = out / f"live_{self._live_done:02d}.bag"
        if bag.exists():
            import shutil
            shutil.rmtree(bag)
        with RawBagWriter(bag) as w:
            for topic, msgtype, t, raw in sorted(msgs, key=lambda m: m[2]):
                w.add_topic(topic, msgtype)
                w.write_raw(topic, t, raw)
        return bag

    def _identify_at_start(self):
        self._start_timer.cancel()
        self.run(self.p["bag"], self.p["out_dir"], self.p["delay"])

    def _on_identify(self, request, response):
        ok, message, text, out = self.run(request.bag or self.p["bag"], request.out_dir or self.p["out_dir"],
                                          request.delay or self.p["delay"])
        response.success, response.message, response.result_json, response.out_dir = ok, message, text, out
        return response

    def run(self, bag: str, out_dir: str, delay: str):
        """Identify ``bag`` into ``out_dir``; returns (success, message, identification.json text, out_dir)."""
        from hexapod_ros.cli.sysid import run_identify
        from hexapod_ros.io.config import ConfigError
        from hexapod_ros.app.identification import IdentificationError
        from hexapod_ros.io.bags import BagError
        if not bag:
            return self._done(False, "no bag given (request.bag or the 'bag' parameter)", "", "", bag)
        if bag == "live":
            if not self.p["live"]:
                return self._done(False, "bag 'live': the node runs with live: false", "", "", bag)
            out = out_dir or "sysid_live"
            try:
                bag = str(self._write_live(Path(out)))
            except (ValueError, OSError) as exc:
                return self._done(False, str(exc), "", out, "live")
        out = out_dir or str(Path(bag.rstrip("/")).with_suffix("")) + "_identification"
        if delay not in ("auto", "none"):
            try:
                delay = float(delay)
            except ValueError:
                return self._done(False, f"delay: expected auto, none or seconds, got {delay!r}", "", out, bag)
        with self._lock:
            self._busy = True
        try:
            ident, doc, _ = run_identify(bag, out, setup_file=self.p["setup_file"] or None, delay=delay,
                                         plots=self.p["plots"], input=self.p["input"] or None)
        except (ConfigError, IdentificationError, BagError, ValueError, OSError) as exc:
            return self._done(False, str(exc), "", out, bag)
        text = json.dumps(doc, allow_nan=False)
        cols = [DOFS.index(d) for d in ident.excited_dofs]
        msg = (f"{ident.frequencies_hz.size} lines, delay {ident.delay_s * 1e3:.2f} ms, mean total mass "
               + ", ".join(f"{DOFS[j]} {np.mean(ident.total_mass[:, j, j]):.4g}" for j in cols))
        for w in ident.warnings:
            self.get_logger().warning(w)
        self._result_pub.publish(String(data=text))
        return self._done(True, msg, text, out, bag)

    def _done(self, ok, message, text, out, bag):
        with self._lock:
            self._busy = False
            self._last = {"bag": bag, "message": message, "ok": ok}
        if ok:
            self.get_logger().info(f"{bag}: {message}")
        else:
            self.get_logger().error(f"{bag}: {message}")
        return ok, message, text, out

    def _diagnostics(self):
        with self._lock:
            busy, last = self._busy, dict(self._last)
        level = "OK" if last["ok"] else "WARN"
        msg = "identifying" if busy else (last["message"] if last["ok"] else f"last bag failed: {last['message']}")
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("sysid", "hexapod", level, msg, {"busy": busy, "last_bag": last["bag"]})]
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(SysidNode, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
