"""Part F: ChArUco tracking and eye-to-hand calibration on synthetic images (real OpenCV on rendered frames).

The renderer (the fake camera) knows the true poses; the code under test gets only the images and, for the
eye-to-hand calibration, the commanded platform poses, as on the rig."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from hexapod_ros import contract as C
from hexapod_ros.core.tracking import (BoardSpec, Camera, TrackingError, calibrate_camera, detect_board, eye_to_hand,
                                       invert, platform_pose, pose_to_matrix, rotation_angle_deg)
from hexapod_ros.hardware.camera import SyntheticCamera, render_board, undistorted_rays

SPEC = BoardSpec()
DIST = (-0.12, 0.05, 0.0005, -0.0003, 0.0)  # a wide-angle lens [chosen]
CAM = Camera.basler_5mp_6mm(DIST)
# the camera 0.6 m in front of the platform's side (at 0.9 m, 0.04 px of corner noise already tilts the pose by
# about 0.05 deg: the board must fill enough of the 5 MP image) (+x of the base), looking back along -x; the board on that side
# of the platform with the same axes (x along +y of the base, y down, z into the platform) [chosen geometry]
FACING = np.eye(4)
FACING[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
T_CAM_IN_BASE = pose_to_matrix([0.65, 0.01, 0.02, 0, 0, 0]) @ FACING @ pose_to_matrix([0, 0, 0, 0.02, -0.03, 0.01])
T_BOARD_IN_PLATFORM = pose_to_matrix([0.05, -0.135, 0.105, 0, 0, 0]) @ FACING @ pose_to_matrix(
    [0, 0, 0, 0.01, 0.015, -0.02])


@pytest.fixture(scope="module")
def rays():
    return undistorted_rays(CAM)


def board_in_cam(T_platform_in_base):
    return invert(T_CAM_IN_BASE) @ T_platform_in_base @ T_BOARD_IN_PLATFORM


def errors(T_est, T_true):
    return (np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]) * 1e3,
            rotation_angle_deg(T_true[:3, :3].T @ T_est[:3, :3]))


def random_platform_poses(rng, n, trans=0.03, rot=0.08):
    return [pose_to_matrix(np.concatenate([rng.uniform(-trans, trans, 3), rng.uniform(-rot, rot, 3)]))
            for _ in range(n)]


def test_the_board_is_in_view_of_the_camera(rays):
    T = board_in_cam(np.eye(4))
    assert 0.5 < T[2, 3] < 0.8 and rotation_angle_deg(T[:3, :3]) < 10  # facing the camera, under a metre away
    img = render_board(SPEC, CAM, T, rays=rays, rng=np.random.default_rng(0))
    assert detect_board(img, SPEC, CAM).n_corners == SPEC.n_corners


@pytest.mark.parametrize("seed", range(4))
def test_pose_is_recovered_within_half_a_millimetre_and_005_degree(rays, seed):
    rng = np.random.default_rng(seed)
    T_pb = random_platform_poses(rng, 1)[0]
    T = board_in_cam(T_pb)
    img = render_board(SPEC, CAM, T, rays=rays, noise=3.0, rng=rng)
    bp = detect_board(img, SPEC, CAM)
    assert bp.ok, bp.reason
    assert bp.n_corners == SPEC.n_corners and bp.reprojection_px < 0.3
    dt, dr = errors(bp.T, T)
    assert dt < 0.5 and dr < 0.05, (dt, dr)


def occlude(img, T, frac_x=0.5):
    """Paint over the board's columns x < frac_x of its width (a hand, the edge of the view)."""
    w, h = SPEC.size_m
    pts = np.array([[0, 0, 0], [frac_x * w, 0, 0], [frac_x * w, h, 0], [0, h, 0]], dtype=float)
    uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], CAM.K, CAM.dist)
    out = img.copy()
    cv2.fillConvexPoly(out, uv.reshape(-1, 2).astype(np.int32), 90)
    return out


def test_half_the_board_hidden_still_tracks(rays):
    T = board_in_cam(np.eye(4))
    img = occlude(render_board(SPEC, CAM, T, rays=rays, rng=np.random.default_rng(1)), T, 0.5)
    bp = detect_board(img, SPEC, CAM)
    assert bp.ok, bp.reason
    assert bp.n_corners < SPEC.n_corners * 0.7
    dt, dr = errors(bp.T, T)
    assert dt < 0.5 and dr < 0.05, (dt, dr)


