"""The daq node: the load cell's six gauge voltages, acquired in blocks, published as SampleBlocks.

Run it with ``daq`` (console script, once registered) or ``python -m hexapod_ros.nodes.daq``.

Parameters (read-only, set at start):
    ``backend`` (string, 'fake')          'fake' (a simulated transducer, see FakeDaqBackend) or 'nidaqmx' (NI
                                          hardware; fails at start, naming why, without nidaqmx or NI's driver)
    ``sample_rate`` (double, 2000.0)      S/s per channel; the NI 9239 allows only 50000 / n, n = 1 .. 31
    ``block_size`` (integer, 100)         samples per block (per DAQ callback and per message)
    ``physical_channels`` (string[])      the six gauge inputs, g0 .. g5 (default cDAQ1Mod1/ai0..3, cDAQ1Mod2/ai0..1)
    ``counter_channel`` (string)          nidaqmx: the NI 9402 counter of the trigger edges (cDAQ1Mod3/ctr0; '' none)
    ``counter_terminal`` (string)         nidaqmx: its input, wired to the Galil's trigger output (/cDAQ1Mod3/PFI0)
    ``start_trigger`` (string, '')        '' = start at once; else the PFI terminal of the hardware start trigger
                                          (e.g. '/cDAQ1Mod3/PFI0'). With the fake, the stream starts at the first
                                          /fake/trigger_line edge, at the edge's time.
    ``loadcell_config`` (string, '')      the fake's transducer: config/loadcell.yaml ('' = the shipped one)
    ``fake_wrench`` (double[6])           the fake's constant true wrench (N, N m, load_cell frame, untared)
    ``fake_noise_v`` (double, 0.0)        the fake's gauge noise, V rms
    ``fake_gauge_gain`` (double[6]), ``fake_gauge_offset_v`` (double[6])   the fake's gauge defects
    ``diagnostics_period_s`` (double, 1.0)

Interfaces:
    publisher ``/loadcell/raw`` (hexapod_msgs/SampleBlock; reliable, depth 1000): channels g0 .. g5, units V,
        frame_id load_cell; ``first_index`` counts samples since the stream started (a jump = lost samples);
        header.stamp = time of the block's first sample.
    publisher ``/diagnostics``: status ``daq`` (hardware_id ``loadcell_daq``): OK while blocks arrive; WARN after
        lost samples (gaps) in the last period or while armed waiting for the trigger; ERROR after an acquisition
        error or when no block came for 1 s while running; WARN in the period after an experiment got no trigger
        edge. Keys: backend, state, sample_rate, block_size, blocks_published, samples_published, gaps,
        lost_samples, last_first_index, start_trigger, last_error, edges_located, edges_unmatched,
        experiments_without_edge, last_edge_index, and (fake only) timeline_start_ns, the stream's start on
        CLOCK_MONOTONIC (sample j at timeline_start_ns + j / sample_rate).
    publisher ``/hexapod/trigger_edge`` (hexapod_msgs/TriggerEdge; reliable, depth 100, transient local): per
        experiment, the trigger edge located by the edge counter (NI 9402 on the AI sample clock; the fake's
        counter fed by ``/fake/trigger_line``) and paired with the experiment whose TRIGGER on /hexapod/experiment
        is nearest within +-0.5 s (:class:`~hexapod_ros.hardware.trigger_edge.EdgeMatcher`): stream
        ``/loadcell/wrench``, sample_index the DAQ sample (the wrench keeps the raw stream's first_index),
        fraction 0, stamp that sample's time. An experiment is given up 0.5 s + 2 s (transport) after its TRIGGER.

A node can be built with its backend given (``DaqNode(backend=FakeDaqBackend(...))``), as the tests do.
"""
from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from hexapod_msgs.msg import ExperimentEvent, SampleBlock, TriggerEdge
from rclpy.node import Node
from std_msgs.msg import Header

from hexapod_ros.io.config import ConfigError, check_ranges
from hexapod_ros.core.calibration import GAUGE_CHANNELS
from hexapod_ros.hardware.daq import (DEFAULT_NI_CHANNELS, DEFAULT_NI_COUNTER, DEFAULT_NI_COUNTER_TERMINAL, DaqBackend,
                                      DaqConfigError, DaqError, FakeDaqBackend, check_sample_rate, make_backend)
from hexapod_ros.hardware.fake_timeline import TRIGGER_LINE_TOPIC
from hexapod_ros.hardware.trigger_edge import EdgeMatcher
from hexapod_ros.io.bags import EVENT_TOPIC, TRIGGER_EDGE_TOPIC, WRENCH_TOPIC
from hexapod_ros.nodes.common import (ParameterError, declare_parameters, diagnostic_status, make_sample_block,
                                      run_node, stamp_at, stream_qos)

