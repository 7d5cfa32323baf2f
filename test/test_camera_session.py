"""The camera tracker's session without ROS (app.camera_session), its files (io.camera_files) and the camera factory
(hardware.camera.open_camera): rendered frames of the fake rig through a small camera, a fake clock in ns."""
import threading
import time

import numpy as np
import pytest
import yaml

from hexapod_ros.app.camera_session import CameraSession, CommandedPoses, commanded_platform_in_base
from hexapod_ros.core.tracking import (BoardSpec, Camera, HandEye, invert, matrix_to_pose, pose_to_matrix,
                                       quaternion_xyzw, rotation_angle_deg)
from hexapod_ros.hardware.camera import FolderCamera, SyntheticCamera, open_camera
from hexapod_ros.io.camera_files import default_rig_geometry, load_camera_file, load_handeye_file
from hexapod_ros.io.config import ConfigError, config_dir
from hexapod_ros.io.setup import load_setup

S = 1_000_000_000
SPEC = BoardSpec()
# a smaller sensor than the paper's, for the rendering speed (as test_camera_tracker_node's)
CAM = Camera(np.array([[1300.0, 0, 639.5], [0, 1300.0, 511.5], [0, 0, 1]]), np.array([-0.1, 0.04, 0, 0, 0]),
             (1280, 1024))
TARGET = np.array([0.012, -0.008, 0.005, 0.02, -0.015, 0.03])


@pytest.fixture(scope="module")
def setup():
    return load_setup(config_dir() / "setup_dry_cylinder.yaml")


@pytest.fixture(scope="module")
def truth():
    return default_rig_geometry()


@pytest.fixture(scope="module")
def renderer(truth):
    pose = {"T": np.eye(4)}
    cam = SyntheticCamera(SPEC, CAM, truth.T_cam_in_base, truth.T_board_in_platform, lambda t: pose["T"], noise=2.0,
                          rate_hz=1000.0)

    def render(T_platform_in_base):
        pose["T"] = T_platform_in_base
        return cam.grab()[1]
    return render


# ------------------------------------------------------------------------------------------- commanded poses
def test_the_commanded_pose_is_the_last_sample_due():
    c = CommandedPoses()
    np.testing.assert_array_equal(c.at(10 * S), np.zeros(6))  # home before any command
    block = np.arange(18, dtype=float).reshape(3, 6)
    c.add(10 * S, 1000.0, block)
    np.testing.assert_array_equal(c.at(10 * S - 1), np.zeros(6))
    np.testing.assert_array_equal(c.at(10 * S), block[0])
    np.testing.assert_array_equal(c.at(10 * S + 1_500_000), block[1])
    np.testing.assert_array_equal(c.at(20 * S), block[2])
    block[2] = -1.0  # the history keeps its own copy
    assert c.at(20 * S)[0] == 12.0


def test_a_sample_due_exactly_at_a_time_is_the_one_commanded_then():
    c = CommandedPoses()
    block = np.arange(300 * 6, dtype=float).reshape(300, 6)
    c.add(7, 3.0, block)  # period 333333333.3 ns: sample i due at 7 + round(i * 1e9 / 3)
    for i in (1, 2, 100, 299):
        np.testing.assert_array_equal(c.at(7 + round(i * 1e9 / 3.0)), block[i])
        np.testing.assert_array_equal(c.at(7 + round(i * 1e9 / 3.0) - 1), block[i - 1])


def test_waiting_for_a_command_that_is_due_but_still_on_its_way():
    """The synthetic camera renders the pose commanded at its exposure even when that block arrives late (a starved
    subscription): before, it rendered the last pose received, a stale one."""
    c = CommandedPoses()
    c.add(0, 1000.0, np.zeros((100, 6)))            # samples due up to 99 ms
    late = np.full((100, 6), 0.01)
    threading.Timer(0.2, c.add, (100_000_000, 1000.0, late)).start()
    t = time.monotonic()
    assert c.wait_for(150_000_000, timeout_s=5.0)   # due at 150 ms: in the block on its way
    assert 0.15 < time.monotonic() - t < 2.0
    np.testing.assert_array_equal(c.at(150_000_000), late[50])
    t = time.monotonic()
    assert not c.wait_for(5 * S, timeout_s=5.0)     # the stream ended long before: no wait
    assert time.monotonic() - t < 0.1
    t = time.monotonic()
    assert not c.wait_for(900_000_000, timeout_s=0.2)  # the stream runs but nothing comes: the timeout
    assert 0.15 < time.monotonic() - t < 1.0
    assert not CommandedPoses().wait_for(S, timeout_s=5.0)  # nothing commanded yet: home, no wait


