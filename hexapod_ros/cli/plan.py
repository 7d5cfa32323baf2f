"""``hexapod-plan``: range of motion, trajectory checks and point-to-point moves, without ROS.

    hexapod-plan workspace [--json]             range of each DOF from home and what limits it (paper, Table 2)
    hexapod-plan check FILE [--json]            check a trajectory (.csv, .npz) or a pose sequence (.yaml)
    hexapod-plan move FILE.yaml --out OUT.csv   plan minimum-jerk moves through a pose sequence, check, write
    hexapod-plan sine --dof x --amplitude 0.05 --frequency 1 --periods 15 --out OUT.csv
                                                a single-frequency test (paper, Table 1) with smooth ramps

Exit status: 0 safe, 1 refused by the safety check, 2 bad input (one line naming the file, key or option at fault;
nothing is written). Sample rates are at most 100 kHz and a written trajectory at most 10,000,000 samples.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from hexapod_ros.cli.errors import Parser, check_out_file, number, run, whole
from hexapod_ros.contract import DOFS
from hexapod_ros.core.limits import check_trajectory
from hexapod_ros.core.motion import minimum_jerk, plan_sequence
from hexapod_ros.core.workspace import range_of_motion
from hexapod_ros.io.clearance_file import table_for_hexapod
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.paths import check_readable
from hexapod_ros.io.setup import check_setup_matches, load_setup
from hexapod_ros.io.trajectory import PoseSequence, TrajectoryFileError, read_trajectory_file, write_csv


#: Largest sample rate (Hz) and trajectory length (samples) hexapod-plan writes: beyond, a typo, not a test.
MAX_RATE_HZ = 100000.0
MAX_SAMPLES = 10_000_000
#: the FILE suffixes ``check`` reads (trajectories and pose sequences) and ``move`` reads (pose sequences)
CHECK_SUFFIXES = (".csv", ".npz", ".yaml", ".yml")
MOVE_SUFFIXES = (".yaml", ".yml")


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
    print(f"{'DOF':6s} {'max':>10s} {'limited by':>28s} {'min':>10s} {'limited by':>28s}")
    for dof in DOFS:
        r = rom[dof]
        conv = (lambda v: f"{v:.3f} m") if dof in DOFS[:3] else (lambda v: f"{math.degrees(v):.1f} deg")
        by = {key: f"{r[key + '_limited_by']} ({r[key + '_constraint']})" for key in ("max", "min")}
        print(f"{dof:6s} {conv(r['max']):>10s} {by['max']:>28s} {conv(r['min']):>10s} {by['min']:>28s}")
    return 0


def sine_trajectory(dof: str, amplitude: float, frequency: float, periods: int, ramp: float, rate: float):
    """amplitude * sin(2 pi f t) in one DOF for whole periods, faded in and out over ``ramp`` seconds by a quintic
    (C2) envelope so that the platform starts and stops at rest."""
    for name, v in (("amplitude", amplitude), ("frequency", frequency), ("ramp", ramp), ("rate", rate)):
        if not np.isfinite(v) or (v <= 0 if name != "ramp" else v < 0):
            raise ValueError(f"--{name}: expected a positive number, got {v}")
    if periods < 1:
        raise ValueError(f"--periods: expected at least 1, got {periods}")
    if frequency >= rate / 2:
        raise ValueError(f"--frequency {frequency} Hz is not below the Nyquist frequency {rate / 2} Hz")
    n_ramp = int(round(ramp * rate))
    n = int(round(periods / frequency * rate))
    if n + 2 * n_ramp + 1 > MAX_SAMPLES:
        raise ValueError(f"--periods {periods} at --frequency {frequency:g} Hz and --rate {rate:g} Hz: "
                         f"{n + 2 * n_ramp + 1:,} samples, more than the {MAX_SAMPLES:,} hexapod-plan writes")
    t = np.arange(n + 2 * n_ramp + 1) / rate
    env = np.ones(t.size)
    if n_ramp:
        env[:n_ramp] = minimum_jerk(np.arange(n_ramp) / n_ramp)
        env[-n_ramp:] = env[:n_ramp][::-1]
    P = np.zeros((t.size, 6))
    P[:, DOFS.index(dof)] = amplitude * env * np.sin(2 * np.pi * frequency * (t - n_ramp / rate))
    return t, P


def _write_if_safe(args, t, P, report) -> int:
    """Write the trajectory to ``args.out`` only when it passed; print the report either way."""
    if not report.passed:
        print(report.table(), file=sys.stderr)
        print("nothing written: the motion is not safe", file=sys.stderr)
        return 1
    write_csv(args.out, t, P)
    print(f"wrote {args.out}: {t.size} samples, {t[-1]:.3f} s", file=sys.stderr)
    return _report(args, report)


def _report(args, report) -> int:
    print(report.to_json() if args.json else report.table())
    return 0 if report.passed else 1


def main(argv=None) -> int:
    ap = Parser(prog="hexapod-plan", description=__doc__.split("\n\n")[0])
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
    m.add_argument("--rate", type=number(0, MAX_RATE_HZ, "Hz", lo_open=True), default=1000.0,
                   help="sample rate, Hz (default 1000)")
    m.add_argument("--json", action="store_true")
    _common(m)
    sn = sub.add_parser("sine", help="write a single-frequency trajectory with ramps (the monotone surge test)")
    sn.add_argument("--dof", choices=DOFS, default="x")
    sn.add_argument("--amplitude", type=number(0, 1, "m or rad", lo_open=True), required=True, help="m or rad")
    sn.add_argument("--frequency", type=number(0, lo_open=True, unit="Hz"), required=True, help="Hz")
    sn.add_argument("--periods", type=whole(1), default=15)
    sn.add_argument("--ramp", type=number(0, 60, "s"), default=1.0,
                    help="ramp-in and ramp-out time, s (default 1)")
    sn.add_argument("--rate", type=number(0, MAX_RATE_HZ, "Hz", lo_open=True), default=1000.0,
                    help="sample rate, Hz (default 1000)")
    sn.add_argument("--out", required=True)
    sn.add_argument("--json", action="store_true")
    _common(sn)
    args = ap.parse_args(argv)
    return run("hexapod-plan", _main, args, out=getattr(args, "out", None))


def check_file_argument(path, cmd: str) -> Path:
    """Refuse, before anything is loaded or built (the clearance table takes ~36 s on first use), a FILE that
    ``cmd`` (check, move) cannot read: missing, a directory, of another suffix, unreadable. Raises
    :class:`TrajectoryFileError` naming the file."""
    p = Path(path)
    if not p.exists():
        raise TrajectoryFileError(f"{p}: no such file")
    if p.is_dir():
        raise TrajectoryFileError(f"{p}: is a directory, not a trajectory file")
    suffix = p.suffix.lower()
    if cmd == "move" and suffix not in MOVE_SUFFIXES:
        raise TrajectoryFileError(f"{p}: 'move' takes a pose sequence (.yaml)")
    if suffix not in CHECK_SUFFIXES:
        raise TrajectoryFileError(f"{p}: unknown trajectory format '{suffix}' (use .csv, .npz or .yaml)")
    check_readable(p, TrajectoryFileError)
    return p


def _main(args) -> int:
    # the options' files first, then FILE (cheap checks, then its content), the clearance table last (expensive)
    if getattr(args, "out", None) is not None:
        check_out_file(args.out)
    hexapod = load_hexapod(args.config)
    datum, payload = (0.0,) * 6, None
    if args.setup:
        setup = load_setup(args.setup)
        check_setup_matches(setup, hexapod, args.setup)
        datum, payload = tuple(setup.motion_datum_in_platform), setup.payload
    if args.cmd in ("check", "move"):
        check_file_argument(args.file, args.cmd)
    traj = read_trajectory_file(args.file) if args.cmd in ("check", "move") else None
    if args.cmd == "move" and not isinstance(traj, PoseSequence):
        raise TrajectoryFileError(f"{args.file}: 'move' takes a pose sequence (.yaml)")
    table = None if args.no_clearance else table_for_hexapod(hexapod, progress=not args.quiet)
    if args.cmd == "workspace":
        return _workspace(args, hexapod, datum, table)
    if args.cmd == "sine":
        t, P = sine_trajectory(args.dof, args.amplitude, args.frequency, args.periods, args.ramp, args.rate)
        report = check_trajectory(hexapod, t, P, datum_in_platform=datum, payload=payload, clearance_table=table)
        return _write_if_safe(args, t, P, report)
    if isinstance(traj, PoseSequence):
        rate = args.rate if args.cmd == "move" else 1000.0
        t, P, report = plan_sequence(hexapod, traj.poses, sample_rate=rate, duration=traj.move_time_s,
                                     datum_in_platform=datum, payload=payload, clearance_table=table)
        if args.cmd == "move":
            return _write_if_safe(args, t, P, report)
        return _report(args, report)
    report = check_trajectory(hexapod, traj.times, traj.poses, datum_in_platform=datum, payload=payload,
                              clearance_table=table)
    return _report(args, report)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
