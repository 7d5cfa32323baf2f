"""The camera tracker node: the platform's pose in ``base`` from a ChArUco board seen by a fixed camera (eq. 9).

    ros2 run hexapod_ros camera_tracker --ros-args -p backend:=pylon -p camera_file:=cam.yaml -p handeye_file:=he.yaml
    ros2 run hexapod_ros camera_tracker --ros-args -p backend:=synthetic -p setup_file:=config/setup_dry_cylinder.yaml

Every frame goes through :func:`hexapod_ros.core.tracking.detect_board`; a frame without a trustworthy pose (no
board, too few or collinear corners, blurred, saturated, a large reprojection error) publishes nothing but is counted
in ``/diagnostics`` with its reason. With a hand-eye calibration (``handeye_file``) the platform pose in ``base``
follows by eq. 9 and is published on ``~/pose`` (geometry_msgs/PoseStamped, frame ``base``) and, as a SampleBlock of
``x y z roll pitch yaw`` (the platform in base, R = Rz Ry Rx), on ``~/platform_pose`` (one sample per frame with
a pose, stamped at the frame; ``first_index`` counts the poses published); the difference from the
commanded platform pose (from ``/hexapod/setpoint`` and the set-up) on ``~/pose_error`` (SampleBlock ``dx dy dz
droll dpitch dyaw``), with the running RMSE in translation (mm) and rotation (deg) over the last 300 frames in ``/diagnostics``. Without
one, the board pose in the camera is published on ``~/board_pose`` and the calibration services collect samples:
``~/take_sample`` pairs the latest commanded platform pose with the latest board pose, ``~/compute`` solves the
eye-to-hand calibration (refusing too few or degenerate samples with the reason), ``~/save`` writes it to
``handeye_file`` (std_srvs/Trigger each, as easy_handeye2 does).

Backends (parameter ``backend``): ``opencv`` (``source``: device index or video path), ``folder`` (``source``: a
folder of images), ``pylon`` (a Basler camera, ``source``: serial; needs ``pypylon``), ``synthetic`` (the fake: the
board rendered at the platform pose commanded ``synthetic_delay_s`` earlier, through the Basler 5 MP model or
``camera_file``, with the camera and board placed by ``synthetic_handeye_file`` or a default geometry).
"""
from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from hexapod_msgs.msg import SampleBlock
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from hexapod_ros.core.tracking import (BoardSpec, Camera, HandEye, TrackingError, commanded_platform_pose,
                                       detect_board, eye_to_hand, invert, matrix_to_pose, platform_pose,
                                       pose_errors)
from hexapod_ros.nodes.common import (POSE_CHANNELS, POSE_UNITS, ParameterError, SampleBlockError, declare_parameters,
                                      diagnostic_status, make_sample_block, parse_sample_block, run_node, stamp_at,
                                      stream_qos)

__all__ = ["CameraTrackerNode", "main", "commanded_platform_in_base", "default_rig_geometry", "load_camera_file",
           "load_handeye_file"]

PARAMETERS = {
    "backend": ("synthetic", "opencv | folder | pylon | synthetic"),
    "source": ("", "opencv: device index or video; folder: a folder of images; pylon: camera serial"),
    "rate_hz": (30.0, "frames per second asked of the camera"),
    "camera_file": ("", "YAML with K (3 x 3), dist (5) and size [w, h] ('' with synthetic: the Basler 5 MP model)"),
    "handeye_file": ("", "YAML of the eye-to-hand calibration (T_cam_in_base, T_board_in_platform); written by ~/save"),
    "setup_file": ("", "the contract's set-up YAML: to turn the commanded datum pose into the platform pose"),
    "squares_x": (9, "board columns"), "squares_y": (7, "board rows"),
    "square_m": (0.030, "board square, m"), "marker_m": (0.022, "board marker, m"),
    "dictionary": ("DICT_5X5_100", "ArUco dictionary"),
    "min_corners": (8, "fewest ChArUco corners for a pose"),
    "max_reprojection_px": (0.5, "largest RMS reprojection error for a pose, px"),
    "synthetic_delay_s": (0.0, "synthetic: the rendered platform follows its command this much later"),
    "synthetic_noise": (3.0, "synthetic: image noise, grey levels"),
    "synthetic_handeye_file": ("", "synthetic: the true camera and board placement ('' = the default geometry)"),
    "diagnostics_period_s": (1.0, "s"),
}