def test_the_synthetic_camera_keeps_its_own_frame_clock(truth):
    """Frame k is exposed at t0 + k / rate whenever the grab runs: the pose is sampled at that time, a late grab
    gets the newest frame and the ones it missed are counted."""
    now = {"t": 1_000_000_000}
    asked = []
    cam = SyntheticCamera(SPEC, CAM, truth.T_cam_in_base, truth.T_board_in_platform,
                          lambda t: asked.append(t) or np.eye(4), rate_hz=10.0, clock=lambda: now["t"])
    stamps = []
    for t in (1_000_000_000, 1_150_000_000, 1_420_000_000, 1_430_000_000):
        now["t"] = t
        if t == 1_430_000_000:  # frame 5 (1.5 s) is still to come: the grab waits 70 ms for it
            w = time.monotonic()
        stamps.append(cam.grab()[0])
    assert 0.05 < time.monotonic() - w < 1.0
    assert stamps == [1_000_000_000, 1_100_000_000, 1_400_000_000, 1_500_000_000]
    assert asked == stamps
    assert cam.skipped == 2  # frames 2 and 3 (1.2 and 1.3 s) were exposed while nobody grabbed


def test_the_commanded_platform_is_the_datum_pose_about_the_home(setup):
    T = commanded_platform_in_base(setup, np.zeros(6))
    np.testing.assert_allclose(T, pose_to_matrix(setup.platform_home_in_base), atol=1e-15)
    moved = commanded_platform_in_base(setup, [0.0, 0.0, 0.01, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(moved[:3, 3] - T[:3, 3], T[:3, :3] @ [0, 0, 0.01], atol=1e-12)


# --------------------------------------------------------------------------------------------------- frames
def test_calibrated_frames_give_the_platform_in_base_and_its_error(setup, truth, renderer):
    s = CameraSession(SPEC, CAM, handeye=truth, setup=setup)
    s.commanded.add(1 * S, 1000.0, TARGET[None])
    want = commanded_platform_in_base(setup, TARGET)
    frames = [s.process(2 * S + k, renderer(want)) for k in range(2)]
    assert all(f is not None for f in frames)
    f = frames[-1]
    assert (f.board_index, f.platform_index, f.error_index) == (1, 1, 1)  # each stream counts its poses
    got = matrix_to_pose(f.T_platform)
    assert np.abs(got[:3] - matrix_to_pose(want)[:3]).max() < 1e-3
    assert np.abs(f.error[:3]).max() < 1e-3 and np.degrees(np.abs(f.error[3:])).max() < 0.25
    np.testing.assert_allclose(f.T_board, invert(truth.T_cam_in_base) @ f.T_platform @ truth.T_board_in_platform,
                               atol=1e-9)
    level, message, values = s.diagnostics()
    assert level == "OK" and message == "tracking"
    assert values["frames"] == values["poses"] == 2 and values["rmse_frames"] == 2
    assert values["rmse_translation_mm"] < 1.0 and values["handeye"] is True


def test_a_frame_without_the_board_is_counted_with_its_reason(truth, setup):
    s = CameraSession(SPEC, CAM, handeye=truth, setup=setup)
    assert s.process(S, np.full((1024, 1280), 128, dtype=np.uint8)) is None
    assert s.stats["frames"] == s.stats["rejected"] == 1 and s.stats["poses"] == 0
    level, message, values = s.diagnostics()
    assert level == "WARN" and message == s.stats["last_reason"] != ""
    s.reject("camera: unplugged")
    assert s.diagnostics()[1] == "camera: unplugged" and s.stats["rejected"] == 2


def test_uncalibrated_frames_give_the_board_only(renderer, setup):
    s = CameraSession(SPEC, CAM, setup=setup)
    f = s.process(S, renderer(commanded_platform_in_base(setup, np.zeros(6))))
    assert f is not None and f.T_platform is None and f.error is None and f.board_index == 0
    assert s.last_board[0] == S and s.stats["poses"] == 0
    assert s.diagnostics()[0] == "OK"  # calibration mode: no pose expected


# ---------------------------------------------------------------------------------------------- calibration
def test_samples_need_a_board_pose_and_the_setup():
    s = CameraSession(SPEC, CAM)
    assert s.take_sample() == (False, "no board pose yet")
    s.last_board = (S, np.eye(4))
    assert s.take_sample() == (False, "no setup_file: the commanded pose is unknown")
    ok, message = s.compute()
    assert not ok and "at least 6" in message
    assert s.save("/tmp/never.yaml") == (False, "nothing computed yet (~/compute)")


def test_eye_to_hand_from_samples_then_saved_and_tracking_in_base(setup, truth, tmp_path):
    s = CameraSession(SPEC, CAM, setup=setup)
    rng = np.random.default_rng(3)
    for k in range(10):
        pose = np.concatenate([rng.uniform(-0.02, 0.02, 3), rng.uniform(-0.1, 0.1, 3)])
        s.commanded.add(k * S, 1000.0, pose[None])
        A = commanded_platform_in_base(setup, pose)
        s.last_board = (k * S + 1, invert(truth.T_cam_in_base) @ A @ truth.T_board_in_platform)
        assert s.take_sample() == (True, f"sample {k + 1} taken")
    ok, message = s.compute()
    assert ok and message.startswith("10 samples: camera in base"), message
    dt = np.linalg.norm(s.result.T_cam_in_base[:3, 3] - truth.T_cam_in_base[:3, 3])
    assert dt < 1e-9 and rotation_angle_deg(truth.T_cam_in_base[:3, :3].T @ s.result.T_cam_in_base[:3, :3]) < 1e-6
    assert s.save("") == (False, "no handeye_file parameter to save to") and s.handeye is None
    path = tmp_path / "handeye.yaml"
    assert s.save(str(path))[0] and s.handeye is s.result
    np.testing.assert_allclose(load_handeye_file(path).T_cam_in_base, s.result.T_cam_in_base, atol=1e-12)


# ---------------------------------------------------------------------------------------- files and cameras
def test_camera_and_handeye_files_round_trip_and_name_the_file(tmp_path, truth):
    path = tmp_path / "camera.yaml"
    path.write_text(yaml.safe_dump(CAM.to_dict()))
    cam = load_camera_file(path)
    np.testing.assert_array_equal(cam.K, CAM.K)
    assert cam.size == CAM.size
    (tmp_path / "bad.yaml").write_text("K: [1, 2]\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_camera_file(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="none.yaml"):
        load_handeye_file(tmp_path / "none.yaml")
    assert isinstance(truth, HandEye)


def test_open_camera_by_name(tmp_path, truth):
    with pytest.raises(ValueError, match="webcam9"):
        open_camera("webcam9")
    (tmp_path / "a.png").write_bytes(b"")
    assert isinstance(open_camera("folder", str(tmp_path)), FolderCamera)
    cam = open_camera("synthetic", spec=SPEC, camera=CAM, T_cam_in_base=truth.T_cam_in_base,
                      T_board_in_platform=truth.T_board_in_platform, pose_source=lambda t: np.eye(4))
    assert isinstance(cam, SyntheticCamera)


def test_quaternion_of_a_rotation():
    assert quaternion_xyzw(np.eye(3)) == (0.0, 0.0, 0.0, 1.0)
    x, y, z, w = quaternion_xyzw(pose_to_matrix([0, 0, 0, 0, 0, np.pi / 2])[:3, :3])
    np.testing.assert_allclose([x, y, z, w], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
