"""``hexapod-track``: camera tracking tools (Part F).

    hexapod-track report BAG --out DIR [--setup SETUP.yaml] [--topic /camera_tracker/platform_pose]
    hexapod-track calibrate-camera FOLDER --out CAMERA.yaml [--pattern '*.png'] [board options]

``report`` compares the tracked platform poses recorded in a bag (the camera tracker's ``~/platform_pose``, recorded
by the recorder's ``topics`` parameter or ``hexapod-run --track``) with the commanded motion (the contract's
``/hexapod/setpoint`` through the set-up: eq. 9's left-hand side against the command), and writes ``DIR/tracking.json``
(RMSE in translation, mm, and rotation, deg, overall and per axis; the paper reports < 1 mm and < 1 deg; the lag
behind the command, :func:`hexapod_ros.core.pose_lag.pose_lag`, and the RMSE once it is taken out) and
``DIR/tracking.png`` (tracked against commanded, and the errors, over time). ``calibrate-camera`` runs OpenCV's
calibration on the board views of a folder and writes the intrinsics, distortion and RMS reprojection error as
YAML for the tracker's ``camera_file``.

Exit status: 0 done, 2 bad input (one line naming the file, topic, option or reason; see
:mod:`hexapod_ros.cli.errors`).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hexapod_ros.cli.errors import Parser, check_in_path, check_out_dir, check_out_file, number, run, whole
from hexapod_ros.contract import SETPOINT_TOPIC, SETUP_TOPIC, TRACKED_POSE_TOPIC
from hexapod_ros.core.pose_lag import pose_lag
from hexapod_ros.core.tracking import (BoardSpec, calibrate_camera, commanded_platform_pose, invert, matrix_to_pose,
                                       pose_errors, pose_to_matrix)
from hexapod_ros.io.bags import read_bag
from hexapod_ros.io.setup import load_setup, parse_setup

__all__ = ["main", "compare_tracking"]


def _err(msg: str) -> int:
    print(f"hexapod-track: error: {msg}", file=sys.stderr)
    return 2


def _sample_times_ns(stream) -> np.ndarray:
    """Per-sample times of a Stream from each block's own stamp (ns)."""
    out = []
    for stamp, n in zip(stream.block_stamps_ns, stream.block_lengths):
        out.append(stamp + np.round(np.arange(n) * 1e9 / stream.sample_rate).astype(np.int64))
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def compare_tracking(rec, setup, topic: str) -> dict:
    """Tracked against commanded platform poses of a :class:`hexapod_ros.io.bags.Recording` (see the module
    docstring); only the tracked samples within the setpoint stream's span are compared."""
    if topic not in rec.streams:
        raise ValueError(f"no {topic} in the bag (recorded topics: {sorted(rec.streams)})")
    tr, sp = rec.streams[topic], rec.streams.get(SETPOINT_TOPIC)
    if sp is None or sp.data.shape[0] == 0:
        raise ValueError(f"no {SETPOINT_TOPIC} samples in the bag: nothing was commanded")
    t_tr, t_sp = _sample_times_ns(tr), _sample_times_ns(sp)
    inside = (t_tr >= t_sp[0]) & (t_tr <= t_sp[-1])
    if not inside.any():
        raise ValueError(f"none of the {t_tr.size} tracked poses falls within the commanded motion's span")
    t = t_tr[inside]
    cmd = np.stack([np.interp(t, t_sp, sp.data[:, c]) for c in range(6)], axis=1)
    et, er, tracked, commanded = _errors(setup, tr.data[inside], cmd)
    # the lag behind the command, from the tracked poses as datum poses, and the error once it is taken out
    lag = {"lag_ms": None, "rmse_translation_after_lag_mm": None, "rmse_rotation_after_lag_deg": None}
    if t.size >= 3:
        home, T_dp = pose_to_matrix(setup.platform_home_in_base), pose_to_matrix(setup.motion_datum_in_platform)
        datum = np.array([matrix_to_pose(invert(T_dp) @ invert(home) @ pose_to_matrix(x) @ T_dp)
                          for x in tr.data[inside]])
        lag_s = pose_lag((t - t_sp[0]) * 1e-9, datum[:, :3], (t_sp - t_sp[0]) * 1e-9, sp.data[:, :3])
        lagged = np.stack([np.interp(t - lag_s * 1e9, t_sp, sp.data[:, c]) for c in range(6)], axis=1)
        et_lag, er_lag, _, _ = _errors(setup, tr.data[inside], lagged)
        lag = {"lag_ms": 1e3 * lag_s,
               "rmse_translation_after_lag_mm": float(np.sqrt(np.mean(np.sum(et_lag ** 2, axis=1)))),
               "rmse_rotation_after_lag_deg": float(np.sqrt(np.mean(er_lag ** 2)))}
    return {"topic": topic, "samples": int(t.size), "t_s": ((t - t[0]) * 1e-9).tolist(),
            "rmse_translation_mm": float(np.sqrt(np.mean(np.sum(et ** 2, axis=1)))),
            "rmse_rotation_deg": float(np.sqrt(np.mean(er ** 2))),
            "rmse_per_axis_mm": np.sqrt(np.mean(et ** 2, axis=0)).tolist(),
            "max_translation_mm": float(np.max(np.linalg.norm(et, axis=1))), "max_rotation_deg": float(er.max()),
            **lag, "tracked": np.array(tracked).tolist(), "commanded": np.array(commanded).tolist()}


