"""The fake rig's motion controller in an offline campaign (``hexapod-sysid simulate --measured``): the commanded
datum poses played through the fake DMC-40x0's per-axis closed loop, recorded as ``/hexapod/measured_pose``.

Per axis, exactly the equations of :class:`hexapod_ros.hardware.fake_galil.AxisModel` as ``FakeGalil._step``
steps them, at the controller's true servo period (``TM 1000``: 976.5625 us, DMC-40x0 User Manual: "TM1000
actually specifies a servo update rate of 976 us"; :func:`hexapod_ros.hardware.galil_timebase.servo_period_s`):

    e_n = ref_n - enc(L_{n-1}),  I_n = I_{n-1} + e_n,  f_n = clip(kp e_n + kd (e_n - e_{n-1}) + ki I_n),
    v_n = clip(v_{n-1} + (f_n - c v_{n-1}) / m T),  L_n = L_{n-1} + v_n T,  enc(L) = floor(L cpm + 1/2)

with the reference ``ref`` the commanded actuator lengths (inverse kinematics) in counts, linear between the
setpoint samples (contour mode executes each CD segment as linear increments). This is a direct time-domain
simulation of those equations (a loop over servo samples, the encoder's quantisation and the clamps included),
not a transfer-function approximation. The measured motion is the encoder (quantised) lengths through forward
kinematics, one sample per servo sample (``first_index`` = servo samples since the campaign's clock origin,
``sample_rate`` 1 / servo period, stamps from the sample number); the true motion (unquantised lengths) drives
the wrench.
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.contract import MEASURED_POSE_TOPIC, SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_UNITS
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.kinematics import Datum, forward_kinematics, inverse_kinematics, pose_jacobian
from hexapod_ros.hardware.fake_galil import AxisModel
from hexapod_ros.hardware.galil_timebase import servo_period_s
from hexapod_ros.app.measured_input import lagrange4

__all__ = ["ServoPlayback"]

_NS = 1_000_000_000


class ServoPlayback:
    """Plays datum poses through the fake controller's closed loop and records the measured pose.

    Use as ``simulate_campaign(..., motion=ServoPlayback(setup, origin_ns=CLOCK_ORIGIN_NS))``: each call
    ``(writer, experiment_id, poses, fs, trigger_ns)`` writes that experiment's measured poses (the stream runs on
    across the campaign, holding home in between) and its TriggerEdge on ``/hexapod/measured_pose``, and returns
    the true datum poses on the setpoint grid (for the wrench)."""

    def __init__(self, setup, *, origin_ns: int, tm_us: float = 1000.0, bandwidth_hz: float = 40.0,
                 hexapod=None, pre_s: float = 0.2, settle_s: float = 0.4, block_size: int = 128):
        self.hexapod = hexapod if hexapod is not None else load_hexapod()
        self.datum = Datum.of(self.hexapod, setup.motion_datum_in_platform)
        self.T = servo_period_s(tm_us)
        self.model = AxisModel.of(self.hexapod, self.T, bandwidth_hz=bandwidth_hz)
        act = self.hexapod.actuator
        self.cpm = act.encoder_counts_per_rev / act.screw_lead
        self.L_home = inverse_kinematics(self.datum, np.zeros((1, 6)))[0]
        self._J_home = pose_jacobian(self.datum, np.zeros((1, 6)))[0]
        self.origin_ns = int(origin_ns)
        self.pre_s, self.settle_s, self.block_size = float(pre_s), float(settle_s), int(block_size)
        self.next_index = 0

    @property
    def sample_rate(self) -> float:
        return 1.0 / self.T

    def closed_loop(self, ref_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(true lengths (n, 6) m, encoder lengths (n, 6) m)`` relative to home, from rest at home, for the
        reference ``ref_counts`` (n, 6) per servo sample."""
        m = self.model
        n = ref_counts.shape[0]
        L = np.zeros(6)
        v = np.zeros(6)
        integ = np.zeros(6)
        e_prev = np.zeros(6)
        true = np.empty((n, 6))
        enc = np.empty((n, 6))
        T, cpm = self.T, self.cpm
        for k in range(n):
            e = ref_counts[k] - np.floor(L * cpm + 0.5)
            integ += e
            f = np.clip(m.kp * e + m.kd * (e - e_prev) + m.ki * integ, -m.max_force, m.max_force)
            e_prev = e
            v = np.clip(v + (f - m.viscous * v) / m.mass * T, -m.max_speed, m.max_speed)
            L = L + v * T
            true[k] = L
            enc[k] = np.floor(L * cpm + 0.5) / cpm
        return true, enc

    def _poses(self, lengths_rel: np.ndarray) -> np.ndarray:
        L = lengths_rel + self.L_home[None]
        guess = np.linalg.solve(self._J_home, lengths_rel.T).T
        return forward_kinematics(self.datum, L, initial=guess)

    def __call__(self, writer, experiment_id: str, poses: np.ndarray, fs: float, trigger_ns: int) -> np.ndarray:
        poses = np.asarray(poses, dtype=float)
        t_sp = np.arange(poses.shape[0]) / fs
        lengths = inverse_kinematics(self.datum, poses) - self.L_home[None]
        # servo sample n is at origin + n T; the trigger falls `frac` samples before servo sample n_trig
        u = (trigger_ns - self.origin_ns) * 1e-9 / self.T
        n_trig = int(np.ceil(u - 1e-9))
        frac = min(max(n_trig - u, 0.0), np.nextafter(1.0, 0.0))
        n0 = max(self.next_index, n_trig - int(round(self.pre_s / self.T)))
        n1 = n_trig + int(np.ceil((t_sp[-1] + self.settle_s) / self.T))
        t = (np.arange(n0, n1) - n_trig + frac) * self.T              # s rel. TRIGGER
        ref = np.stack([np.interp(t, t_sp, lengths[:, a], left=0.0, right=lengths[-1, a]) for a in range(6)], 1)
        true, enc = self.closed_loop(ref * self.cpm)
        measured = self._poses(enc)
        if n0 > self.next_index:                                        # at rest at home since the last one
            self._write(writer, self.next_index, np.zeros((n0 - self.next_index, 6)))
        self._write(writer, n0, measured)
        self.next_index = n1
        writer.write_trigger_edge(trigger_ns, experiment_id, MEASURED_POSE_TOPIC, n_trig, frac)
        true_poses = self._poses(true)
        played, _ = lagrange4(float(t[0]), 1.0 / self.T, true_poses, None, t_sp)
        return played

    def _write(self, writer, first_index: int, data: np.ndarray) -> None:
        stamp0 = self.origin_ns + round(first_index * self.T * _NS)
        writer.write_blocks(MEASURED_POSE_TOPIC, stamp0, self.sample_rate, SETPOINT_CHANNELS,
                            SETPOINT_UNITS, SETPOINT_FRAME, data, first_index, self.block_size)
