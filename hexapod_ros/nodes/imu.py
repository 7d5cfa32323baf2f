"""The imu node: a platform-mounted IMU on ``/imu/data`` (contract v2, "Optional topics").

Run it with ``imu`` (console script) or ``python -m hexapod_ros.nodes.imu``; parameters: :data:`PARAMETERS`. Only
the fake backend exists (:class:`~hexapod_ros.hardware.imu.FakeImu`, fed by the fake controller's
``/fake/actuator_truth``; no driver for a real IMU here: one implements :class:`~hexapod_ros.hardware.imu.ImuBackend`).

Interfaces:
    subscription ``/fake/actuator_truth`` (hexapod_msgs/SampleBlock a1..a6, m; servo-sample indexed, stamps on
        CLOCK_MONOTONIC: :mod:`hexapod_ros.hardware.fake_timeline`).
    publisher ``/imu/data`` (sensor_msgs/Imu; reliable, depth 5000: 25 s at 200 Hz, for a recorder that falls
        behind): one message per sample,
        frame_id ``imu``, stamped with its sample time on the ROS clock (the IMU's CLOCK_MONOTONIC sample time plus
        ROS time minus CLOCK_MONOTONIC, taken once at start); linear_acceleration the specific force (+g up at
        rest, REP-145) and angular_velocity, both in the imu frame; their covariances diagonal, the white noise's
        variance per sample (the bias is not in them); orientation unknown (orientation_covariance[0] = -1).
    publisher ``/diagnostics``: status ``imu`` (hardware_id ``fake_imu``): OK while samples flow; WARN while
        waiting for the truth or after lost samples (truth gaps) in the last period; ERROR after bad truth or
        when the truth stopped for 1 s. Keys: backend, rate_hz, samples_published, samples_lost, truth_gaps,
        truth_samples, last_sample_index, imu_in_platform, accel_std, gyro_std, rate_error_ppm, accel_bandwidth_hz,
        gyro_bandwidth_hz, last_error.
"""
from __future__ import annotations

import sys
import threading
import time

from hexapod_msgs.msg import SampleBlock
from rclpy.node import Node
from sensor_msgs.msg import Imu

from hexapod_ros.contract import (ACTUATOR_CHANNELS, ACTUATOR_UNITS, DIAGNOSTICS_TOPIC, IMU_FRAME, IMU_TOPIC,
                                  TRUTH_TOPIC, relative)
from hexapod_ros.hardware.backend import OwnsBackend
from hexapod_ros.hardware.fake_timeline import now_ns
from hexapod_ros.hardware.imu import BMI088_NOISE, FakeImu, ImuConfigError, ImuError, ImuNoise, ImuSamples
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.setup import check_setup_matches, load_setup
from hexapod_ros.nodes.common import (Diagnostics, ParameterError, SampleBlockError, declare_parameters,
                                      follow_period, parse_sample_block, qos, run_node, stamp_at)

__all__ = ["ImuNode", "main", "PARAMETERS"]

PARAMETERS = {
    "backend": ("fake", f"'fake' (FakeImu, fed by {TRUTH_TOPIC})"),
    "setup_file": ("", "the set-up YAML (gravity, motion_datum_in_platform, imu_in_platform), required; a set-up "
                       "without imu_in_platform is refused"),
    "hexapod_config": ("", "hexapod YAML ('' = config/hexapod.yaml)"),
    "rate_hz": (400.0, "output data rate, 1 .. 2000 Hz"),
    "accel_noise_density": (BMI088_NOISE.accel_density, "m/s^2/sqrt(Hz) (BMI088: 160 ug/sqrt(Hz))"),
    "gyro_noise_density": (BMI088_NOISE.gyro_density, "rad/s/sqrt(Hz) (BMI088: 0.014 deg/s/sqrt(Hz))"),
    "accel_bias": (BMI088_NOISE.accel_bias, "bias standard deviation per axis, m/s^2 (BMI088: 20 mg)"),
    "gyro_bias": (BMI088_NOISE.gyro_bias, "bias standard deviation per axis, rad/s (BMI088: 1 deg/s)"),
    "rate_error_ppm": (0.0, "the IMU clock's rate error, ppm"),
    "accel_bandwidth_hz": (0.0, "accelerometer low-pass -3 dB, Hz (0: the BMI088's for rate_hz, 145 Hz at 400 Hz)"),
    "gyro_bandwidth_hz": (0.0, "gyro low-pass -3 dB, Hz (0: the BMI088's for rate_hz, 47 Hz at 400 Hz)"),
    "seed": (0, "noise and bias seed"),
    "diagnostics_period_s": (1.0, f"period of {DIAGNOSTICS_TOPIC}, s"),
}

