"""The loadcell node: gauge voltages in, the contract's measured wrench out, a tare service, saturation checks.

Run it with ``loadcell`` (console script, once registered) or ``python -m hexapod_ros.nodes.loadcell``.

Parameters (read-only, set at start):
    ``config_file`` (string, '')          the loadcell YAML ('' = config/loadcell.yaml): calibration file, tool
                                          transform, sign, saturation margin, viewer decimation, tare options
    ``diagnostics_period_s`` (double, 1.0)

Interfaces:
    subscription ``/loadcell/raw`` (hexapod_msgs/SampleBlock): channels g0 .. g5 (any order), units V.
    publisher ``/loadcell/wrench`` (hexapod_msgs/SampleBlock; reliable, depth 1000), as CONTRACT.md says: channels
        ``fx fy fz tx ty tz``, units ``N N N N.m N.m N.m``, frame_id ``load_cell``, the force and torque the cell
        exerts on the payload, W = s X C (V - bias); one block per raw block with the same stamp, sample_rate and
        first_index (so gaps in the raw stream stay visible). Saturated samples are published as they are
        computed (never silently altered): they are flagged in ``/loadcell/saturation`` and in /diagnostics.
    publisher ``/loadcell/saturation`` (hexapod_msgs/SampleBlock; reliable, depth 1000; an optional topic, additive
        to the contract): one block per wrench block, same stamp, sample_rate and first_index, one channel
        ``saturated`` (unit ``1``): 1.0 where any gauge of that sample is within ``saturation_margin_v`` of the
        module's range (that wrench sample is invalid), else 0.0. Recorded with the bag, it lets the
        identification leave the saturated periods out.
    publisher ``~/wrench_viewer`` (geometry_msgs/WrenchStamped, depth 10): the mean of every ``viewer_decimation``
        samples, stamped at the middle of its samples, frame load_cell: for plots and rviz, not for analysis.
    service ``~/tare`` (std_srvs/Trigger): bias := mean gauge voltages of the last ``tare.window_s`` seconds of raw
        samples. Refused while the platform moves or is away from home, or settling, as known from
        ``/hexapod/setpoint`` (the commanded poses of the motion datum, each sample stamped when due): the window's
        first sample must come at least ``tare.settle_s`` after the due time of the last setpoint sample farther than
        ``tare.home_tolerance`` from home, and the last commanded pose must be home. Also refused with too few
        recent samples (fewer than the window, or none in the last second) or any saturated gauge in the window.
        Before any setpoint arrives the platform is taken to be at rest at home.
    subscription ``/hexapod/setpoint`` (hexapod_msgs/SampleBlock), for the above.
    publisher ``/diagnostics``: status ``loadcell`` (hardware_id = the .cal serial): OK; WARN when not tared yet
        or after a raw gap or an axis beyond its rated range in the last period; ERROR when a gauge saturated in the
        last period or the raw stream stopped. Keys: serial, calibration_file, tared, bias_v, blocks, samples,
        saturated_samples (total), saturated_gauges (last period), over_range_axes (last period), raw_gaps,
        last_first_index, last_tare, platform_at_rest, error_cause (``saturation``, ``stale`` or '').
"""
from __future__ import annotations

import collections
import sys
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from hexapod_msgs.msg import SampleBlock
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from hexapod_ros.io.config import ConfigError
from hexapod_ros.core.calibration import GAUGE_CHANNELS, WRENCH_CHANNELS, WRENCH_UNITS
from hexapod_ros.io.ati_cal import load_loadcell_config
from hexapod_ros.io.bags import SATURATION_TOPIC
from hexapod_ros.nodes.common import (POSE_CHANNELS, POSE_UNITS, ParameterError, SampleBlockError,
                                      declare_parameters, diagnostic_status, make_sample_block, parse_sample_block,
                                      run_node, stamp_at, stream_qos)

__all__ = ["LoadcellNode", "main", "WRENCH_TOPIC", "SATURATION_TOPIC"]

