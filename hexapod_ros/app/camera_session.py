"""The camera tracker's work without ROS: frames to poses (eq. 9), the error against the command, the calibration.

A :class:`CameraSession` takes each frame through :func:`hexapod_ros.core.tracking.detect_board`. A frame without a
trustworthy pose is counted with its reason. With a hand-eye calibration the platform's pose in ``base`` follows by
eq. 9, ``T_P/B = T_Cam/B T_Ch/Cam T_P/Ch``, and, with a set-up, its difference from the commanded platform pose
(:class:`CommandedPoses`, the setpoint stream through the set-up's home and datum), with the running RMSE over the
last ``window`` frames. Without one, the eye-to-hand calibration pairs the commanded platform pose with the board
pose (:meth:`CameraSession.take_sample`), solves AX = XB (:meth:`CameraSession.compute`) and writes it
(:meth:`CameraSession.save`), after which the session tracks in ``base``. Times are integer nanoseconds.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from hexapod_ros.core.tracking import (BoardPose, BoardSpec, Camera, HandEye, TrackingError, commanded_platform_pose,
                                       detect_board, eye_to_hand, invert, matrix_to_pose, platform_pose, pose_errors)
from hexapod_ros.io.camera_files import write_handeye_file

__all__ = ["CameraSession", "CommandedPoses", "Frame", "commanded_platform_in_base", "ERROR_CHANNELS"]

#: channels of the tracked-minus-commanded pose (``~/pose_error``), units as the pose's
ERROR_CHANNELS = ("dx", "dy", "dz", "droll", "dpitch", "dyaw")


def commanded_platform_in_base(setup, datum_pose) -> np.ndarray:
    """:func:`hexapod_ros.core.tracking.commanded_platform_pose` with the set-up's home and datum."""
    return commanded_platform_pose(setup.platform_home_in_base, setup.motion_datum_in_platform, datum_pose)