def test_bad_frames_give_no_pose_and_say_why(rays):
    rng = np.random.default_rng(2)
    T = board_in_cam(np.eye(4))
    empty = np.clip(rng.normal(60, 3, (CAM.size[1], CAM.size[0])), 0, 255).astype(np.uint8)
    cases = {
        "no board in view": empty,
        "too few corners": occlude(render_board(SPEC, CAM, T, rays=rays, rng=rng), T, 0.85),
        "blurred": render_board(SPEC, CAM, T, rays=rays, rng=rng, blur_px=6.0, noise=0.5),
        "saturated": np.clip(render_board(SPEC, CAM, T, rays=rays, rng=rng).astype(float) * 3.0, 0, 255).astype(
            np.uint8),
    }
    for why, img in cases.items():
        bp = detect_board(img, SPEC, CAM)
        assert not bp.ok and bp.T is None and why in bp.reason, (why, bp.reason)


def test_eye_to_hand_recovers_the_camera_in_the_base(rays):
    rng = np.random.default_rng(3)
    commanded = random_platform_poses(rng, 14)
    seen = []
    for T_pb in commanded:
        bp = detect_board(render_board(SPEC, CAM, board_in_cam(T_pb), rays=rays, noise=3.0, rng=rng), SPEC, CAM)
        assert bp.ok, bp.reason
        seen.append(bp.T)
    he = eye_to_hand(commanded, seen)
    dt, dr = errors(he.T_cam_in_base, T_CAM_IN_BASE)
    assert dt < 1.0 and dr < 0.1, (dt, dr)
    dt, dr = errors(he.T_board_in_platform, T_BOARD_IN_PLATFORM)
    assert dt < 1.0 and dr < 0.1, (dt, dr)
    assert he.rms_translation_mm < 0.5 and he.rms_rotation_deg < 0.05
    # eq. 9 on a new frame: the tracked platform pose in the base
    T_pb = random_platform_poses(rng, 1)[0]
    bp = detect_board(render_board(SPEC, CAM, board_in_cam(T_pb), rays=rays, noise=3.0, rng=rng), SPEC, CAM)
    dt, dr = errors(platform_pose(he.T_cam_in_base, bp.T, he.T_board_in_platform), T_pb)
    assert dt < 1.0 and dr < 0.1, (dt, dr)


def test_degenerate_or_too_few_samples_are_refused():
    rng = np.random.default_rng(4)
    about_z = [pose_to_matrix([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0, 0, 0, a])
               for a in np.linspace(-0.1, 0.1, 10)]
    with pytest.raises(TrackingError, match="about one axis"):
        eye_to_hand(about_z, [board_in_cam(T) for T in about_z])
    two_axes = [pose_to_matrix([0, 0, 0, a, b, 0]) for a, b in rng.uniform(-0.1, 0.1, (10, 2))]
    with pytest.raises(TrackingError, match="two axes"):
        eye_to_hand(two_axes, [board_in_cam(T) for T in two_axes])
    few = random_platform_poses(rng, 3)
    with pytest.raises(TrackingError, match="at least 6"):
        eye_to_hand(few, [board_in_cam(T) for T in few])
    with pytest.raises(TrackingError, match="platform poses but"):
        eye_to_hand(few, few[:2])


def test_camera_calibration_from_board_views():
    cam = Camera(np.array([[900.0, 0, 639.5], [0, 900.0, 511.5], [0, 0, 1]]), np.array(DIST), (1280, 1024))
    rays = undistorted_rays(cam)
    rng = np.random.default_rng(5)
    views = []
    for k in range(12):
        T = pose_to_matrix([-0.135 + rng.uniform(-0.08, 0.08), -0.105 + rng.uniform(-0.06, 0.06),
                            rng.uniform(0.45, 0.7), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
                            rng.uniform(-0.3, 0.3)])
        views.append(render_board(SPEC, cam, T, rays=rays, rng=rng, noise=2.0))
    est, rms, used = calibrate_camera(views, SPEC)
    assert used >= 10 and rms < 0.3
    np.testing.assert_allclose(est.K[[0, 1, 0, 1], [0, 1, 2, 2]], cam.K[[0, 1, 0, 1], [0, 1, 2, 2]], rtol=0.01)
    with pytest.raises(TrackingError, match="usable view"):
        calibrate_camera(views[:3], SPEC)


