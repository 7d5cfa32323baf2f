"""Benchmark of the camera tracking (Part F): ChArUco detection plus pose at the paper's 5 MP (2592 x 2048).

Frames of the paper's board (9 x 7 squares of 30 mm) are rendered by the synthetic camera (Basler 5 MP behind a 6 mm
lens, distortion, noise 3 grey levels) at random platform poses within +-30 mm and +-4.6 deg, 0.6 m from the camera,
before timing; then ``detect_board`` (markers on the half-size image, corners refined on the full image, solvePnP)
runs on each frame in turn, single-threaded as the tracker node does. Prints the median per-frame time, the frame
rate and the pose errors against the renderer's truth, and the median time of a render.

Last line: ``fps_5mp=<frames per second, from the median time>``.
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from hexapod_ros.core.tracking import BoardSpec, Camera, detect_board, invert, pose_to_matrix, rotation_angle_deg
from hexapod_ros.hardware.camera import render_board, undistorted_rays


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="distinct rendered frames")
    ap.add_argument("--passes", type=int, default=5, help="times each frame is processed")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (1: as the tracker node)")
    a = ap.parse_args(argv)
    cv2.setNumThreads(a.threads)
    spec = BoardSpec()
    cam = Camera.basler_5mp_6mm((-0.12, 0.05, 0.0005, -0.0003, 0.0))
    rays = undistorted_rays(cam)
    rng = np.random.default_rng(11)
    from hexapod_ros.io.camera_files import default_rig_geometry
    rig = default_rig_geometry()  # config/handeye_fake.yaml
    T_cam_in_base, T_board_in_platform = rig.T_cam_in_base, rig.T_board_in_platform
    home = pose_to_matrix([0, 0, -1.0092, 0, 0, 0])  # the platform's home in base
    frames, truth, renders = [], [], []
    for _ in range(a.frames):
        T_pb = home @ pose_to_matrix(np.concatenate([rng.uniform(-0.03, 0.03, 3), rng.uniform(-0.08, 0.08, 3)]))
        T = invert(T_cam_in_base) @ T_pb @ T_board_in_platform
        t0 = time.perf_counter()
        frames.append(render_board(spec, cam, T, rays=rays, noise=3.0, rng=rng))
        renders.append(time.perf_counter() - t0)
        truth.append(T)
    detect_board(frames[0], spec, cam)  # warm-up (detector construction)
    times, et, er, ok = [], [], [], 0
    for _ in range(a.passes):
        for img, T in zip(frames, truth):
            t0 = time.perf_counter()
            bp = detect_board(img, spec, cam)
            times.append(time.perf_counter() - t0)
            if bp.ok:
                ok += 1
                et.append(np.linalg.norm(bp.T[:3, 3] - T[:3, 3]) * 1e3)
                er.append(rotation_angle_deg(T[:3, :3].T @ bp.T[:3, :3]))
    med = float(np.median(times))
    print(f"{len(times)} detections of {a.frames} frames 2592 x 2048, {a.threads} OpenCV thread(s): median "
          f"{med * 1e3:.1f} ms, p90 {np.percentile(times, 90) * 1e3:.1f} ms; {ok} poses")
    print(f"pose error against the renderer: translation median {np.median(et):.3f} mm, max {np.max(et):.3f} mm; "
          f"rotation median {np.median(er):.4f} deg, max {np.max(er):.4f} deg")
    print(f"the synthetic camera's render (the fake's cost, not the tracker's): median "
          f"{np.median(renders) * 1e3:.1f} ms a 5 MP frame")
    print(f"fps_5mp={1.0 / med:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
