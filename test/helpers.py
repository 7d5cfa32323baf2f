"""Small helpers shared by the node tests (imported as ``from helpers import wait_for``)."""
import json
import math
import subprocess
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import TriggerEdge
from rclpy.executors import SingleThreadedExecutor

from dds_domain import domain_id

from hexapod_ros.contract import TRIGGER_LINE_TOPIC
from hexapod_ros.nodes.common import stream_qos


def wait_for(pred, timeout: float = 10.0, step: float = 0.01) -> bool:
    """Poll ``pred()`` until it is true or ``timeout`` s pass; returns its last value (as a bool)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def surge_design(out, resolution: float, periods: int = 3, realizations: int = 1):
    """The dry SISO surge of Table 1 shortened for a test (``hexapod-multisine design`` at ``resolution`` Hz),
    written to ``out``; returns (design.json, experiment 0's trajectory file, its design_json text)."""
    from hexapod_ros.cli.multisine import main as multisine
    from hexapod_ros.io.config import config_dir
    assert multisine(["design", str(config_dir() / "multisine_siso_surge.yaml"), "--out", str(out),
                      "--resolution", str(resolution), "--periods", str(periods), "--realizations",
                      str(realizations), "--setup", str(config_dir() / "setup_dry_cylinder.yaml"),
                      "--no-clearance", "--quiet"]) == 0
    doc = json.loads((out / "design.json").read_text())
    e = doc["experiments"][0]
    return out / "design.json", out / e["trajectory"], json.dumps(e["design_json"])


class CpuHog:
    """``n`` busy processes (pure-Python spin loops) beside a test or benchmark, as a context manager: results of the
    live graph must not move with them (time comes from the devices' sample counts, not from thread scheduling)."""

    def __init__(self, n: int = 1):
        self.n, self.procs = int(n), []

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(timeout=10)


class FakeRigTruth:
    """What the fake rig knows and the bag must not be told: every rising edge of the fake controller's trigger
    output on its servo clock (``/fake/trigger_line``, CLOCK_MONOTONIC ns) and the fake DAQ's stream start on the same
    clock (its diagnostics' ``timeline_start_ns``). Listens in its own rclpy context and thread."""

    def __init__(self):
        self.edges_ns: list = []          # CLOCK_MONOTONIC ns of each rising edge
        self.daq_start_ns = None
        self.daq_rate = None
        self._ctx = rclpy.context.Context()
        rclpy.init(context=self._ctx, domain_id=domain_id())   # the test module's domain (the ros_domain fixture)
        self._node = rclpy.create_node("fake_rig_truth", context=self._ctx)
        self._node.create_subscription(TriggerEdge, TRIGGER_LINE_TOPIC, self._on_edge, stream_qos(100))
        self._node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self._ex = SingleThreadedExecutor(context=self._ctx)
        self._ex.add_node(self._node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self):
        while self._running:
            self._ex.spin_once(timeout_sec=0.1)

    def _on_edge(self, msg):
        self.edges_ns.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == "daq":
                kv = {v.key: v.value for v in st.values}
                if kv.get("timeline_start_ns") not in (None, "", "None"):
                    self.daq_start_ns = int(float(kv["timeline_start_ns"]))
                    self.daq_rate = float(kv["sample_rate"])

    def true_index(self, edge_ns: int) -> int:
        """The first DAQ sample at or after a true edge (what an ideal NI 9402 counter on the AI clock reports)."""
        return int(math.ceil((edge_ns - self.daq_start_ns) * self.daq_rate / 1e9 - 1e-9))

    def close(self):
        self._running = False
        self._thread.join(timeout=5)
        self._node.destroy_node()
        rclpy.try_shutdown(context=self._ctx)