def default_rig_geometry() -> HandEye:
    """The fake rig's camera and board placement, ``config/handeye_fake.yaml`` [chosen]."""
    from hexapod_ros.io.config import config_dir
    return load_handeye_file(config_dir() / "handeye_fake.yaml")


def load_camera_file(path) -> Camera:
    try:
        d = yaml.safe_load(Path(path).read_text())
        return Camera(np.asarray(d["K"], dtype=float), np.asarray(d["dist"], dtype=float), tuple(d["size"]))
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"parameter 'camera_file' {path}: {exc}") from None


def load_handeye_file(path) -> HandEye:
    try:
        return HandEye.from_dict(yaml.safe_load(Path(path).read_text()))
    except (OSError, yaml.YAMLError, TypeError, ValueError) as exc:
        raise ParameterError(f"parameter 'handeye_file' {path}: {exc}") from None


def commanded_platform_in_base(setup, datum_pose) -> np.ndarray:
    """:func:`hexapod_ros.core.tracking.commanded_platform_pose` with the set-up's home and datum."""
    return commanded_platform_pose(setup.platform_home_in_base, setup.motion_datum_in_platform, datum_pose)


class CameraTrackerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("camera_tracker", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS)
        try:
            self.spec = BoardSpec(p["squares_x"], p["squares_y"], p["square_m"], p["marker_m"], p["dictionary"])
        except ValueError as exc:
            raise ParameterError(f"board parameters: {exc}") from None
        if p["rate_hz"] <= 0 or not math.isfinite(p["rate_hz"]):
            raise ParameterError(f"parameter 'rate_hz': expected > 0, got {p['rate_hz']}")
        self.camera = load_camera_file(p["camera_file"]) if p["camera_file"] else None
        self.setup = None
        if p["setup_file"]:
            from hexapod_ros.io.setup import load_setup
            try:
                self.setup = load_setup(p["setup_file"])
            except (OSError, ValueError) as exc:
                raise ParameterError(f"parameter 'setup_file': {exc}") from None
        self.handeye = load_handeye_file(p["handeye_file"]) if p["handeye_file"] and Path(
            p["handeye_file"]).exists() else None
        self._lock = threading.Lock()
        self._commanded: deque = deque(maxlen=20000)  # (due_ns, datum pose (6,))
        self._samples: list = []
        self._last_board = None
        self._result: HandEye | None = None
        self._index = {"board": 0, "platform": 0, "error": 0}  # first_index of each stream (poses published)
        self._stats = {"frames": 0, "poses": 0, "rejected": 0, "last_reason": ""}
        self._err_window: deque = deque(maxlen=300)  # (translation^2 mm^2, rotation^2 deg^2) of the last frames
        if p["backend"] not in ("opencv", "folder", "pylon", "synthetic"):
            raise ParameterError(f"parameter 'backend': expected opencv, folder, pylon or synthetic, got "
                                 f"{p['backend']!r}")
        if self.camera is None and p["backend"] != "synthetic":
            raise ParameterError("parameter 'camera_file': the camera's intrinsics are needed (hexapod-track "
                                 "calibrate-camera writes them)")
        self.backend = self._open_backend()
        self._pose_pub = self.create_publisher(PoseStamped, "~/pose", 10)
        self._pp_pub = self.create_publisher(SampleBlock, "~/platform_pose", stream_qos(100))
        self._err_pub = self.create_publisher(SampleBlock, "~/pose_error", stream_qos(100))
        self._board_pub = self.create_publisher(SampleBlock, "~/board_pose", stream_qos(100))
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(SampleBlock, "/hexapod/setpoint", self._on_setpoint, stream_qos(1000))
        other = MutuallyExclusiveCallbackGroup()
        self.create_timer(p["diagnostics_period_s"], self._diagnostics, callback_group=other)
        for name, cb in (("~/take_sample", self._on_take), ("~/compute", self._on_compute), ("~/save", self._on_save)):
            self.create_service(Trigger, name, cb, callback_group=other)
        # frames on a thread of their own, paced at rate_hz: a frame takes tens of milliseconds (more for the
        # synthetic camera's rendering), which would hold an executor thread and its timers
        self._stopping = threading.Event()
        self._capture = threading.Thread(target=self._capture_loop, daemon=True, name="camera-capture")
        self._capture.start()
        self.get_logger().info(f"ready: {p['backend']} camera {self.camera.size[0]} x {self.camera.size[1]}, board "
                               f"{self.spec.squares_x} x {self.spec.squares_y} {self.spec.dictionary}, hand-eye "
                               f"{'loaded' if self.handeye else 'none (calibration mode)'}")

    def _open_backend(self):
        from hexapod_ros.hardware import camera as hw
        b, src = self.p["backend"], self.p["source"]
        try:
            if b == "opencv":
                return hw.OpenCVCamera(int(src) if src.isdigit() else src or 0)
            if b == "folder":
                return hw.FolderCamera(src)
            if b == "pylon":
                return hw.PylonCamera(src)
            if b == "synthetic":
                if self.setup is None:
                    raise ParameterError("parameter 'setup_file': the synthetic camera follows the commanded pose")
                if self.camera is None:
                    self.camera = Camera.basler_5mp_6mm((-0.12, 0.05, 0.0005, -0.0003, 0.0))
                truth = (load_handeye_file(self.p["synthetic_handeye_file"]) if self.p["synthetic_handeye_file"]
                         else default_rig_geometry())
                return hw.SyntheticCamera(self.spec, self.camera, truth.T_cam_in_base, truth.T_board_in_platform,
                                          self._synthetic_pose, noise=self.p["synthetic_noise"])
        except hw.CameraError as exc:
            raise ParameterError(f"parameter 'backend' {b}: {exc}") from None
        raise ParameterError(f"parameter 'backend': expected opencv, folder, pylon or synthetic, got {b!r}")

    # ------------------------------------------------------------------------------------------- commands
    def _on_setpoint(self, msg: SampleBlock):
        try:
            x = parse_sample_block(msg, POSE_CHANNELS, POSE_UNITS)
        except SampleBlockError as exc:
            self.get_logger().warn(f"setpoint block ignored: {exc}")
            return
        t0 = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self._lock:
            for i, row in enumerate(x):
                self._commanded.append((t0 + int(round(i * 1e9 / msg.sample_rate)), row.copy()))

    def _commanded_at(self, t_ns: int):
        """The datum pose commanded at ``t_ns`` (the last sample due by then), or home before any command."""
        with self._lock:
            best = None
            for due, x in reversed(self._commanded):
                if due <= t_ns:
                    best = x
                    break
        return np.zeros(6) if best is None else best

    def _synthetic_pose(self):
        now = self.get_clock().now().nanoseconds - int(self.p["synthetic_delay_s"] * 1e9)
        return commanded_platform_in_base(self.setup, self._commanded_at(now))

    # ---------------------------------------------------------------------------------------------- frames
    def _capture_loop(self):
        period = 1.0 / self.p["rate_hz"]
        nxt = time.monotonic()
        while not self._stopping.is_set() and self.context.ok():
            try:
                self._frame()
            except Exception as exc:  # noqa: BLE001 - reported; the loop goes on (a shutdown ends it)
                if self._stopping.is_set() or not self.context.ok():
                    return
                self._reject(f"frame failed: {type(exc).__name__}: {exc}")
            nxt = max(nxt + period, time.monotonic())
            self._stopping.wait(max(0.0, nxt - time.monotonic()))

    def _frame(self):
        try:
            stamp_ns, img = self.backend.grab()
        except Exception as exc:  # noqa: BLE001 - a camera fault is reported, not raised into the executor
            self._reject(f"camera: {exc}")
            return
        # the backend's stamp: when the frame was exposed (the synthetic camera: when its pose was sampled), on the
        # system clock that the node's clock also reads
        bp = detect_board(img, self.spec, self.camera, min_corners=self.p["min_corners"],
                          max_reprojection_px=self.p["max_reprojection_px"])
        self._stats["frames"] += 1
        if not bp.ok:
            self._reject(bp.reason)
            return
        stamp = stamp_at(stamp_ns)
        self._last_board = (stamp_ns, bp.T)
        self._board_pub.publish(make_sample_block(stamp, "camera", self.p["rate_hz"], POSE_CHANNELS, POSE_UNITS,
                                                  self._next("board"), matrix_to_pose(bp.T)[None]))
        if self.handeye is None:
            return
        T = platform_pose(self.handeye.T_cam_in_base, bp.T, self.handeye.T_board_in_platform)
        pose = matrix_to_pose(T)
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, "base"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in T[:3, 3])
        q = _quaternion(T[:3, :3])
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q
        self._pose_pub.publish(msg)
        self._pp_pub.publish(make_sample_block(stamp, "base", self.p["rate_hz"], POSE_CHANNELS, POSE_UNITS,
                                               self._next("platform"), pose[None]))
        self._stats["poses"] += 1
        if self.setup is not None:
            C = commanded_platform_in_base(self.setup, self._commanded_at(stamp_ns))
            dt, dr = pose_errors(T, C)
            err = matrix_to_pose(invert(C) @ T)
            err[:3] = dt
            self._err_pub.publish(make_sample_block(stamp, "base", self.p["rate_hz"],
                                                    ("dx", "dy", "dz", "droll", "dpitch", "dyaw"), POSE_UNITS,
                                                    self._next("error"), err[None]))
            self._err_window.append((float(dt @ dt) * 1e6, dr * dr))

    def _next(self, stream: str) -> int:
        i = self._index[stream]
        self._index[stream] = i + 1
        return i

    def _reject(self, reason: str):
        self._stats["rejected"] += 1
        self._stats["last_reason"] = reason

    # -------------------------------------------------------------------------------------- calibration
    def _on_take(self, request, response):
        if self._last_board is None or self.setup is None:
            response.success, response.message = False, ("no board pose yet" if self._last_board is None
                                                         else "no setup_file: the commanded pose is unknown")
            return response
        t_ns, T_board = self._last_board
        self._samples.append((commanded_platform_in_base(self.setup, self._commanded_at(t_ns)), T_board))
        response.success, response.message = True, f"sample {len(self._samples)} taken"
        return response

    def _on_compute(self, request, response):
        try:
            self._result = eye_to_hand([a for a, _ in self._samples], [b for _, b in self._samples])
        except TrackingError as exc:
            response.success, response.message = False, str(exc)
            return response
        r = self._result
        response.success = True
        response.message = (f"{r.samples} samples: camera in base {np.round(matrix_to_pose(r.T_cam_in_base), 5).tolist()}, "
                            f"residual {r.rms_translation_mm:.3f} mm / {r.rms_rotation_deg:.4f} deg")
        return response

    def _on_save(self, request, response):
        if self._result is None or not self.p["handeye_file"]:
            response.success, response.message = False, ("nothing computed yet (~/compute)" if self._result is None
                                                         else "no handeye_file parameter to save to")
            return response
        Path(self.p["handeye_file"]).write_text(yaml.safe_dump(self._result.to_dict(), sort_keys=False))
        self.handeye = self._result
        response.success, response.message = True, f"saved {self.p['handeye_file']}; tracking in base from now on"
        return response

    def _diagnostics(self):
        s = self._stats
        level = "OK" if s["poses"] or self.handeye is None else "WARN"
        if s["frames"] and s["rejected"] == s["frames"]:
            level = "WARN"
        win = np.array(list(self._err_window)) if self._err_window else np.zeros((1, 2))
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [diagnostic_status(
            "camera_tracker", self.p["backend"], level, s["last_reason"] or "tracking",
            {"frames": s["frames"], "poses": s["poses"], "rejected": s["rejected"], "last_reason": s["last_reason"],
             "rmse_translation_mm": float(np.sqrt(win[:, 0].mean())), "rmse_rotation_deg": float(np.sqrt(win[:, 1].mean())),
             "rmse_frames": len(self._err_window),
             "samples": len(self._samples), "handeye": self.handeye is not None})]
        self._diag_pub.publish(arr)

    def destroy_node(self):
        if hasattr(self, "_stopping"):
            self._stopping.set()
            self._capture.join(timeout=5.0)
        if hasattr(self, "backend"):
            self.backend.close()
        return super().destroy_node()


def _quaternion(R: np.ndarray):
    """(x, y, z, w) of a rotation matrix."""
    from scipy.spatial.transform import Rotation
    return tuple(float(v) for v in Rotation.from_matrix(R).as_quat())


def main(args=None) -> int:
    return run_node(CameraTrackerNode, args, threads=2)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