def _errors(setup, tracked_poses, commanded_datum):
    """(translation errors (N, 3) mm, rotation errors (N,) deg, tracked poses, commanded platform poses)."""
    et, er, tracked, commanded = [], [], [], []
    for x_t, x_c in zip(tracked_poses, commanded_datum):
        T = pose_to_matrix(x_t)
        C = commanded_platform_pose(setup.platform_home_in_base, setup.motion_datum_in_platform, x_c)
        dt, dr = pose_errors(T, C)
        et.append(dt)
        er.append(dr)
        tracked.append(x_t)
        commanded.append(matrix_to_pose(C))
    return np.array(et) * 1e3, np.array(er), tracked, commanded


def _plot(path, doc: dict) -> None:
    fig = Figure(figsize=(12, 8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 2, sharex=True).T.ravel()
    t = np.array(doc["t_s"])
    tr, cm = np.array(doc["tracked"]), np.array(doc["commanded"])
    names = ("x (mm)", "y (mm)", "z (mm)", "roll (deg)", "pitch (deg)", "yaw (deg)")
    for c, ax in enumerate(axes):
        k = 1e3 if c < 3 else np.degrees(1.0)
        ax.plot(t, cm[:, c] * k, color="0.5", lw=1.2, label="commanded")
        ax.plot(t, tr[:, c] * k, ".", color="tab:blue", ms=2, label="tracked")
        ax.set_ylabel(names[c])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[2].set_xlabel("s")
    axes[5].set_xlabel("s")
    lag = "" if doc["lag_ms"] is None else (f"; {doc['lag_ms']:.1f} ms behind it, "
                                            f"{doc['rmse_translation_after_lag_mm']:.3f} mm without the lag")
    fig.suptitle(f"Camera tracking against the command: RMSE {doc['rmse_translation_mm']:.3f} mm, "
                 f"{doc['rmse_rotation_deg']:.4f} deg over {doc['samples']} frames{lag}")
    fig.savefig(path)


def cmd_report(args) -> int:
    out = check_out_dir(args.out)
    check_in_path(args.bag, "bag", directory_ok=True)
    rec = read_bag(args.bag, require=(SETPOINT_TOPIC,))
    if args.setup:
        setup = load_setup(args.setup)
    elif rec.setup_text:
        setup = parse_setup(rec.setup_text, f"{args.bag}: {SETUP_TOPIC}")
    else:
        return _err(f"{args.bag}: no {SETUP_TOPIC}; give --setup")
    doc = compare_tracking(rec, setup, args.topic)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tracking.json").write_text(json.dumps(doc, indent=1) + "\n")
    _plot(out / "tracking.png", doc)
    print(f"{doc['samples']} tracked poses: RMSE {doc['rmse_translation_mm']:.3f} mm (x y z "
          f"{', '.join(f'{v:.3f}' for v in doc['rmse_per_axis_mm'])}), {doc['rmse_rotation_deg']:.4f} deg; "
          f"max {doc['max_translation_mm']:.3f} mm, {doc['max_rotation_deg']:.4f} deg")
    if doc["lag_ms"] is not None:
        print(f"{doc['lag_ms']:.1f} ms behind the command; {doc['rmse_translation_after_lag_mm']:.3f} mm and "
              f"{doc['rmse_rotation_after_lag_deg']:.4f} deg once that lag is taken out")
    print(f"wrote {out / 'tracking.json'} and {out / 'tracking.png'}")
    return 0


def cmd_calibrate(args) -> int:
    check_out_file(args.out)
    if not Path(args.folder).is_dir():
        return _err(f"{args.folder}: not a folder of board views")
    if args.marker >= args.square:
        return _err(f"--marker {args.marker:g} m: the marker must be smaller than its square ({args.square:g} m)")
    spec = BoardSpec(args.squares_x, args.squares_y, args.square, args.marker, args.dictionary)
    files = sorted(f for f in Path(args.folder).glob(args.pattern) if f.is_file())
    if not files:
        return _err(f"no {args.pattern} images in {args.folder}")
    images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    bad = [str(f) for f, im in zip(files, images) if im is None]
    if bad:
        return _err(f"not images OpenCV can read: {', '.join(bad)}")
    cam, rms, used = calibrate_camera(images, spec)
    doc = cam.to_dict()
    doc.update({"rms_reprojection_px": rms, "views": used, "board": spec.__dict__})
    Path(args.out).write_text(yaml.safe_dump(doc, sort_keys=False))
    print(f"{used} of {len(images)} views used: RMS reprojection error {rms:.3f} px; wrote {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="hexapod-track", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("report", help="tracked against commanded platform poses of a bag")
    r.set_defaults(func=cmd_report)
    r.add_argument("bag", help="the recorded bag (with the tracked poses and the setpoints)")
    r.add_argument("--out", required=True, help="folder for tracking.json and tracking.png")
    r.add_argument("--setup", help="set-up YAML (default: the bag's own set-up)")
    r.add_argument("--topic", default=TRACKED_POSE_TOPIC, help=f"the tracked poses (default {TRACKED_POSE_TOPIC})")
    c = sub.add_parser("calibrate-camera", help="intrinsics and distortion from board views")
    c.add_argument("folder")
    c.add_argument("--out", required=True)
    c.add_argument("--pattern", default="*.png")
    c.add_argument("--squares-x", type=whole(3, 100), default=9)
    c.add_argument("--squares-y", type=whole(3, 100), default=7)
    c.add_argument("--square", type=number(0, 1, "m", lo_open=True), default=0.030)
    c.add_argument("--marker", type=number(0, 1, "m", lo_open=True), default=0.022)
    c.add_argument("--dictionary", default="DICT_5X5_100")
    c.set_defaults(func=cmd_calibrate)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run("hexapod-track", args.func, args, out=getattr(args, "out", None))


if __name__ == "__main__":
    sys.exit(main())