class CommandedPoses:
    """The commanded datum poses of the setpoint stream, block by block, each sample with the time it is due (the
    last ``maxlen`` blocks). :meth:`wait_for` lets a reader wait for a block that is due but still on its way."""

    def __init__(self, maxlen: int = 2000):
        self._cond = threading.Condition()
        self._blocks: deque = deque(maxlen=maxlen)  # (t0_ns, period_ns, poses (N, 6))

    def add(self, t0_ns: int, sample_rate: float, poses) -> None:
        """A block of poses (N, 6), sample 0 due at ``t0_ns``."""
        poses = np.array(poses, dtype=float).reshape(-1, 6)
        if poses.shape[0] == 0:
            return
        with self._cond:
            self._blocks.append((int(t0_ns), 1e9 / sample_rate, poses))
            self._cond.notify_all()

    def last_due_ns(self) -> int | None:
        """When the last sample received is due (None before any)."""
        with self._cond:
            if not self._blocks:
                return None
            t0, period, poses = self._blocks[-1]
            return t0 + int(round((poses.shape[0] - 1) * period))

    def wait_for(self, t_ns: int, timeout_s: float, stream_gap_s: float = 1.0) -> bool:
        """Wait (at most ``timeout_s``) until a sample due at or after ``t_ns`` has arrived, while the stream runs
        (its last sample is due less than ``stream_gap_s`` before ``t_ns``); True when ``t_ns`` is covered."""
        def covered_or_idle():
            last = self.last_due_ns()
            return last is None or last >= t_ns or last < t_ns - stream_gap_s * 1e9
        with self._cond:
            self._cond.wait_for(covered_or_idle, timeout=timeout_s)
        last = self.last_due_ns()
        return last is not None and last >= t_ns

    def at(self, t_ns: int) -> np.ndarray:
        """The datum pose commanded at ``t_ns`` (the last sample due by then), or home before any command."""
        with self._cond:
            for t0, period, poses in reversed(self._blocks):
                if t0 <= t_ns:
                    i = int((t_ns - t0) // period)
                    i += t0 + round((i + 1) * period) <= t_ns  # the float division's rounding
                    i = min(i, poses.shape[0] - 1)
                    return poses[i].copy()
        return np.zeros(6)


@dataclass
class Frame:
    """A frame with a board pose: ``T_board`` in the camera; with a hand-eye calibration ``T_platform`` in base;
    with a set-up too, ``error`` (dx dy dz in base, then the roll pitch yaw of T_commanded^-1 T_tracked). Each
    stream's ``*_index`` counts the poses published on it."""

    stamp_ns: int
    T_board: np.ndarray
    board_index: int
    T_platform: np.ndarray | None = None
    platform_index: int | None = None
    error: np.ndarray | None = None
    error_index: int | None = None


class CameraSession:
    """See the module docstring."""

    def __init__(self, spec: BoardSpec, camera: Camera, *, handeye: HandEye | None = None, setup=None,
                 min_corners: int = 8, max_reprojection_px: float = 0.5, window: int = 300):
        self.spec, self.camera, self.handeye, self.setup = spec, camera, handeye, setup
        self.min_corners, self.max_reprojection_px = min_corners, max_reprojection_px
        self.commanded = CommandedPoses()
        self.samples: list = []  # (commanded platform in base, board in camera)
        self.result: HandEye | None = None
        self.last_board = None  # (stamp_ns, board in camera)
        self.stats = {"frames": 0, "poses": 0, "rejected": 0, "last_reason": ""}
        self._index = {"board": 0, "platform": 0, "error": 0}
        self._errors: deque = deque(maxlen=window)  # (translation^2 mm^2, rotation^2 deg^2) of the last frames

    def commanded_platform(self, t_ns: int) -> np.ndarray:
        """The platform in base (4 x 4) commanded at ``t_ns`` (needs the set-up)."""
        return commanded_platform_in_base(self.setup, self.commanded.at(t_ns))

    # ---------------------------------------------------------------------------------------------- frames
    def reject(self, reason: str) -> None:
        self.stats["rejected"] += 1
        self.stats["last_reason"] = reason

    def _next(self, stream: str) -> int:
        i = self._index[stream]
        self._index[stream] = i + 1
        return i

    def detect(self, image) -> BoardPose:
        return detect_board(image, self.spec, self.camera, min_corners=self.min_corners,
                            max_reprojection_px=self.max_reprojection_px)

    def process(self, stamp_ns: int, image) -> Frame | None:
        """One frame exposed at ``stamp_ns``: its poses, or None (counted with the reason) when it has none."""
        bp = self.detect(image)
        self.stats["frames"] += 1
        if not bp.ok:
            self.reject(bp.reason)
            return None
        self.last_board = (stamp_ns, bp.T)
        frame = Frame(stamp_ns, bp.T, self._next("board"))
        if self.handeye is None:
            return frame
        T = platform_pose(self.handeye.T_cam_in_base, bp.T, self.handeye.T_board_in_platform)
        frame.T_platform, frame.platform_index = T, self._next("platform")
        self.stats["poses"] += 1
        if self.setup is not None:
            C = self.commanded_platform(stamp_ns)
            dt, dr = pose_errors(T, C)
            err = matrix_to_pose(invert(C) @ T)
            err[:3] = dt
            frame.error, frame.error_index = err, self._next("error")
            self._errors.append((float(dt @ dt) * 1e6, dr * dr))
        return frame

    # ------------------------------------------------------------------------------------------ calibration
    def take_sample(self) -> tuple[bool, str]:
        """Pair the last board pose with the platform pose commanded when its frame was exposed."""
        if self.last_board is None or self.setup is None:
            return False, ("no board pose yet" if self.last_board is None
                           else "no setup_file: the commanded pose is unknown")
        t_ns, T_board = self.last_board
        self.samples.append((self.commanded_platform(t_ns), T_board))
        return True, f"sample {len(self.samples)} taken"

    def compute(self) -> tuple[bool, str]:
        """Solve the eye-to-hand calibration of the samples taken (refusing too few or degenerate ones)."""
        try:
            self.result = eye_to_hand([a for a, _ in self.samples], [b for _, b in self.samples])
        except TrackingError as exc:
            return False, str(exc)
        r = self.result
        return True, (f"{r.samples} samples: camera in base {np.round(matrix_to_pose(r.T_cam_in_base), 5).tolist()}, "
                      f"residual {r.rms_translation_mm:.3f} mm / {r.rms_rotation_deg:.4f} deg")

    def save(self, path: str) -> tuple[bool, str]:
        """Write the computed calibration to ``path`` and track in base with it from now on."""
        if self.result is None or not path:
            return False, ("nothing computed yet (~/compute)" if self.result is None
                           else "no handeye_file parameter to save to")
        write_handeye_file(path, self.result)
        self.handeye = self.result
        return True, f"saved {path}; tracking in base from now on"

    # ------------------------------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> tuple[str, str, dict]:
        """(level, message, values): WARN when calibrated but without a pose yet, or when every frame failed."""
        s = self.stats
        level = "OK" if s["poses"] or self.handeye is None else "WARN"
        if s["frames"] and s["rejected"] == s["frames"]:
            level = "WARN"
        win = np.array(list(self._errors)) if self._errors else np.zeros((1, 2))
        return level, s["last_reason"] or "tracking", {
            "frames": s["frames"], "poses": s["poses"], "rejected": s["rejected"], "last_reason": s["last_reason"],
            "rmse_translation_mm": float(np.sqrt(win[:, 0].mean())),
            "rmse_rotation_deg": float(np.sqrt(win[:, 1].mean())),
            "rmse_frames": len(self._errors), "samples": len(self.samples), "handeye": self.handeye is not None}