#: (lo excluded, hi, unit[, lo included]) of the numeric parameters
RANGES = {"rate_hz": (0, 2000.0, "Hz"), "diagnostics_period_s": (0, 3600.0, "s"),
          "accel_noise_density": (0, 1.0, "m/s^2/sqrt(Hz)", True),
          "gyro_noise_density": (0, 0.1, "rad/s/sqrt(Hz)", True), "accel_bias": (0, 10.0, "m/s^2", True), "gyro_bias": (0, 1.0, "rad/s", True),
          "rate_error_ppm": (-1000.0, 1000.0, "ppm", True), "accel_bandwidth_hz": (0, 1000.0, "Hz", True),
          "gyro_bandwidth_hz": (0, 1000.0, "Hz", True)}
#: settable at run time (``ros2 param set``); the rest is read-only
WRITABLE = ("diagnostics_period_s",)


class ImuNode(OwnsBackend, Node):
    def __init__(self, **kwargs):
        super().__init__("imu", **kwargs)
        try:
            self._setup()
        except (ParameterError, ValueError, ImuError, OSError) as exc:
            self.get_logger().error(str(exc))
            self.destroy_node()
            raise ParameterError(str(exc)) if not isinstance(exc, ParameterError) else exc

    def _setup(self):
        p = declare_parameters(self, PARAMETERS, RANGES, WRITABLE)
        if p["backend"] != "fake":
            raise ParameterError(f"parameter 'backend': expected 'fake' (no real IMU driver in this project), got "
                                 f"{p['backend']!r}")
        if not p["setup_file"]:
            raise ParameterError("parameter 'setup_file': the IMU needs the set-up YAML (imu_in_platform)")
        try:
            setup = load_setup(p["setup_file"])
            hexapod = load_hexapod(p["hexapod_config"] or None)
            check_setup_matches(setup, hexapod, p["setup_file"])
        except (ConfigError, OSError) as exc:
            raise ParameterError(f"parameters 'setup_file' / 'hexapod_config': {exc}") from None
        if setup.imu_in_platform is None:
            raise ParameterError(f"parameter 'setup_file': {p['setup_file']} has no imu_in_platform (the IMU's pose "
                                 "in platform, [x, y, z, roll, pitch, yaw]); add it to the set-up")
        self.imu_in_platform = setup.imu_in_platform
        self.noise = ImuNoise(p["accel_noise_density"], p["gyro_noise_density"], p["accel_bias"], p["gyro_bias"])
        try:
            self.backend = FakeImu(hexapod, setup.imu_in_platform, setup.motion_datum_in_platform, setup.gravity,
                                   noise=self.noise, rate_error_ppm=p["rate_error_ppm"], seed=p["seed"],
                                   accel_bandwidth=p["accel_bandwidth_hz"] or None,
                                   gyro_bandwidth=p["gyro_bandwidth_hz"] or None)
            self.backend.configure(p["rate_hz"])
        except ImuConfigError as exc:
            raise ParameterError(f"IMU configuration: {exc}") from None
        self.rate = self.backend.rate
        sa, sg = self.noise.std(self.rate)
        self._acc_cov = [sa * sa, 0.0, 0.0, 0.0, sa * sa, 0.0, 0.0, 0.0, sa * sa]
        self._gyro_cov = [sg * sg, 0.0, 0.0, 0.0, sg * sg, 0.0, 0.0, 0.0, sg * sg]

        self._lock = threading.Lock()
        self._published = 0
        self._last_index = -1
        self._lost_reported = 0
        self._last_truth_mono: float | None = None
        self._last_error = ""
        self._pub = self.create_publisher(Imu, relative(IMU_TOPIC), qos(IMU_TOPIC))
        self._diagnostics = Diagnostics(self, "imu", "fake_imu")
        self.create_subscription(SampleBlock, relative(TRUTH_TOPIC), self._on_truth, qos(TRUTH_TOPIC))
        follow_period(self, self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics))
        self.offset_ns = self.get_clock().now().nanoseconds - now_ns()  # ROS time - CLOCK_MONOTONIC, once
        self.backend.start(self._on_samples)
        b = self.backend
        self.get_logger().info(f"imu: fake, {self.rate:g} Hz (low-pass {b.accel_bandwidth:g} Hz accelerometer, "
                               f"{b.gyro_bandwidth:g} Hz gyro), at {self.imu_in_platform.tolist()} in platform")

    def _on_truth(self, msg):
        try:
            L = parse_sample_block(msg, ACTUATOR_CHANNELS, ACTUATOR_UNITS)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if self._last_truth_mono is None and abs(stamp - now_ns()) > 30e9:
                raise ImuError(f"header.stamp {stamp} ns is {(stamp - now_ns()) * 1e-9:.3g} s from CLOCK_MONOTONIC "
                               "now: the truth must be stamped on the fake rig's clock (fake_timeline)")
            self.backend.push_truth(int(msg.first_index), msg.sample_rate, stamp, L)
        except (SampleBlockError, ImuError) as exc:
            with self._lock:
                first = not self._last_error
                self._last_error = f"{TRUTH_TOPIC}: {exc}"
            if first:
                self.get_logger().error(f"imu: refused {TRUTH_TOPIC} block {msg.first_index}: {exc}")
            return
        with self._lock:
            self._last_truth_mono = time.monotonic()

    def _on_samples(self, s: ImuSamples):
        if not self.context.ok():
            return
        for i in range(len(s)):
            m = Imu()
            m.header.stamp = stamp_at(int(s.t_ns[i]) + self.offset_ns)
            m.header.frame_id = IMU_FRAME
            m.orientation_covariance[0] = -1.0
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = \
                (float(v) for v in s.specific_force[i])
            m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in s.angular_rate[i])
            m.linear_acceleration_covariance = self._acc_cov
            m.angular_velocity_covariance = self._gyro_cov
            self._pub.publish(m)
        with self._lock:
            self._published += len(s)
            self._last_index = s.first_index + len(s) - 1

    def _publish_diagnostics(self):
        b = self.backend
        now = time.monotonic()
        with self._lock:
            lost_now = b.samples_lost - self._lost_reported
            self._lost_reported = b.samples_lost
            stale = self._last_truth_mono is not None and now - self._last_truth_mono > 1.0
            if self._last_error:
                level, message = "ERROR", self._last_error
            elif stale:
                level, message = "ERROR", f"no {TRUTH_TOPIC} for {now - self._last_truth_mono:.1f} s"
            elif self._last_truth_mono is None:
                level, message = "WARN", f"waiting for {TRUTH_TOPIC} (the fake controller's true motion)"
            elif lost_now:
                level, message = "WARN", f"lost {lost_now} samples (gaps in the truth); {b.samples_lost} so far"
            else:
                level, message = "OK", f"{self.rate:g} Hz"
            sa, sg = self.noise.std(self.rate)
            values = {"backend": "fake", "rate_hz": self.rate, "samples_published": self._published,
                      "samples_lost": b.samples_lost, "truth_gaps": b.truth_gaps, "truth_samples": b.truth_samples,
                      "last_sample_index": self._last_index, "imu_in_platform": self.imu_in_platform.tolist(),
                      "accel_std": sa, "gyro_std": sg, "rate_error_ppm": b.rate_error_ppm,
                      "accel_bandwidth_hz": b.accel_bandwidth, "gyro_bandwidth_hz": b.gyro_bandwidth,
                      "last_error": self._last_error}
        self._diagnostics.publish(level, message, values)


def main(args=None) -> int:
    return run_node(ImuNode, args, threads=1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
