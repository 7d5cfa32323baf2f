"""The platform IMU in an offline campaign (``hexapod-sysid simulate --imu``): ``/imu/data`` for the motion the
platform played, from the fake IMU of the live rig (:class:`hexapod_ros.hardware.imu.FakeImu`, Bosch BMI088-like
noise and bias, data sheet BST-BMI088-DS001 section 1) on its own sample clock.

The truth fed to the fake IMU is the poses the wrench of the campaign follows (the commanded poses, or the true
poses of :class:`hexapod_ros.app.servo_playback.ServoPlayback` with ``--measured``), on a uniform grid at the design's
setpoint rate counted from the campaign's clock origin, home (at rest) between experiments. They are turned into
actuator lengths (inverse kinematics), the fake controller's truth format, and the fake IMU does the rest: forward
kinematics, 9-point Fornberg derivatives at the truth's samples, the rigid-body equations of
:mod:`hexapod_ros.core.imu_kinematics` (lever arm, gravity: an IMU at rest reads +g up, REP-145), the BMI088's
digital low-pass (``accel_bandwidth``, ``gyro_bandwidth``; default the BMI088's for the rate: 145 Hz and 47 Hz at
400 Hz, data sheet section 4.4.1 and register 0x10), sampled at its own instants, white noise and a constant bias
per axis. The low-pass lags (at low frequency ~1.5 ms accelerometer, ~4.8 ms gyro): part of the IMU, as on the
rig. Its clock starts ``phase_s`` after the origin (default 0.617 of an IMU sample: a phase unrelated to the
setpoints) and runs on across the campaign; each sample is written stamped with its own time.
"""
from __future__ import annotations

import math

import numpy as np

from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.hardware.imu import BMI088_NOISE, FakeImu, ImuConfigError
from hexapod_ros.app.measured_input import lagrange4

__all__ = ["ImuPlayback", "DEFAULT_IMU_RATE"]

DEFAULT_IMU_RATE = 400.0  # Hz, a BMI088 output data rate (accelerometer 12.5 .. 1600 Hz, gyro 100 .. 2000 Hz)
_NS = 1_000_000_000
_BLOCK = 4096             # truth samples per push


class ImuPlayback:
    """Records ``/imu/data`` across a simulated campaign.

    Use as ``simulate_campaign(..., imu=ImuPlayback(setup, origin_ns=CLOCK_ORIGIN_NS))``: each call
    ``(writer, until_ns, trigger_ns, played, fs)`` records the IMU up to ``until_ns`` with the experiment's played
    datum poses (n, 6), sample i at ``trigger_ns + i / fs``, and the platform at home elsewhere."""

    def __init__(self, setup, *, origin_ns: int, rate: float = DEFAULT_IMU_RATE, phase_s: float | None = None,
                 seed: int = 0, noise=BMI088_NOISE, hexapod=None, accel_bandwidth: float | None = None,
                 gyro_bandwidth: float | None = None):
        if setup.imu_in_platform is None:
            raise ImuConfigError("the set-up has no imu_in_platform (the IMU's pose in platform): no IMU to simulate")
        self.hexapod = hexapod if hexapod is not None else load_hexapod()
        self.datum = Datum.of(self.hexapod, setup.motion_datum_in_platform)
        self.L_home = inverse_kinematics(self.datum, np.zeros((1, 6)))[0]
        self.origin_ns = int(origin_ns)
        self.imu = FakeImu(self.hexapod, setup.imu_in_platform, setup.motion_datum_in_platform, setup.gravity,
                           noise=noise, seed=seed, accel_bandwidth=accel_bandwidth, gyro_bandwidth=gyro_bandwidth)
        self.imu.configure(rate)
        phase = 0.617 / self.imu.rate if phase_s is None else float(phase_s)
        if not 0.0 <= phase < 1.0 / self.imu.rate:
            raise ImuConfigError(f"phase_s: expected 0 <= phase < one IMU sample ({1.0 / self.imu.rate:g} s), "
                                 f"got {phase:g}")
        self._runs: list = []
        self.imu.start(self._runs.append, start_ns=self.origin_ns + round(phase * _NS))
        self.truth_rate: float | None = None
        self.next_index = 0          # next truth sample (grid origin_ns + g / truth_rate)
        self.samples_written = 0

    def __call__(self, writer, until_ns: int, trigger_ns: int, played: np.ndarray, fs: float) -> None:
        fs = float(fs)
        if self.truth_rate is None:
            self.truth_rate = fs
        elif fs != self.truth_rate:
            raise ImuConfigError(f"the experiments' setpoint rates differ ({self.truth_rate:g} and {fs:g} Hz)")
        played = np.asarray(played, dtype=float)
        g_end = math.floor((int(until_ns) - self.origin_ns) * 1e-9 * fs)
        t_rel0 = (int(trigger_ns) - self.origin_ns) * 1e-9            # s from the origin to played sample 0
        t_last = t_rel0 + (played.shape[0] - 1) / fs
        for a in range(self.next_index, g_end, _BLOCK):
            g = np.arange(a, min(a + _BLOCK, g_end))
            t = g / fs
            poses = np.zeros((g.size, 6))
            inside = (t >= t_rel0) & (t <= t_last)
            if inside.any():                                           # exact at the grid when trigger is on it
                q, lost = lagrange4(0.0, fs, played, None, t[inside] - t_rel0)
                if lost.any():                                         # the record's first and last samples
                    tq = t[inside][lost] - t_rel0
                    q[lost] = np.stack([np.interp(tq, np.arange(played.shape[0]) / fs, played[:, c])
                                        for c in range(6)], axis=1)
                poses[inside] = q
            lengths = inverse_kinematics(self.datum, poses)
            self.imu.push_truth(int(g[0]), fs, self.origin_ns + round(int(g[0]) * _NS / fs), lengths)
            self._write(writer)
        self.next_index = max(self.next_index, g_end)

    def _write(self, writer) -> None:
        for run in self._runs:
            for t, f, w in zip(run.t_ns, run.specific_force, run.angular_rate):
                writer.write_imu(int(t), f, w)
            self.samples_written += len(run)
        self._runs.clear()