__all__ = ["DaqNode", "main", "RAW_TOPIC"]

RAW_TOPIC = "/loadcell/raw"
GAUGE_UNITS = ("V",) * 6
EDGE_GRACE_NS = 2_000_000_000  # transport latency allowed beyond the matching window before giving up


class DaqNode(Node):
    def __init__(self, backend: DaqBackend | None = None, **kwargs):
        super().__init__("daq", **kwargs)
        try:
            self._setup(backend)
        except (ParameterError, ValueError, DaqError, OSError) as exc:
            self.get_logger().error(str(exc))
            self.destroy_node()
            raise ParameterError(str(exc)) if not isinstance(exc, ParameterError) else exc

    def _setup(self, backend):
        p = declare_parameters(self, {
            "backend": ("fake", "'fake' or 'nidaqmx'"),
            "sample_rate": (2000.0, "S/s per channel: 50000/n, n = 1..31 (NI 9239)"),
            "block_size": (100, "samples per block"),
            "physical_channels": (list(DEFAULT_NI_CHANNELS), "the six gauge inputs g0..g5"),
            "counter_channel": (DEFAULT_NI_COUNTER, "nidaqmx: the NI 9402 counter that counts trigger edges ('' = none)"),
            "counter_terminal": (DEFAULT_NI_COUNTER_TERMINAL, "nidaqmx: the 9402 input wired to the Galil's trigger "
                                                              "output"),
            "start_trigger": ("", "'' = start at once; else the PFI terminal of the start trigger"),
            "loadcell_config": ("", "the fake's transducer: loadcell YAML ('' = config/loadcell.yaml)"),
            "fake_wrench": ([0.0] * 6, "the fake's constant true wrench, N and N m, load_cell frame, untared"),
            "fake_source": ("constant", "the fake's true wrench: 'constant' (fake_wrench) or 'twin' (the twin of "
                                        "setup_file fed by the fake controller's /fake/actuator_truth)"),
            "setup_file": ("", "fake_source twin: the contract set-up YAML of the payload"),
            "hexapod_config": ("", "fake_source twin: hexapod YAML ('' = config/hexapod.yaml)"),
            "fake_smooth_hz": (30.0, "fake_source twin: zero-phase low-pass of the true motion (the strut and "
                                     "cell's mechanical bandwidth), Hz; 0 = none"),
            "fake_noise_v": (0.0, "the fake's gauge noise, V rms"),
            "fake_gauge_gain": ([1.0] * 6, "the fake's gauge gains (1 = nominal)"),
            "fake_gauge_offset_v": ([0.0] * 6, "the fake's gauge offsets, V"),
            "diagnostics_period_s": (1.0, "period of /diagnostics"),
        })
        try:
            self.sample_rate = check_sample_rate(p["sample_rate"])
        except DaqConfigError as exc:
            raise ParameterError(f"parameter 'sample_rate': {exc}") from None
        if p["block_size"] < 1:
            raise ParameterError(f"parameter 'block_size': expected a whole number >= 1, got {p['block_size']}")
        try:   # a block is at most a second of samples; periods and the fake's bandwidth finite and sensible
            check_ranges("parameter", p, {"block_size": (0, self.sample_rate, "samples (one second)"),
                                          "diagnostics_period_s": (0, 3600.0, "s"),
                                          "fake_smooth_hz": (0, self.sample_rate / 2, "Hz (Nyquist)", True),
                                          "fake_noise_v": (0, 10.0, "V rms (the NI 9239's range)", True)})
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None
        for key in ("fake_wrench", "fake_gauge_gain", "fake_gauge_offset_v"):
            if len(p[key]) != 6:
                raise ParameterError(f"parameter '{key}': expected 6 numbers, got {list(p[key])}")
            if not all(math.isfinite(v) for v in p[key]):
                raise ParameterError(f"parameter '{key}': expected 6 finite numbers, got {list(p[key])}")
        if len(p["physical_channels"]) != 6:
            raise ParameterError(f"parameter 'physical_channels': expected 6 names, got {list(p['physical_channels'])}")
        self.block_size = int(p["block_size"])
        self.trigger_source = p["start_trigger"] or None
        if backend is None:
            backend = self._make_backend(p)
            self.backend_name = p["backend"]
        else:
            self.backend_name = type(backend).__name__
        self.backend = backend
        channels = list(p["physical_channels"]) if self.backend_name == "nidaqmx" else list(GAUGE_CHANNELS)
        try:
            backend.configure(channels, self.sample_rate, self.block_size, self.trigger_source)
        except DaqConfigError as exc:
            raise ParameterError(f"DAQ configuration: {exc}") from None

        self._lock = threading.Lock()
        self._blocks = self._samples = self._gaps = self._lost = 0
        self._gap_in_period = False
        self._next_index: int | None = None
        self._last_first = -1
        self._last_block_mono: float | None = None
        self._last_error = ""
        self._state = "armed" if self.trigger_source else "running"

        self._pub = self.create_publisher(SampleBlock, RAW_TOPIC, stream_qos(1000))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._matcher = EdgeMatcher(WRENCH_TOPIC, window_s=0.5)
        self._edge_missing_in_period = False
        self._edge_pub = self.create_publisher(TriggerEdge, TRIGGER_EDGE_TOPIC, stream_qos(100, transient_local=True))
        self._event_sub = self.create_subscription(ExperimentEvent, EVENT_TOPIC, self._on_event, stream_qos(1000))
        if isinstance(backend, FakeDaqBackend):  # the fake counter's wire from the fake controller
            self.create_subscription(TriggerEdge, TRIGGER_LINE_TOPIC, self._on_line_edge, stream_qos(100))
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics)
        backend.start(self._on_block, self._on_error, self._on_edge)
        self.get_logger().info(f"daq: {self.backend_name}, {self.sample_rate:g} S/s, blocks of {self.block_size}, "
                               f"{'armed on ' + self.trigger_source if self.trigger_source else 'started'}")

    def _make_backend(self, p) -> DaqBackend:
        if p["backend"] not in ("fake", "nidaqmx"):
            raise ParameterError(f"parameter 'backend': expected 'fake' or 'nidaqmx', got {p['backend']!r}")
        if p["backend"] == "nidaqmx":
            try:
                return make_backend("nidaqmx", counter=p["counter_channel"] or None,
                                    counter_terminal=p["counter_terminal"])
            except DaqError as exc:
                raise ParameterError(f"parameter 'backend': {exc}") from None
        from hexapod_ros.io.ati_cal import load_loadcell_config

        try:
            cfg = load_loadcell_config(p["loadcell_config"] or None)
        except (ConfigError, ValueError) as exc:
            raise ParameterError(f"parameter 'loadcell_config': {exc}") from None
        wrench = [float(v) for v in p["fake_wrench"]]
        source = lambda t: [wrench] * len(t)  # noqa: E731
        self._twin = None
        if p["fake_source"] == "twin":
            source = self._twin = self._make_twin(p)
        elif p["fake_source"] != "constant":
            raise ParameterError(f"parameter 'fake_source': expected 'constant' or 'twin', got {p['fake_source']!r}")
        try:
            return make_backend("fake", cfg.calibration, source=source,
                                noise_v=p["fake_noise_v"], gauge_gain=list(p["fake_gauge_gain"]),
                                gauge_offset_v=list(p["fake_gauge_offset_v"]))
        except DaqConfigError as exc:
            raise ParameterError(f"fake DAQ: {exc}") from None

    def _make_twin(self, p):
        from hexapod_ros.core.geometry import load_hexapod
        from hexapod_ros.core.twin import TwinModel
        from hexapod_ros.hardware.twin_source import TruthFedTwin
        from hexapod_ros.io.setup import load_setup
        if not p["setup_file"]:
            raise ParameterError("parameter 'setup_file': fake_source 'twin' needs the set-up YAML of the payload")
        try:
            setup = load_setup(p["setup_file"])
            hexapod = load_hexapod(p["hexapod_config"] or None)
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameters 'setup_file' / 'hexapod_config': {exc}") from None
        hydro = None
        if setup.fluid is not None:
            from hexapod_ros.core.hydro import from_setup
            hydro = from_setup(setup)
        twin = TruthFedTwin(TwinModel.from_setup(setup, hydro=hydro), hexapod,
                            stream_start_ns=lambda: getattr(self.backend, "timeline_start_ns", None),
                            smooth_hz=p["fake_smooth_hz"] or None)
        from hexapod_ros.hardware.twin_source import TRUTH_TOPIC
        self.create_subscription(SampleBlock, TRUTH_TOPIC, self._on_truth, stream_qos(1000))
        return twin

    def _on_truth(self, msg):
        try:
            self._twin.push_block(msg.first_index, _ns(msg.header.stamp), msg.sample_rate, list(msg.data))
        except ValueError as exc:
            self.get_logger().warning(f"daq: {exc}", throttle_duration_sec=5.0)

    # -------------------------------------------------------------------------------------------- callbacks
    def _on_line_edge(self, msg):
        self.backend.add_line_edge(_ns(msg.header.stamp))

    def _on_event(self, msg):
        if msg.kind == ExperimentEvent.TRIGGER:
            with self._lock:
                matches = self._matcher.add_trigger(msg.experiment_id, _ns(msg.header.stamp))
            self._publish_edges(matches)

    def _on_edge(self, sample_index: int, stamp_ns: int):
        """From the backend: the edge counter located an edge at DAQ sample ``sample_index``."""
        with self._lock:
            matches = self._matcher.add_edge(stamp_ns, sample_index)
        self._publish_edges(matches)

    def _publish_edges(self, matches):
        if not self.context.ok():
            return
        for m in matches:
            self._edge_pub.publish(TriggerEdge(header=Header(stamp=stamp_at(m.stamp_ns)),
                                               experiment_id=m.experiment_id, stream=m.stream,
                                               sample_index=m.sample_index, fraction=m.fraction))
            self.get_logger().info(f"daq: {m.experiment_id}: trigger edge at sample {m.sample_index}")

    def _on_block(self, first_index: int, block, t0_ns: int):
        """From the backend's thread: publish the block, account for gaps."""
        msg = make_sample_block(stamp_at(t0_ns), "load_cell", self.sample_rate, GAUGE_CHANNELS, GAUGE_UNITS,
                                first_index, block)
        n = len(block)
        with self._lock:
            if self._next_index is not None and first_index != self._next_index:
                self._gaps += 1
                self._gap_in_period = True
                lost = first_index - self._next_index
                self._lost += max(lost, 0)
                self.get_logger().warning(f"daq: {'lost ' + str(lost) + ' samples' if lost > 0 else 'index went back'}"
                                          f" before sample {first_index} (overrun)")
            self._next_index = first_index + n
            self._last_first = first_index
            self._blocks += 1
            self._samples += n
            self._last_block_mono = time.monotonic()
            self._state = "running"
        if not self.context.ok():  # shutting down: the stream ends here
            return
        try:
            self._pub.publish(msg)
        except Exception:  # noqa: BLE001 - rclpy's RCLError when the context closed under us
            if self.context.ok():
                raise

    def _on_error(self, exc: BaseException):
        if not self.context.ok():
            return  # the publisher went away with the node at shutdown: not an acquisition error
        with self._lock:
            self._last_error = f"{type(exc).__name__}: {exc}"
            self._state = "error"
        self.get_logger().error(f"daq: acquisition stopped: {self._last_error}")

    def _publish_diagnostics(self):
        now_mono = time.monotonic()
        with self._lock:
            for eid in self._matcher.expire(self.get_clock().now().nanoseconds - EDGE_GRACE_NS):
                self._edge_missing_in_period = True
                self.get_logger().warning(f"daq: experiment {eid}: no trigger edge within +-0.5 s of its TRIGGER")
            mt = self._matcher
            stale = (self._state == "running" and self._last_block_mono is not None
                     and now_mono - self._last_block_mono > max(1.0, 3 * self.block_size / self.sample_rate))
            if self._state == "error":
                level, message = "ERROR", f"acquisition stopped: {self._last_error}"
            elif stale:
                level, message = "ERROR", f"no block for {now_mono - self._last_block_mono:.1f} s"
            elif self._gap_in_period:
                level, message = "WARN", f"lost samples: {self._lost} in {self._gaps} gap(s) so far"
            elif self._edge_missing_in_period:
                level, message = "WARN", f"{mt.experiments_without_edge} experiment(s) without a trigger edge"
            elif self._state == "armed":
                level, message = "WARN", f"armed, waiting for the start trigger on {self.trigger_source}"
            else:
                level, message = "OK", f"acquiring {self.sample_rate:g} S/s"
            values = {"backend": self.backend_name, "state": self._state, "sample_rate": self.sample_rate,
                      "block_size": self.block_size, "blocks_published": self._blocks,
                      "samples_published": self._samples, "gaps": self._gaps, "lost_samples": self._lost,
                      "last_first_index": self._last_first, "start_trigger": self.trigger_source or "",
                      "last_error": self._last_error, "edges_located": mt.edges_located,
                      "edges_unmatched": mt.edges_unmatched, "experiments_without_edge": mt.experiments_without_edge,
                      "last_edge_index": -1 if mt.last_edge_index is None else mt.last_edge_index}
            if isinstance(self.backend, FakeDaqBackend):
                start = self.backend.timeline_start_ns
                values["timeline_start_ns"] = -1 if start is None else start
            self._gap_in_period = self._edge_missing_in_period = False
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status("daq", "loadcell_daq", level, message, values)]
        self._diag_pub.publish(arr)

    def destroy_node(self):
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()
        return super().destroy_node()


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def main(args=None) -> int:
    return run_node(DaqNode, args, threads=1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