WRENCH_TOPIC = "/loadcell/wrench"
SATURATION_CHANNELS, SATURATION_UNITS = ("saturated",), ("1",)
RAW_TOPIC = "/loadcell/raw"
SETPOINT_TOPIC = "/hexapod/setpoint"


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class LoadcellNode(Node):
    def __init__(self, **kwargs):
        super().__init__("loadcell", **kwargs)
        try:
            self._setup()
        except (ParameterError, ValueError, OSError) as exc:
            self.get_logger().error(str(exc))
            self.destroy_node()
            raise ParameterError(str(exc)) if not isinstance(exc, ParameterError) else exc

    def _setup(self):
        p = declare_parameters(self, {
            "config_file": ("", "loadcell YAML ('' = config/loadcell.yaml)"),
            "diagnostics_period_s": (1.0, "period of /diagnostics"),
        })
        if not 0 < p["diagnostics_period_s"] <= 3600.0:
            raise ParameterError(f"parameter 'diagnostics_period_s': expected more than 0 and at most 3600 s, "
                                 f"got {p['diagnostics_period_s']}")
        try:
            self.config = load_loadcell_config(p["config_file"] or None)
        except (ConfigError, ValueError) as exc:
            raise ParameterError(f"parameter 'config_file': {exc}") from None
        cfg = self.config
        self.calibration = cfg.calibration
        self._lock = threading.Lock()
        self._tared = False
        self._last_tare = ""
        self._blocks = self._samples = self._saturated_samples = self._gaps = 0
        self._sat_gauges = np.zeros(6, dtype=bool)
        self._over_axes = np.zeros(6, dtype=bool)
        self._gap_in_period = False
        self._next_index: int | None = None
        self._last_first = -1
        self._last_raw_mono: float | None = None
        # recent raw samples for the tare: deque of (t0_ns, rate, volts (n, 6))
        self._recent: collections.deque = collections.deque()
        # setpoint activity
        self._away_until_ns = -1  # due time of the last setpoint sample away from home
        self._last_pose_home = True
        # viewer decimation state
        self._acc = np.zeros(6)
        self._acc_n = 0
        self._acc_t0_ns = 0

        self._wrench_pub = self.create_publisher(SampleBlock, WRENCH_TOPIC, stream_qos(1000))
        self._sat_pub = self.create_publisher(SampleBlock, SATURATION_TOPIC, stream_qos(1000))
        self._viewer_pub = self.create_publisher(WrenchStamped, "~/wrench_viewer", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # the raw stream and the tare service in separate groups: a tare never waits behind a burst of blocks
        self._raw_sub = self.create_subscription(SampleBlock, RAW_TOPIC, self._on_raw, stream_qos(1000),
                                                 callback_group=MutuallyExclusiveCallbackGroup())
        self._setpoint_sub = self.create_subscription(SampleBlock, SETPOINT_TOPIC, self._on_setpoint,
                                                      stream_qos(1000))
        self._tare_srv = self.create_service(Trigger, "~/tare", self._on_tare,
                                             callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics)
        tool = [float(v) for v in cfg.calibration.tool_transform]
        self.get_logger().info(f"loadcell: {cfg.cal_file.serial} ({cfg.cal_file.body_style}) from "
                               f"{cfg.cal_file.path}, tool transform {tool}")

    # ----------------------------------------------------------------------------------------------- raw in
    def _on_raw(self, msg):
        try:
            V = parse_sample_block(msg, GAUGE_CHANNELS, ("V",) * 6)
        except SampleBlockError as exc:
            self.get_logger().warning(f"loadcell: ignored a /loadcell/raw block: {exc}", throttle_duration_sec=5.0)
            return
        if V.shape[0] == 0:
            return
        rate = float(msg.sample_rate)
        t0 = _ns(msg.header.stamp)
        with self._lock:
            cal = self.calibration
            if self._next_index is not None and msg.first_index != self._next_index:
                self._gaps += 1
                self._gap_in_period = True
            self._next_index = msg.first_index + V.shape[0]
            self._last_first = msg.first_index
            self._blocks += 1
            self._samples += V.shape[0]
            self._last_raw_mono = time.monotonic()
            sat = cal.saturated(V)
            n_sat = int(sat.any(axis=1).sum())
            self._saturated_samples += n_sat
            self._sat_gauges |= sat.any(axis=0)
            self._over_axes |= cal.over_range(V).any(axis=0)
            self._recent.append((t0, rate, V))
            keep_ns = int((self.config.tare_window_s + 1.0) * 1e9)
            while len(self._recent) > 1 and self._recent[0][0] < t0 - keep_ns:
                self._recent.popleft()
        if n_sat:
            self.get_logger().warning(f"loadcell: gauge(s) {[GAUGE_CHANNELS[j] for j in np.flatnonzero(sat.any(0))]}"
                                      f" saturated in {n_sat} sample(s) of the block at {msg.first_index}",
                                      throttle_duration_sec=2.0)
        W = cal.wrench(V)
        self._wrench_pub.publish(make_sample_block(msg.header.stamp, "load_cell", rate, WRENCH_CHANNELS,
                                                   WRENCH_UNITS, msg.first_index, W))
        self._sat_pub.publish(make_sample_block(msg.header.stamp, "load_cell", rate, SATURATION_CHANNELS,
                                                SATURATION_UNITS, msg.first_index,
                                                sat.any(axis=1, keepdims=True).astype(np.float64)))
        self._viewer(W, t0, rate)

    def _viewer(self, W, t0_ns, rate):
        d = self.config.viewer_decimation
        i = 0
        n = W.shape[0]
        while i < n:
            if self._acc_n == 0:
                self._acc_t0_ns = t0_ns + int(round(i / rate * 1e9))
            take = min(d - self._acc_n, n - i)
            self._acc += W[i:i + take].sum(axis=0)
            self._acc_n += take
            i += take
            if self._acc_n == d:
                m = self._acc / d
                out = WrenchStamped()
                out.header.stamp = stamp_at(self._acc_t0_ns, (d - 1) / 2.0 / rate)
                out.header.frame_id = "load_cell"
                (out.wrench.force.x, out.wrench.force.y, out.wrench.force.z,
                 out.wrench.torque.x, out.wrench.torque.y, out.wrench.torque.z) = (float(v) for v in m)
                self._viewer_pub.publish(out)
                self._acc[:] = 0.0
                self._acc_n = 0

    # ------------------------------------------------------------------------------------------- setpoints
    def _on_setpoint(self, msg):
        try:
            P = parse_sample_block(msg, POSE_CHANNELS, POSE_UNITS)
        except SampleBlockError as exc:
            self.get_logger().warning(f"loadcell: ignored a /hexapod/setpoint block: {exc}", throttle_duration_sec=5.0)
            return
        if P.shape[0] == 0:
            return
        away = np.flatnonzero((np.abs(P) > self.config.home_tolerance).any(axis=1))
        with self._lock:
            if away.size:
                t_last = _ns(msg.header.stamp) + int(round(away[-1] / float(msg.sample_rate) * 1e9))
                self._away_until_ns = max(self._away_until_ns, t_last)
            self._last_pose_home = not (np.abs(P[-1]) > self.config.home_tolerance).any()

    def platform_state(self, now_ns: int | None = None) -> tuple[bool, str]:
        """(at rest at home, why not) from the setpoint stream, now on the node clock."""
        now = self.get_clock().now().nanoseconds if now_ns is None else now_ns
        settle_ns = int(self.config.tare_settle_s * 1e9)
        with self._lock:
            away, home = self._away_until_ns, self._last_pose_home
        if away >= 0 and now <= away:
            return False, f"platform moving (its setpoints leave home until {(away - now) * 1e-9:.3f} s from now)"
        if not home:
            return False, "platform not at home (the last setpoint is away from home)"
        if away >= 0 and now < away + settle_ns:
            return False, f"platform settling ({(away + settle_ns - now) * 1e-9:.3f} s left of tare.settle_s)"
        return True, ""

    # ------------------------------------------------------------------------------------------------ tare
    def _on_tare(self, request, response):
        ok, msg = self.tare()
        response.success, response.message = ok, msg
        return response

    def tare(self) -> tuple[bool, str]:
        """Take the tare now if allowed; (accepted, message)."""
        now = self.get_clock().now().nanoseconds
        at_rest, why = self.platform_state(now)
        if not at_rest:
            return self._refuse(why)
        window_ns = int(self.config.tare_window_s * 1e9)
        settle_ns = int(self.config.tare_settle_s * 1e9)
        with self._lock:
            recent = list(self._recent)
            away = self._away_until_ns
            last_mono = self._last_raw_mono
        if not recent or last_mono is None or time.monotonic() - last_mono > 1.0:
            return self._refuse("no recent /loadcell/raw data")
        t_end = recent[-1][0] + int(round(len(recent[-1][2]) / recent[-1][1] * 1e9))
        t_from = t_end - window_ns
        parts = []
        for t0, rate, V in recent:
            t = t0 + np.round(np.arange(len(V)) / rate * 1e9).astype(np.int64)
            sel = t >= t_from
            if sel.any():
                parts.append((t[sel], V[sel]))
        t_all = np.concatenate([t for t, _ in parts])
        V_all = np.concatenate([v for _, v in parts])
        rate = recent[-1][1]
        sat = self.calibration.saturated(V_all).any(axis=0)
        if sat.any():
            return self._refuse(f"gauge(s) {[GAUGE_CHANNELS[j] for j in np.flatnonzero(sat)]} saturated in the "
                                "tare window")
        need = int(np.floor(self.config.tare_window_s * rate * 0.99))
        if V_all.shape[0] < max(need, 1):
            return self._refuse(f"too few samples ({V_all.shape[0]} of {need} in tare.window_s: the stream just "
                                "started or lost samples)")
        if away >= 0 and t_all[0] < away + settle_ns:
            return self._refuse("platform settling (the tare window overlaps the last motion plus tare.settle_s)")
        with self._lock:
            self.calibration = self.calibration.tared(V_all)
            bias = self.calibration.bias
            self._tared = True
            self._last_tare = f"{V_all.shape[0]} samples ending at {t_end * 1e-9:.3f} s"
        msg = (f"tared: bias {[round(float(b), 6) for b in bias]} V, the mean of {V_all.shape[0]} samples "
               f"({V_all.shape[0] / rate:.3f} s)")
        self.get_logger().info(f"loadcell: {msg}")
        return True, msg

    def _refuse(self, why: str) -> tuple[bool, str]:
        msg = f"tare refused: {why}"
        self.get_logger().warning(f"loadcell: {msg}")
        return False, msg

    # ----------------------------------------------------------------------------------------- diagnostics
    def _publish_diagnostics(self):
        at_rest, why = self.platform_state()
        with self._lock:
            stale = self._last_raw_mono is not None and time.monotonic() - self._last_raw_mono > 1.0
            sat = [GAUGE_CHANNELS[j] for j in np.flatnonzero(self._sat_gauges)]
            over = [WRENCH_CHANNELS[j] for j in np.flatnonzero(self._over_axes)]
            cause = ""
            if sat:
                level, message = "ERROR", f"saturated gauge(s) {sat}: wrench invalid in those samples"
                cause = "saturation"
            elif stale:
                level, message = "ERROR", "no /loadcell/raw block for over 1 s"
                cause = "stale"
            elif self._gap_in_period:
                level, message = "WARN", f"gap(s) in /loadcell/raw ({self._gaps} so far)"
            elif over:
                level, message = "WARN", f"beyond the rated range on {over}"
            elif not self._tared:
                level, message = "WARN", "not tared yet (call ~/tare at home, at rest)"
            elif self._last_raw_mono is None:
                level, message = "WARN", "waiting for /loadcell/raw"
            else:
                level, message = "OK", "measuring"
            values = {"serial": self.config.cal_file.serial, "calibration_file": self.config.cal_file.path,
                      "tared": self._tared, "bias_v": [float(b) for b in self.calibration.bias],
                      "blocks": self._blocks, "samples": self._samples,
                      "saturated_samples": self._saturated_samples, "saturated_gauges": sat,
                      "over_range_axes": over, "raw_gaps": self._gaps, "last_first_index": self._last_first,
                      "last_tare": self._last_tare, "platform_at_rest": at_rest, "platform_state": why or "at rest",
                      "error_cause": cause}
            self._sat_gauges[:] = False
            self._over_axes[:] = False
            self._gap_in_period = False
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("loadcell", self.config.cal_file.serial, level, message, values)]
        self._diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(LoadcellNode, args, threads=1)  # no callback blocks: the multi-threaded executor costs CPU


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