def test_rendering_only_the_board_window_loses_no_pixel(rays, monkeypatch):
    """The renderer traces rays only where the board can show; the image is the one of tracing every pixel."""
    import hexapod_ros.hardware.camera as camera
    poses = [pose_to_matrix([0.01, -0.02, 0.55, 0.2, -0.3, 0.1]), pose_to_matrix([-0.15, 0.1, 0.4, 0.5, 0.4, 2.0]),
             pose_to_matrix([0.0, 0.0, -0.5, 0, 0, 0]), pose_to_matrix([0.45, 0.0, 0.35, 0, 0.9, 0])]
    windowed = [render_board(SPEC, CAM, T, rays=rays, noise=0.0) for T in poses]
    h, w = rays[0].shape
    monkeypatch.setattr(camera, "_board_window", lambda *a, **k: (slice(0, h), slice(0, w)))
    for T, img in zip(poses, windowed):
        np.testing.assert_array_equal(img, render_board(SPEC, CAM, T, rays=rays, noise=0.0))
    assert windowed[0].std() > 20 and windowed[2].std() == 0  # the board seen; behind the camera, nothing


def test_the_synthetic_camera_follows_the_platform(rays):
    pose = {"T": np.eye(4)}
    cam = SyntheticCamera(SPEC, CAM, T_CAM_IN_BASE, T_BOARD_IN_PLATFORM, lambda t: pose["T"], seed=1,
                          rate_hz=1000.0)
    cam.rays = rays
    _, a = cam.grab()
    pose["T"] = pose_to_matrix([0.02, 0, 0, 0, 0, 0])
    _, b = cam.grab()
    pa, pb = detect_board(a, SPEC, CAM), detect_board(b, SPEC, CAM)
    moved = invert(T_CAM_IN_BASE)[:3, :3] @ np.array([0.02, 0, 0])
    np.testing.assert_allclose(pb.T[:3, 3] - pa.T[:3, 3], moved, atol=5e-4)


def test_board_spec_is_validated():
    with pytest.raises(ValueError, match="smaller than the square"):
        BoardSpec(marker_m=0.03)
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        BoardSpec(dictionary="DICT_9X9_1")


def test_folder_and_video_backends_and_the_calibration_command(tmp_path):
    """Rendered views written as PNG files and as a video: the folder backend, OpenCV's VideoCapture backend and
    hexapod-track calibrate-camera read them as a real camera's would be."""
    import yaml
    from hexapod_ros.cli.track import main as track
    from hexapod_ros.hardware.camera import CameraError, FolderCamera, OpenCVCamera
    cam = Camera(np.array([[900.0, 0, 639.5], [0, 900.0, 511.5], [0, 0, 1]]), np.array(DIST), (1280, 1024))
    rays = undistorted_rays(cam)
    rng = np.random.default_rng(6)
    poses = [pose_to_matrix([-0.135 + rng.uniform(-0.08, 0.08), -0.105 + rng.uniform(-0.06, 0.06),
                             rng.uniform(0.45, 0.7), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
                             rng.uniform(-0.3, 0.3)]) for _ in range(10)]
    views = [render_board(SPEC, cam, T, rays=rays, rng=rng) for T in poses]
    folder = tmp_path / "views"
    folder.mkdir()
    for k, v in enumerate(views):
        cv2.imwrite(str(folder / f"view_{k:02d}.png"), v)
    fc = FolderCamera(folder)
    _, first = fc.grab()
    assert np.array_equal(first, views[0])
    assert track(["calibrate-camera", str(folder), "--out", str(tmp_path / "camera.yaml")]) == 0
    doc = yaml.safe_load((tmp_path / "camera.yaml").read_text())
    assert doc["views"] >= 8 and doc["rms_reprojection_px"] < 0.3
    np.testing.assert_allclose(np.array(doc["K"])[0, 0], 900.0, rtol=0.01)
    video = tmp_path / "views.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, cam.size, isColor=False)
    for v in views[:3]:
        w.write(v)
    w.release()
    oc = OpenCVCamera(str(video))
    _, frame = oc.grab()
    oc.close()
    bp = detect_board(frame, SPEC, cam)
    assert bp.ok, bp.reason  # through a lossy codec, still a pose
    with pytest.raises(CameraError, match="no \\*.png images"):
        FolderCamera(tmp_path / "empty")
    assert track(["calibrate-camera", str(tmp_path / "empty"), "--out", str(tmp_path / "x.yaml")]) == 2


