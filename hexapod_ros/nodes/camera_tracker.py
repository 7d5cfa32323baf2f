"""The camera tracker node: the platform's pose in ``base`` from a ChArUco board seen by a fixed camera (eq. 9).

    ros2 run hexapod_ros camera_tracker --ros-args -p backend:=pylon -p camera_file:=cam.yaml -p handeye_file:=he.yaml
    ros2 run hexapod_ros camera_tracker --ros-args -p backend:=synthetic -p setup_file:=config/setup_dry_cylinder.yaml

A thin shell around :class:`hexapod_ros.app.camera_session.CameraSession` (frames to poses, the error against the
command, the eye-to-hand calibration) and a camera of :func:`hexapod_ros.hardware.camera.open_camera`. A frame
without a trustworthy pose publishes nothing but is counted in ``/diagnostics`` with its reason. With a hand-eye
calibration (``handeye_file``) the platform pose in ``base`` goes out on ``~/pose`` (PoseStamped) and
``~/platform_pose`` (a SampleBlock of ``x y z roll pitch yaw``, one sample per frame with a pose, stamped at the
frame), its difference from the commanded platform pose (``/hexapod/setpoint`` and the set-up) on ``~/pose_error``
(``dx dy dz droll dpitch dyaw``). Without one, the board pose in the camera goes out on ``~/board_pose`` and the
std_srvs/Trigger services ``~/take_sample``, ``~/compute``, ``~/save`` (to ``handeye_file``) calibrate.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from functools import partial
from pathlib import Path

from geometry_msgs.msg import PoseStamped
from hexapod_msgs.msg import SampleBlock
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from std_srvs.srv import Trigger

from hexapod_ros.app.camera_session import ERROR_CHANNELS, CameraSession
from hexapod_ros.contract import SETPOINT_CHANNELS, SETPOINT_FRAME, SETPOINT_TOPIC, SETPOINT_UNITS, relative
from hexapod_ros.core.tracking import BoardSpec, Camera, matrix_to_pose, quaternion_xyzw
from hexapod_ros.hardware.camera import BACKENDS, CameraError, open_camera
from hexapod_ros.io.camera_files import default_rig_geometry, load_camera_file, load_handeye_file
from hexapod_ros.io.config import ConfigError
from hexapod_ros.io.setup import load_setup
from hexapod_ros.nodes.common import (Diagnostics, ParameterError, SampleBlockError, declare_parameters,
                                      make_sample_block, parse_sample_block, qos, run_node, stamp_at, stream_qos)

__all__ = ["CameraTrackerNode", "main"]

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


def _answer(call, request, response):
    """A Trigger service's answer: ``call()`` gives (success, message)."""
    response.success, response.message = call()
    return response


def _handeye(path):
    try:
        return load_handeye_file(path) if path else default_rig_geometry()
    except ConfigError as exc:
        raise ParameterError(f"parameter 'handeye_file' {exc}") from None


class CameraTrackerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("camera_tracker", **kwargs)
        p = self.p = declare_parameters(self, PARAMETERS)
        try:
            spec = BoardSpec(p["squares_x"], p["squares_y"], p["square_m"], p["marker_m"], p["dictionary"])
        except ValueError as exc:
            raise ParameterError(f"board parameters: {exc}") from None
        if p["rate_hz"] <= 0 or not math.isfinite(p["rate_hz"]):
            raise ParameterError(f"parameter 'rate_hz': expected > 0, got {p['rate_hz']}")
        try:
            camera = load_camera_file(p["camera_file"]) if p["camera_file"] else None
        except ConfigError as exc:
            raise ParameterError(f"parameter 'camera_file' {exc}") from None
        setup = None
        if p["setup_file"]:
            try:
                setup = load_setup(p["setup_file"])
            except (OSError, ValueError) as exc:
                raise ParameterError(f"parameter 'setup_file': {exc}") from None
        handeye = _handeye(p["handeye_file"]) if p["handeye_file"] and Path(p["handeye_file"]).exists() else None
        if p["backend"] not in BACKENDS:
            raise ParameterError(f"parameter 'backend': expected opencv, folder, pylon or synthetic, got "
                                 f"{p['backend']!r}")
        if camera is None and p["backend"] != "synthetic":
            raise ParameterError("parameter 'camera_file': the camera's intrinsics are needed (hexapod-track "
                                 "calibrate-camera writes them)")
        if p["backend"] == "synthetic":
            if setup is None:
                raise ParameterError("parameter 'setup_file': the synthetic camera follows the commanded pose")
            camera = camera or Camera.basler_5mp_6mm((-0.12, 0.05, 0.0005, -0.0003, 0.0))
        self.session = CameraSession(spec, camera, handeye=handeye, setup=setup, min_corners=p["min_corners"],
                                     max_reprojection_px=p["max_reprojection_px"])
        self._stats = self.session.stats
        truth = _handeye(p["synthetic_handeye_file"]) if p["backend"] == "synthetic" else None
        try:
            self.backend = open_camera(p["backend"], p["source"], spec=spec, camera=camera,
                                       T_cam_in_base=truth and truth.T_cam_in_base,
                                       T_board_in_platform=truth and truth.T_board_in_platform,
                                       pose_source=self._synthetic_pose, noise=p["synthetic_noise"],
                                       rate_hz=p["rate_hz"])
        except CameraError as exc:
            raise ParameterError(f"parameter 'backend' {p['backend']}: {exc}") from None
        self._pose_pub = self.create_publisher(PoseStamped, "~/pose", 10)
        self._pp_pub = self.create_publisher(SampleBlock, "~/platform_pose", stream_qos(100))
        self._err_pub = self.create_publisher(SampleBlock, "~/pose_error", stream_qos(100))
        self._board_pub = self.create_publisher(SampleBlock, "~/board_pose", stream_qos(100))
        self._diagnostics = Diagnostics(self, "camera_tracker", p["backend"])
        self.create_subscription(SampleBlock, relative(SETPOINT_TOPIC), self._on_setpoint, qos(SETPOINT_TOPIC))
        other = MutuallyExclusiveCallbackGroup()
        self.create_timer(p["diagnostics_period_s"], self._publish_diagnostics, callback_group=other)
        for name, call in (("~/take_sample", self.session.take_sample), ("~/compute", self.session.compute),
                           ("~/save", lambda: self.session.save(self.p["handeye_file"]))):
            self.create_service(Trigger, name, partial(_answer, call), callback_group=other)
        # frames on a thread of their own, paced at rate_hz: a frame takes tens of milliseconds (more for the
        # synthetic camera's rendering), which would hold an executor thread and its timers
        self._stopping = threading.Event()
        self._capture = threading.Thread(target=self._capture_loop, daemon=True, name="camera-capture")
        self._capture.start()
        self.get_logger().info(f"ready: {p['backend']} camera {camera.size[0]} x {camera.size[1]}, board "
                               f"{spec.squares_x} x {spec.squares_y} {spec.dictionary}, hand-eye "
                               f"{'loaded' if handeye else 'none (calibration mode)'}")

    def _on_setpoint(self, msg: SampleBlock):
        try:
            x = parse_sample_block(msg, SETPOINT_CHANNELS, SETPOINT_UNITS)
        except SampleBlockError as exc:
            self.get_logger().warn(f"setpoint block ignored: {exc}")
            return
        self.session.commanded.add(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                                   msg.sample_rate, x)

    def _synthetic_pose(self, t_ns: int):
        """The platform the synthetic camera sees at its exposure ``t_ns``: the command of ``synthetic_delay_s``
        before, once the setpoint block holding it has arrived (it is published when due; DDS takes its time)."""
        t_cmd = t_ns - int(self.p["synthetic_delay_s"] * 1e9)
        self.session.commanded.wait_for(t_cmd, timeout_s=1.0)
        return self.session.commanded_platform(t_cmd)

    def _capture_loop(self):
        period = 1.0 / self.p["rate_hz"]
        nxt = time.monotonic()
        while not self._stopping.is_set() and self.context.ok():
            try:
                self._frame()
            except Exception as exc:  # noqa: BLE001 - reported; the loop goes on (a shutdown ends it)
                if self._stopping.is_set() or not self.context.ok():
                    return
                self.session.reject(f"frame failed: {type(exc).__name__}: {exc}")
            if not getattr(self.backend, "paced", False):  # a camera that does not keep its frame rate itself
                nxt = max(nxt + period, time.monotonic())
                self._stopping.wait(max(0.0, nxt - time.monotonic()))

    def _frame(self):
        try:
            stamp_ns, img = self.backend.grab()
        except Exception as exc:  # noqa: BLE001 - a camera fault is reported, not raised into the executor
            self.session.reject(f"camera: {exc}")
            return
        # the backend's stamp: when the frame was exposed (the synthetic camera: by its frame clock), on the system
        # clock that the node's clock also reads
        f = self.session.process(stamp_ns, img)
        if f is None:
            return
        stamp, rate = stamp_at(stamp_ns), self.p["rate_hz"]
        self._board_pub.publish(make_sample_block(stamp, "camera", rate, SETPOINT_CHANNELS, SETPOINT_UNITS,
                                                  f.board_index, matrix_to_pose(f.T_board)[None]))
        if f.T_platform is None:
            return
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, SETPOINT_FRAME
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in f.T_platform[:3, 3])
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = quaternion_xyzw(f.T_platform[:3, :3])
        self._pose_pub.publish(msg)
        self._pp_pub.publish(make_sample_block(stamp, SETPOINT_FRAME, rate, SETPOINT_CHANNELS, SETPOINT_UNITS,
                                               f.platform_index, matrix_to_pose(f.T_platform)[None]))
        if f.error is not None:
            self._err_pub.publish(make_sample_block(stamp, SETPOINT_FRAME, rate, ERROR_CHANNELS, SETPOINT_UNITS,
                                                    f.error_index, f.error[None]))

    def _publish_diagnostics(self):
        level, message, values = self.session.diagnostics()
        self._diagnostics.publish(level, message, dict(values, frames_skipped=getattr(self.backend, "skipped", 0)))

    def destroy_node(self):
        if hasattr(self, "_stopping"):
            self._stopping.set()
            self._capture.join(timeout=5.0)
        if hasattr(self, "backend"):
            self.backend.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(CameraTrackerNode, args, threads=2)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
