"""Camera-based tracking of the platform (paper, "Camera-based tracking", eq. 9). ROS-free: numpy and OpenCV.

- **Board**: the paper's ChArUco board, 9 x 7 squares of 30 mm with 22 mm ArUco markers (a 270 x 210 mm pattern
  on its 381 x 254 mm sheet), dictionary configurable (:class:`BoardSpec`). Board frame as OpenCV's: origin at the
  pattern's outer corner, x along the 9 columns, y along the 7 rows, z out of the printed face into the board.
- **Detection and pose** (:func:`detect_board`): OpenCV's ChArUco detector, the matched corners, ``solvePnP``
  (IPPE for a plane, then Levenberg-Marquardt). A frame gives no pose, and says why, when it is blurred
  (:func:`image_quality`), saturated (in the whole frame or where the board is), shows fewer than ``min_corners``
  corners or only collinear ones, or reprojects worse than ``max_reprojection_px``. A partly hidden board still gives a pose from what is seen.
- **Camera calibration** (:func:`calibrate_camera`): intrinsics and distortion from board views, with the RMS
  reprojection error.
- **Eye-to-hand calibration** (:func:`eye_to_hand`): the camera is fixed to the base and the board to the platform.
  From samples of (commanded platform pose in base ``T_P/B``, board pose in camera ``T_Ch/Cam``), AX = XB is solved
  with Daniilidis' dual quaternions (OpenCV) for the camera in base ``T_Cam/B``; the board in platform ``T_P/Ch``
  then follows per sample and is averaged. Sample sets whose relative rotations do not span three axes are refused.
- **Eq. 9** (:func:`platform_pose`): ``T_P/B(t) = T_Cam/B T_Ch/Cam(t) T_P/Ch``.

Transforms are 4 x 4 homogeneous matrices; ``T_A/B`` maps coordinates in frame A to frame B (the pose of A in B).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

# the paper's pose <-> 4 x 4 transform (eq. 5), as the kinematics has them
from hexapod_ros.core.kinematics import matrix_to_pose
from hexapod_ros.core.kinematics import pose_matrix as pose_to_matrix

__all__ = ["BoardSpec", "Camera", "BoardPose", "TrackingError", "detect_board", "image_quality",
           "calibrate_camera", "eye_to_hand", "platform_pose", "pose_to_matrix", "matrix_to_pose", "invert",
           "rotation_angle_deg", "HandEye", "commanded_platform_pose", "pose_errors", "quaternion_xyzw"]


class TrackingError(ValueError):
    """A calibration that cannot be made from the data given; the message says why."""


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 9  # [paper] columns
    squares_y: int = 7  # [paper] rows
    square_m: float = 0.030  # [paper]
    marker_m: float = 0.022  # [paper]
    dictionary: str = "DICT_5X5_100"  # [chosen] the paper does not name it; 31 markers need fewer than 50

    def __post_init__(self):
        if self.squares_x < 2 or self.squares_y < 2:
            raise ValueError(f"board: at least 2 x 2 squares, got {self.squares_x} x {self.squares_y}")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"board: the marker ({self.marker_m} m) must be smaller than the square "
                             f"({self.square_m} m)")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"board: unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")

    def board(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple:
        return self.squares_x * self.square_m, self.squares_y * self.square_m


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics ``K`` (3 x 3), OpenCV distortion ``dist`` (k1 k2 p1 p2 k3) and image size (w, h)."""

    K: np.ndarray
    dist: np.ndarray
    size: tuple

    def __post_init__(self):
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=float).ravel())
        object.__setattr__(self, "size", (int(self.size[0]), int(self.size[1])))

    @classmethod
    def basler_5mp_6mm(cls, dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> "Camera":
        """The paper's camera: a 2592 x 2048 sensor of 3.45 um pixels behind a 6 mm lens (f = 1739 px)."""
        f = 6e-3 / 3.45e-6
        return cls(np.array([[f, 0, 1295.5], [0, f, 1023.5], [0, 0, 1]]), np.asarray(dist, dtype=float),
                   (2592, 2048))

    def to_dict(self) -> dict:
        return {"K": self.K.tolist(), "dist": self.dist.tolist(), "size": list(self.size)}


@dataclass
class BoardPose:
    """The outcome of one frame: ``ok`` and the board's pose in the camera ``T`` (4 x 4), or ``reason``."""

    ok: bool
    reason: str
    T: np.ndarray | None = None
    n_corners: int = 0
    reprojection_px: float = float("nan")
    sharpness: float = float("nan")
    saturated: float = float("nan")
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


def image_quality(gray: np.ndarray) -> tuple[float, float]:
    """(sharpness, saturated) of a grey image: the variance of its Laplacian over its own variance (independent of
    the contrast and of how much of the frame the board fills: about 2 for a sharp board at half size, 0.2 for one
    blurred by 4 px), and the fraction of its pixels at 0 or 255."""
    g = gray.astype(np.float32)
    lap = cv2.Laplacian(g, cv2.CV_32F, ksize=3)
    var = float(g.var())
    sharp = float(lap.var()) / var if var > 0 else 0.0
    sat = float(np.count_nonzero(gray >= 255) + np.count_nonzero(gray <= 0)) / gray.size
    return sharp, sat


def _detector(spec: BoardSpec):
    det = cv2.aruco.CharucoDetector(spec.board())
    return det


_DETECTORS: dict = {}


def detect_board(image: np.ndarray, spec: BoardSpec, camera: Camera, *, min_corners: int = 8,
                 max_reprojection_px: float = 0.5, min_sharpness: float = 0.25,
                 max_saturated: float = 0.05, detect_scale: float = 0.5) -> BoardPose:
    """Detect the board in one frame and estimate its pose in the camera (module docstring).

    The markers are found on the image scaled by ``detect_scale`` (half size by default: a quarter of the
    pixels), and the ChArUco corners then refined to sub-pixel on the full image (``cornerSubPix``); the quality
    figures are taken on the scaled image too. ``detect_scale=1`` detects at full size."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        raise ValueError(f"image: expected 8-bit pixels, got {gray.dtype}")
    if not 0 < detect_scale <= 1:
        raise ValueError(f"detect_scale: expected 0 < scale <= 1, got {detect_scale}")
    small = gray if detect_scale == 1 else cv2.resize(gray, None, fx=detect_scale, fy=detect_scale,
                                                      interpolation=cv2.INTER_AREA)
    sharp, sat = image_quality(small)
    if sat > max_saturated:
        return BoardPose(False, f"saturated: {100 * sat:.1f} % of the pixels are at 0 or 255 (limit "
                                f"{100 * max_saturated:g} %)", sharpness=sharp, saturated=sat)
    if sharp < min_sharpness:
        return BoardPose(False, f"blurred: sharpness {sharp:.3f} (Laplacian over image variance) below "
                                f"{min_sharpness:g}",
                         sharpness=sharp, saturated=sat)
    det = _DETECTORS.get(spec)
    if det is None:
        det = _DETECTORS[spec] = _detector(spec)
    ch_corners, ch_ids, _, marker_ids = det.detectBoard(small)
    n = 0 if ch_ids is None else len(ch_ids)
    if n and detect_scale != 1:
        win = max(3, int(round(2.5 / detect_scale)))
        ch_corners = cv2.cornerSubPix(gray, ((ch_corners + 0.5) / detect_scale - 0.5).astype(np.float32),
                                      (win, win), (-1, -1),
                                      (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    if n < min_corners:
        seen = 0 if marker_ids is None else len(marker_ids)
        return BoardPose(False, ("no board in view" if seen == 0 and n == 0 else
                                 f"too few corners: {n} ChArUco corners ({seen} markers), at least {min_corners} "
                                 "needed"), n_corners=n, sharpness=sharp, saturated=sat)
    # saturation where the board is: the clipped squares move the corners (the whole frame may be mostly dark)
    x0, y0 = np.floor(ch_corners.reshape(-1, 2).min(axis=0)).astype(int)
    x1, y1 = np.ceil(ch_corners.reshape(-1, 2).max(axis=0)).astype(int) + 1
    roi = gray[max(0, y0):y1, max(0, x0):x1]
    sat_board = float(np.count_nonzero(roi >= 255) + np.count_nonzero(roi <= 0)) / max(1, roi.size)
    if sat_board > max_saturated:
        return BoardPose(False, f"saturated: {100 * sat_board:.1f} % of the board's pixels are at 0 or 255 (limit "
                                f"{100 * max_saturated:g} %)", n_corners=n, sharpness=sharp, saturated=sat_board)
    board = det.getBoard()
    if board.checkCharucoCornersCollinear(ch_ids):
        return BoardPose(False, f"the {n} corners seen are collinear: no pose from one line", n_corners=n,
                         sharpness=sharp, saturated=sat)
    obj, img = board.matchImagePoints(ch_corners, ch_ids)
    obj = obj.reshape(-1, 3).astype(np.float64)
    img = img.reshape(-1, 2).astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return BoardPose(False, "solvePnP found no pose", n_corners=n, sharpness=sharp, saturated=sat)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    if err > max_reprojection_px:
        return BoardPose(False, f"reprojection error {err:.2f} px above {max_reprojection_px:g} px", n_corners=n,
                         reprojection_px=err, sharpness=sharp, saturated=sat)
    return BoardPose(True, "ok", T, n, err, sharp, sat, ch_ids.ravel().astype(int), img)


# --------------------------------------------------------------------------------------------- calibration
def calibrate_camera(images, spec: BoardSpec, image_size=None, *, min_views: int = 6, min_corners: int = 8):
    """Intrinsics and distortion from board views: returns ``(Camera, rms_px, views_used)``; raises
    :class:`TrackingError` with fewer than ``min_views`` usable views."""
    det = _DETECTORS.get(spec) or _DETECTORS.setdefault(spec, _detector(spec))
    board = det.getBoard()
    objs, imgs, size = [], [], image_size
    for im in images:
        gray = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
        size = size or (gray.shape[1], gray.shape[0])
        corners, ids, _, _ = det.detectBoard(gray)
        if ids is None or len(ids) < min_corners or board.checkCharucoCornersCollinear(ids):
            continue
        o, i = board.matchImagePoints(corners, ids)
        objs.append(o.reshape(-1, 3).astype(np.float32))
        imgs.append(i.reshape(-1, 2).astype(np.float32))
    if len(objs) < min_views:
        raise TrackingError(f"camera calibration: {len(objs)} usable view(s) of the board, at least {min_views} "
                            "needed (views from several angles and distances)")
    rms, K, dist, _, _ = cv2.calibrateCamera(objs, imgs, size, None, None)
    return Camera(K, dist.ravel()[:5], size), float(rms), len(objs)


def invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rotation_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R[:3, :3]) - 1) / 2, -1.0, 1.0))))


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (as geometry_msgs/Quaternion orders them)."""
    return tuple(float(v) for v in Rotation.from_matrix(R).as_quat())


@dataclass
class HandEye:
    """The eye-to-hand result: camera in base ``T_cam_in_base`` (T_Cam/B) and board in platform
    ``T_board_in_platform`` (T_Ch/P); residuals of eq. 9 over the samples (mm, deg)."""

    T_cam_in_base: np.ndarray
    T_board_in_platform: np.ndarray
    rms_translation_mm: float
    rms_rotation_deg: float
    samples: int
    method: str = "daniilidis"

    @property
    def T_base_in_cam(self) -> np.ndarray:
        """T_B/Cam, the base in the camera frame (the paper's name for the fixed camera-base transform)."""
        return invert(self.T_cam_in_base)

    def to_dict(self) -> dict:
        return {"T_cam_in_base": self.T_cam_in_base.tolist(), "T_board_in_platform": self.T_board_in_platform.tolist(),
                "rms_translation_mm": self.rms_translation_mm, "rms_rotation_deg": self.rms_rotation_deg,
                "samples": self.samples, "method": self.method}

    @classmethod
    def from_dict(cls, d: dict) -> "HandEye":
        try:
            a, b = np.asarray(d["T_cam_in_base"], dtype=float), np.asarray(d["T_board_in_platform"], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"hand-eye calibration: {exc}") from None
        for name, T in (("T_cam_in_base", a), ("T_board_in_platform", b)):
            if T.shape != (4, 4) or not np.isfinite(T).all() or abs(np.linalg.det(T[:3, :3]) - 1) > 1e-6:
                raise ValueError(f"hand-eye calibration: {name} is not a 4 x 4 rigid transform")
        return cls(a, b, float(d.get("rms_translation_mm", float("nan"))), float(d.get("rms_rotation_deg", float("nan"))),
                   int(d.get("samples", 0)), str(d.get("method", "daniilidis")))


def _rotation_spread(T_list) -> np.ndarray:
    """Singular values (descending) of the angle-weighted axes of the relative rotations between samples."""
    axes = []
    for i in range(len(T_list)):
        for j in range(i + 1, len(T_list)):
            R = T_list[i][:3, :3].T @ T_list[j][:3, :3]
            rv = cv2.Rodrigues(R)[0].ravel()
            axes.append(rv)
    if not axes:
        return np.zeros(3)
    return np.linalg.svd(np.array(axes), compute_uv=False)


def eye_to_hand(T_platform_in_base, T_board_in_cam, *, min_samples: int = 6,
                min_spread_deg: float = 2.0) -> HandEye:
    """Solve AX = XB for a camera fixed to the base and a board fixed to the platform (Daniilidis' dual
    quaternions); raises :class:`TrackingError` for too few samples or motions that do not turn about three
    independent axes (the rotation part is then undetermined)."""
    A = [np.asarray(T, dtype=float) for T in T_platform_in_base]
    B = [np.asarray(T, dtype=float) for T in T_board_in_cam]
    if len(A) != len(B):
        raise TrackingError(f"hand-eye: {len(A)} platform poses but {len(B)} board poses")
    if len(A) < min_samples:
        raise TrackingError(f"hand-eye: {len(A)} sample(s), at least {min_samples} needed (motions in all six DOFs)")
    for name, Ts in (("platform pose", A), ("board pose", B)):
        for k, T in enumerate(Ts):
            if T.shape != (4, 4) or abs(np.linalg.det(T[:3, :3]) - 1.0) > 1e-6:
                raise TrackingError(f"hand-eye: {name} {k} is not a rigid transform (4 x 4 with a rotation of "
                                    "determinant +1)")
    sv = np.degrees(_rotation_spread(A))
    if sv.size < 3 or sv[2] < min_spread_deg * np.sqrt(len(A)):
        which = "about one axis" if sv[1] < min_spread_deg * np.sqrt(len(A)) else "about two axes only"
        raise TrackingError(f"hand-eye: degenerate samples: the platform's rotations between samples turn {which} "
                            f"(spread of the rotation axes {np.round(sv, 2).tolist()} deg); add rotations in roll, "
                            "pitch and yaw")
    # eye-to-hand: OpenCV's hand-eye with base->gripper in place of gripper->base gives camera->base
    Rb = [invert(T)[:3, :3] for T in A]
    tb = [invert(T)[:3, 3] for T in A]
    Rt = [T[:3, :3] for T in B]
    tt = [T[:3, 3] for T in B]
    R, t = cv2.calibrateHandEye(Rb, tb, Rt, tt, method=cv2.CALIB_HAND_EYE_DANIILIDIS)
    T_cam_in_base = np.eye(4)
    T_cam_in_base[:3, :3] = R
    T_cam_in_base[:3, 3] = t.ravel()
    # the board in the platform, per sample, averaged (rotation by the SVD of the summed matrices)
    X = [invert(Ai) @ T_cam_in_base @ Bi for Ai, Bi in zip(A, B)]
    U, _, Vt = np.linalg.svd(sum(x[:3, :3] for x in X))
    Rm = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    T_board_in_platform = np.eye(4)
    T_board_in_platform[:3, :3] = Rm
    T_board_in_platform[:3, 3] = np.mean([x[:3, 3] for x in X], axis=0)
    # residuals of eq. 9 over the samples
    et, er = [], []
    for Ai, Bi in zip(A, B):
        P = platform_pose(T_cam_in_base, Bi, T_board_in_platform)
        et.append(np.linalg.norm(P[:3, 3] - Ai[:3, 3]) * 1e3)
        er.append(rotation_angle_deg(Ai[:3, :3].T @ P[:3, :3]))
    return HandEye(T_cam_in_base, T_board_in_platform, float(np.sqrt(np.mean(np.square(et)))),
                   float(np.sqrt(np.mean(np.square(er)))), len(A))


def commanded_platform_pose(platform_home_in_base, datum_in_platform, datum_pose) -> np.ndarray:
    """The platform in base (4 x 4) for a commanded datum pose relative to its home (the setpoint stream):
    T_P/B = T_P0/B T_D/P X T_D/P^-1, with the platform's home T_P0/B and the datum in the platform T_D/P."""
    T_dp = pose_to_matrix(datum_in_platform)
    return pose_to_matrix(platform_home_in_base) @ T_dp @ pose_to_matrix(datum_pose) @ invert(T_dp)


def platform_pose(T_cam_in_base: np.ndarray, T_board_in_cam: np.ndarray, T_board_in_platform: np.ndarray):
    """Eq. 9: the platform in the base, T_P/B = T_Cam/B T_Ch/Cam T_P/Ch (T_P/Ch = inverse of the board in the
    platform)."""
    return T_cam_in_base @ T_board_in_cam @ invert(T_board_in_platform)


def pose_errors(T_tracked: np.ndarray, T_commanded: np.ndarray) -> tuple[np.ndarray, float]:
    """(translation error (3,) m in base, rotation error in degrees) of a tracked against a commanded pose."""
    return T_tracked[:3, 3] - T_commanded[:3, 3], rotation_angle_deg(T_commanded[:3, :3].T @ T_tracked[:3, :3])