def test_the_tracking_report_compares_tracked_with_commanded(tmp_path, capsys):
    """A bag with a commanded surge and tracked poses 1 mm off in y: the report says 1 mm; no tracked poses: an
    error naming the topic."""
    import json
    from hexapod_ros.cli.track import main as track
    from hexapod_ros.io.config import config_dir
    from hexapod_ros.core.tracking import commanded_platform_pose, matrix_to_pose
    from hexapod_ros.io import bags
    from hexapod_ros.io.setup import load_setup
    setup = load_setup(config_dir() / "setup_dry_cylinder.yaml")
    t = np.arange(2000) / 1000.0
    sp = np.zeros((t.size, 6))
    sp[:, 0] = 0.01 * np.sin(2 * np.pi * t)
    t_cam = np.arange(1, 40) / 20.0  # 20 frames/s, within the command
    cmd = np.stack([np.interp(t_cam, t, sp[:, c]) for c in range(6)], axis=1)
    tracked = np.array([matrix_to_pose(commanded_platform_pose(setup.platform_home_in_base,
                                                               setup.motion_datum_in_platform, x)) for x in cmd])
    tracked[:, 1] += 0.001
    t0 = 1_767_225_600 * 1_000_000_000
    for name, with_track in (("ok", True), ("none", False)):
        with bags.BagWriter(tmp_path / name) as w:
            w.write_setup(setup.text, t0 - 10**9)
            w.write_blocks(C.SETPOINT_TOPIC, t0, 1000.0, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, "base", sp)
            if with_track:
                for k, (tc, x) in enumerate(zip(t_cam, tracked)):
                    w.write_block("/camera_tracker/platform_pose", t0 + int(round(tc * 1e9)), 20.0,
                                  C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, "base", k, x[None])
    assert track(["report", str(tmp_path / "ok"), "--out", str(tmp_path / "rep")]) == 0
    doc = json.loads((tmp_path / "rep" / "tracking.json").read_text())
    assert doc["samples"] == t_cam.size
    assert doc["rmse_translation_mm"] == pytest.approx(1.0, abs=0.01) and doc["rmse_rotation_deg"] < 1e-6
    assert (tmp_path / "rep" / "tracking.png").read_bytes()[:4] == b"\x89PNG"
    assert abs(doc["lag_ms"]) < 1.0 and doc["rmse_translation_after_lag_mm"] == pytest.approx(1.0, abs=0.01)
    # the platform 37 ms behind the command: the raw RMSE is the lag times the speed, the lag is found and, once it
    # is out, the 1 mm offset is what is left
    lagged = np.stack([np.interp(t_cam - 0.037, t, sp[:, c]) for c in range(6)], axis=1)
    late = np.array([matrix_to_pose(commanded_platform_pose(setup.platform_home_in_base,
                                                            setup.motion_datum_in_platform, x)) for x in lagged])
    late[:, 1] += 0.001
    with bags.BagWriter(tmp_path / "late") as w:
        w.write_setup(setup.text, t0 - 10**9)
        w.write_blocks(C.SETPOINT_TOPIC, t0, 1000.0, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, "base", sp)
        for k, (tc, x) in enumerate(zip(t_cam, late)):
            w.write_block("/camera_tracker/platform_pose", t0 + int(round(tc * 1e9)), 20.0,
                          C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, "base", k, x[None])
    assert track(["report", str(tmp_path / "late"), "--out", str(tmp_path / "rep3")]) == 0
    doc = json.loads((tmp_path / "rep3" / "tracking.json").read_text())
    assert doc["rmse_translation_mm"] > 1.5
    assert doc["lag_ms"] == pytest.approx(37.0, abs=0.5)
    assert doc["rmse_translation_after_lag_mm"] == pytest.approx(1.0, abs=0.02)
    assert track(["report", str(tmp_path / "none"), "--out", str(tmp_path / "rep2")]) == 2
    assert "no /camera_tracker/platform_pose in the bag" in capsys.readouterr().err
