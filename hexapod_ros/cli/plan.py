"""``hexapod-plan``: range of motion, trajectory checks and point-to-point moves, without ROS.

    hexapod-plan workspace [--json]             range of each DOF from home and what limits it (paper, Table 2)
    hexapod-plan check FILE [--json]            check a trajectory (.csv, .npz) or a pose sequence (.yaml)
    hexapod-plan move FILE.yaml --out OUT.csv   plan minimum-jerk moves through a pose sequence, check, write

Exit status: 0 safe, 1 refused by the safety check, 2 bad input (the message says what is wrong).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from hexapod_ros.config import ConfigError
from hexapod_ros.core.clearance import table_for_hexapod
from hexapod_ros.core.geometry import DOFS, load_hexapod
from hexapod_ros.core.limits import TrajectoryError, check_trajectory
from hexapod_ros.core.motion import plan_sequence
from hexapod_ros.core.workspace import range_of_motion
from hexapod_ros.io.setup import load_setup
from hexapod_ros.io.trajectory import PoseSequence, TrajectoryFileError, read_trajectory_file, write_csv


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="hexapod YAML (default: config/hexapod.yaml)")
    p.add_argument("--setup", help="set-up YAML (contract): motion datum and payload; default: datum at the "
                                   "platform origin, no payload")
    p.add_argument("--no-clearance", action="store_true", help="skip the yoke clearance table")
    p.add_argument("--quiet", action="store_true", help="no progress bar while the clearance table builds")


def _workspace(args, hexapod, datum, table) -> int:
    rom = range_of_motion(hexapod, datum, table)
    if args.json:
        print(json.dumps({k: {kk: vv for kk, vv in v.items() if not kk.endswith("_constraint")}
                          for k, v in rom.items()}, indent=2))
        return 0
    print(f"Range of motion from home, each DOF alone (datum {list(datum)}):")
    print(f"{'DOF':6s} {'max':>10s} {'limited by':>18s} {'min':>10s} {'limited by':>18s}")
    for dof in DOFS:
        r = rom[dof]
        conv = (lambda v: f"{v:.3f} m") if dof in DOFS[:3] else (lambda v: f"{math.degrees(v):.1f} deg")
        print(f"{dof:6s} {conv(r['max']):>10s} {r['max_constraint']:>18s} {conv(r['min']):>10s} "
              f"{r['min_constraint']:>18s}")
    return 0


def _report(args, report) -> int:
    print(report.to_json() if args.json else report.table())
    return 0 if report.passed else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="hexapod-plan", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("workspace", help="range of motion of each DOF from home")
    w.add_argument("--json", action="store_true")
    _common(w)
    c = sub.add_parser("check", help="check a trajectory or pose sequence file")
    c.add_argument("file")
    c.add_argument("--json", action="store_true")
    _common(c)
    m = sub.add_parser("move", help="plan minimum-jerk moves through a pose sequence (.yaml) and write a CSV")
    m.add_argument("file")
    m.add_argument("--out", required=True)
    m.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    m.add_argument("--json", action="store_true")
    _common(m)
    args = ap.parse_args(argv)
    try:
        hexapod = load_hexapod(args.config)
        datum, payload = (0.0,) * 6, None
        if args.setup:
            setup = load_setup(args.setup)
            datum, payload = tuple(setup.motion_datum_in_platform), setup.payload
        table = None if args.no_clearance else table_for_hexapod(hexapod, progress=not args.quiet)
        if args.cmd == "workspace":
            return _workspace(args, hexapod, datum, table)
        traj = read_trajectory_file(args.file)
        if args.cmd == "move" or isinstance(traj, PoseSequence):
            if not isinstance(traj, PoseSequence):
                raise TrajectoryFileError(f"{args.file}: 'move' takes a pose sequence (.yaml)")
            rate = args.rate if args.cmd == "move" else 1000.0
            t, P, report = plan_sequence(hexapod, traj.poses, sample_rate=rate, duration=traj.move_time_s,
                                         datum_in_platform=datum, payload=payload, clearance_table=table)
            if args.cmd == "move":
                if not report.passed:
                    print(report.table(), file=sys.stderr)
                    print("nothing written: the planned motion is not safe", file=sys.stderr)
                    return 1
                write_csv(args.out, t, P)
                print(f"wrote {args.out}: {t.size} samples, {t[-1]:.3f} s", file=sys.stderr)
            return _report(args, report)
        report = check_trajectory(hexapod, traj.times, traj.poses, datum_in_platform=datum, payload=payload,
                                  clearance_table=table)
        return _report(args, report)
    except (ConfigError, TrajectoryFileError, TrajectoryError, ValueError) as exc:
        print(f"hexapod-plan: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
