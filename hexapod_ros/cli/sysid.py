"""``hexapod-sysid``: identify total mass and damping matrices from contract bags; simulate campaigns.

    hexapod-sysid identify BAG --out DIR [--setup SETUP.yaml] [--delay auto|none|SECONDS] [--delay-from JSON]
                           [--degree R] [--input commanded|measured|imu] [--no-plots] [--no-prediction] [--quiet]
    hexapod-sysid simulate DESIGN.json --setup SETUP.yaml --out BAG [--noise-force N] [--noise-torque NM]
                           [--delay S] [--servo-lag S] [--measured] [--imu] [--imu-rate HZ] [--wrench-rate HZ]
                           [--wrench-phase S] [--drift N]
                           [--model MODEL.yaml] [--hydro-method periodic|impulse] [--seed N] [--quiet]
    hexapod-sysid diagnose BAG --out DIR [--setup SETUP.yaml] [--effects NAME,...] [--min-gain G]
                           [--no-identify] [--input commanded|measured|imu] [--no-plots] [--quiet]

``identify`` writes ``DIR/identification.json`` (CONTRACT.md), ``DIR/identification.npz`` (everything: H, its noise
and total standard deviations, G, the matrices, the per-realization estimates, the prediction) and the plots
``total_mass.png``, ``damping.png``, ``frf.png``. A wet set-up with a ``geometry`` but no ``hydrodynamics`` gets a
capytaine prediction (said on stderr). ``simulate`` plays every experiment of a design on the twin and records the
bag (BAG is a new directory). ``diagnose`` compares the bag with the twin's simulation of its commands, fits the
catalogue of effects and writes ``DIR/diagnosis.json`` (CONTRACT.md), ``DIR/model.yaml`` (the accepted effects, for
``identify --model`` and ``simulate --model``), ``DIR/report.md``, ``residual_spectra.png`` and
``line_ratios.png``; unless ``--no-identify``, it also identifies the bag before and after the model's corrections
and gives their mass and damping errors against the set-up's prediction (the truth for a simulated bag).

``--input`` (identify, diagnose): the motion input (:mod:`hexapod_ros.app.measured_input`); default measured where the
bag's ``/hexapod/measured_pose`` covers an experiment, else commanded; the report says which and why, per
experiment, and which alignment (trigger edge or stamps) each used. ``simulate --measured`` plays the commands
through the fake controller's PID (:mod:`hexapod_ros.app.servo_playback`) and records ``/hexapod/measured_pose`` and
each experiment's TriggerEdges. ``simulate --imu`` records ``/imu/data`` for the motion played (the wrench's) through
the fake IMU (:mod:`hexapod_ros.app.imu_playback`: BMI088-like noise and bias, its own clock at ``--imu-rate``, default
400 Hz); the set-up needs ``imu_in_platform``. ``identify --input imu`` uses it (never by default).

Options are checked before anything is computed or written (ranges in :func:`build_parser`: delays 0 to 1 s, noise
0 to 1000 N and 0 to 100 N m, the wrench rate above twice the design's highest line and at most 50 kS/s, the NI
9239's rate; ``--min-gain`` from 0 to below 1; ``--degree`` 0 to 6).

Exit status: 0 done, 2 bad input (one line naming the file, experiment, key or option at fault; see
:mod:`hexapod_ros.cli.errors`).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hexapod_ros.app.campaign import CLOCK_ORIGIN_NS, simulate_campaign
from hexapod_ros.app.diagnosis import diagnose_bag, diagnosis_json, load_model_file, summary_lines, write_model_file
from hexapod_ros.app.identification import identify as identify_fn
from hexapod_ros.app.imu_playback import DEFAULT_IMU_RATE, ImuPlayback
from hexapod_ros.app.measured_input import INPUTS
from hexapod_ros.app.servo_playback import ServoPlayback
from hexapod_ros.app.sysid_job import MAX_DELAY_S, check_delay, predicted_matrices, run_identify
from hexapod_ros.cli.errors import Parser, check_in_path, check_out_dir, number, run, whole
from hexapod_ros.contract import DOFS, IMU_TOPIC, MEASURED_POSE_TOPIC, SETUP_TOPIC
from hexapod_ros.core.effects import analyse, corrected_inputs, effects_to_model
from hexapod_ros.core.twin import TwinModel
from hexapod_ros.hardware.imu import RATE_RANGE as IMU_RATE_RANGE
from hexapod_ros.io import hydro_file as hydro
from hexapod_ros.io.config import ConfigError, read_text
from hexapod_ros.io.design import load_design
from hexapod_ros.io.paths import check_readable
from hexapod_ros.io.diagnosis_plots import plot_line_ratios, plot_residual_spectra
from hexapod_ros.io.setup import load_setup

__all__ = ["main", "MAX_DELAY_S", "check_delay", "run_identify", "run_diagnose"]

PROG = "hexapod-sysid"
#: The NI 9239's highest rate (50 kS/s), the top of the wrench rates ``simulate`` accepts.
MAX_WRENCH_RATE_HZ = 50000.0
#: ``--input`` choices
INPUT_CHOICES = INPUTS


def _bar(total: int, desc: str, quiet: bool):
    """``(step, close)`` of a tqdm bar on stderr that appears with the first ``step(done, total)``: whatever is
    refused before the work begins (an option, a file, a bag that is not one) is one line, with no bar before it."""
    if quiet:
        return None, lambda: None
    state = {"n": 0, "bar": None}

    def step(done, tot):
        bar = state["bar"]
        if bar is None:
            bar = state["bar"] = tqdm(total=tot, desc=desc, unit="exp", file=sys.stderr, leave=False)
        bar.total = tot
        bar.update(done - state["n"])
        state["n"] = done

    def close():
        if state["bar"] is not None:
            state["bar"].close()
    return step, close


def check_bag_argument(path) -> Path:
    """Refuse, before any progress bar or reading, a BAG argument that cannot be a bag: missing, a file that is not
    ``.mcap`` or ``.db3``, a directory with neither ``metadata.yaml`` nor an ``.mcap`` file, or unreadable (what
    ``hexapod_ros.io.bags`` then opens). Raises ConfigError naming it."""
    p = check_in_path(path, "bag", directory_ok=True)
    if p.is_dir():
        meta = p / "metadata.yaml"
        files = [meta] if meta.is_file() else sorted(p.glob("*.mcap"))
        if not files:
            raise ConfigError(f"{p}: not a bag: a directory with neither metadata.yaml nor an .mcap file")
    else:
        if p.suffix not in (".mcap", ".db3"):
            raise ConfigError(f"{p}: not a bag: expected a bag directory (with metadata.yaml) or an .mcap file")
        files = [p]
    for f in files:
        check_readable(f, ConfigError)
    return p


def _delay_option(args):
    if args.delay_from:
        text = read_text(args.delay_from)
        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise ConfigError(f"--delay-from {args.delay_from}: not valid JSON ({exc})") from None
        if not isinstance(doc, dict) or "delay_s" not in doc:
            raise ConfigError(f"--delay-from {args.delay_from}: delay_s: missing (an identification.json has it)")
        return check_delay(doc["delay_s"], f"--delay-from {args.delay_from}: delay_s")
    if args.delay in ("auto", "none"):
        return args.delay
    try:
        value = float(args.delay)
    except ValueError:
        raise ConfigError(f"--delay: expected auto, none or seconds, got {args.delay!r}") from None
    return check_delay(value, "--delay")


def _check_inputs(args) -> None:
    """Read the set-up and model files named by the options before any progress bar or computation."""
    if args.setup:
        load_setup(args.setup)
    if getattr(args, "model", None):
        read_text(args.model)  # names the file when it is a directory or not UTF-8
        load_model_file(args.model)


def cmd_identify(args) -> int:
    delay = _delay_option(args)
    check_out_dir(args.out)
    check_in_path(args.bag, "bag", directory_ok=True)
    _check_inputs(args)
    check_bag_argument(args.bag)
    step, close = _bar(1, "identify", args.quiet)
    try:
        ident, _, pred = run_identify(args.bag, args.out, setup_file=args.setup, delay=delay, degree=args.degree,
                                      plots=not args.no_plots, prediction=not args.no_prediction,
                                      quiet=args.quiet, progress=step, model_file=args.model, input=args.input)
    finally:
        close()
    for w in ident.warnings:
        print(f"hexapod-sysid: warning: {w}", file=sys.stderr)
    if not args.quiet:
        _summary(ident, pred)
    print(f"wrote {Path(args.out) / 'identification.json'}")
    return 0


def input_lines(ident) -> list:
    """One line per experiment: the input it used and why, and how its wrench was aligned."""
    return [f"  {eid}: input {v['input']} ({v['reason']}); aligned by {ident.alignment.get(eid, 'stamps')}"
            for eid, v in ident.inputs.items()]


def _summary(ident, pred) -> None:
    print("\n".join(input_lines(ident)))
    f = ident.frequencies_hz
    print(f"{f.size} lines {f[0]:.2f}-{f[-1]:.2f} Hz, DOFs {' '.join(ident.excited_dofs)}, "
          f"{ident.realizations} realization(s), delay {ident.delay_s * 1e3:.2f} ms "
          f"({'estimated' if ident.delay_estimated else 'given'})")
    for d in ident.excited_dofs:
        j = DOFS.index(d)
        m = ident.total_mass[:, j, j]
        s = ident.solid_mass[j, j]
        line = (f"  {d:>5s}: total mass mean {m.mean():.4g} (min {m.min():.4g}, max {m.max():.4g}); solid {s:.4g}; "
                f"RMSE vs solid {np.sqrt(np.mean((m - s) ** 2)):.4g}")
        if pred is not None:
            mp = np.interp(f, pred[0], pred[1][:, j, j])
            line += f"; prediction mean {mp.mean():.4g}, RMSE vs prediction {np.sqrt(np.mean((m - mp) ** 2)):.4g}"
        print(line)


def cmd_simulate(args) -> int:
    check_out_dir(args.out, new=True)
    _check_inputs(args)
    design = load_design(args.design)
    setup = load_setup(args.setup)
    f_top = max(design.lines) * design.spec.f0
    if args.wrench_rate is not None and args.wrench_rate <= 2 * f_top:
        raise ConfigError(f"--wrench-rate: {args.wrench_rate:g} Hz does not exceed twice the design's highest line "
                          f"({f_top:g} Hz): the wrench would alias")
    if args.wrench_phase >= 1.0 / (args.wrench_rate or design.spec.sample_rate):
        raise ConfigError(f"--wrench-phase: expected less than one wrench sample "
                          f"({1.0 / (args.wrench_rate or design.spec.sample_rate):g} s), got {args.wrench_phase:g}")
    hd = hydro.from_setup(setup) if setup.fluid is not None else None
    if setup.fluid is not None and hd is None:
        raise ConfigError(f"{args.setup}: a wet set-up needs hydrodynamics or a geometry to simulate")
    if args.measured and (args.servo_lag or args.delay):
        raise ConfigError("--measured plays the commands through the fake controller's PID: --servo-lag and --delay "
                          "would add a second lag on top of it (give neither)")
    model = TwinModel.from_setup(
        setup, hydro=hd, noise_std=np.array([args.noise_force] * 3 + [args.noise_torque] * 3),
        delay_s=args.delay, servo_time_constant_s=args.servo_lag, hydro_method=args.hydro_method,
        drift=np.array([args.drift] * 3 + [args.drift * 0.1] * 3))
    if args.model:
        model = effects_to_model(model, load_model_file(args.model))
    imu = None
    if args.imu:
        if setup.imu_in_platform is None:
            raise ConfigError(f"--imu: {args.setup}: imu_in_platform: missing (the IMU's pose in platform)")
        imu = ImuPlayback(setup, origin_ns=CLOCK_ORIGIN_NS, rate=args.imu_rate or DEFAULT_IMU_RATE, seed=args.seed)
    elif args.imu_rate is not None:
        raise ConfigError("--imu-rate: only with --imu")
    motion = None
    if args.measured:
        motion = ServoPlayback(setup, origin_ns=CLOCK_ORIGIN_NS)
    step, close = _bar(design.n_experiments, "simulate", args.quiet)
    try:
        bag = simulate_campaign(design, setup.text, model, args.out, wrench_rate=args.wrench_rate,
                                wrench_phase_s=args.wrench_phase, seed=args.seed, progress=step, motion=motion,
                                imu=imu)
    finally:
        close()
    print(f"wrote {bag} ({design.n_experiments} experiments)")
    return 0


def _errors_against(ident, ref) -> dict:
    """Mass and damping errors of an identification's excited diagonal against a reference (f, M, C)."""
    f = ident.frequencies_hz
    out = {}
    for d in ident.excited_dofs:
        j = DOFS.index(d)
        m, c = ident.total_mass[:, j, j], ident.damping[:, j, j]
        m_ref = np.interp(f, ref[0], ref[1][:, j, j])
        c_ref = np.interp(f, ref[0], ref[2][:, j, j])
        out[d] = {"total_mass_mean": float(m.mean()), "reference_mean": float(m_ref.mean()),
                  "total_mass_rmse": float(np.sqrt(np.mean((m - m_ref) ** 2))),
                  "total_mass_rel_rmse": float(np.sqrt(np.mean(((m - m_ref) / m_ref) ** 2))),
                  "damping_rmse": float(np.sqrt(np.mean((c - c_ref) ** 2))),
                  "damping_mean": float(c.mean()), "damping_reference_mean": float(c_ref.mean())}
    return out


def run_diagnose(bag, out, *, setup_file=None, effects=None, min_gain=0.01, identify=True, plots=True,
                 progress=None, input=None):  # noqa: A002 - the option's name
    """Diagnose ``bag`` and write ``out``/diagnosis.json, model.yaml, report.md and the plots; returns the doc."""
    if not (isinstance(min_gain, (int, float)) and 0.0 <= min_gain < 1.0):
        raise ConfigError(f"min_gain: expected 0 to less than 1 (a share of the misfit beyond noise), got {min_gain!r}")
    check_out_dir(out)
    check_in_path(bag, "bag", directory_ok=True)
    setup = load_setup(setup_file) if setup_file else None
    candidates = [e.strip() for e in effects.split(",") if e.strip()] if effects else None
    diag, data, setup, warnings, experiments = diagnose_bag(bag, setup=setup, candidates=candidates,
                                                            min_gain=min_gain, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    extra = {"bag": str(bag), "warnings": warnings,
             "analysis": {"baseline": analyse(diag.base, data), "extended": analyse(diag.model, data)}}
    write_model_file(out / "model.yaml", diag.effects(), source=str(bag))
    if identify:
        if progress is not None:
            progress("identifying before and after the corrections")
        before = identify_fn(experiments, setup, input=input)
        ex2, setup2, opts = corrected_inputs(experiments, setup, diag.effects())
        after = identify_fn(ex2, setup2, input=input, **opts)
        pred = predicted_matrices(setup, before.solid_mass, True)
        if pred is None:  # dry: the solid body, no damping
            f = before.frequencies_hz
            ref = (f, np.repeat(before.solid_mass[None], f.size, axis=0), np.zeros((f.size, 6, 6)), "solid mass")
        else:
            ref = pred
        extra["identification"] = {
            "reference": ref[3] if isinstance(ref[3], str) else str(ref[3]),
            "input": before.inputs, "alignment": before.alignment,
            "before": {"delay_s": before.delay_s, "errors": _errors_against(before, ref)},
            "after": {"delay_s": after.delay_s, "errors": _errors_against(after, ref)}}
    doc = diagnosis_json(diag, extra)
    (out / "diagnosis.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    if plots:
        plot_residual_spectra(out / "residual_spectra.png", diag.base, diag.model, data, f"({Path(bag).name})")
        plot_line_ratios(out / "line_ratios.png", diag.base, diag.model, data, f"({Path(bag).name})")
    (out / "report.md").write_text(_report(doc, diag, plots))
    return doc, diag


def _report(doc: dict, diag, plots: bool) -> str:
    lines = [f"# Diagnosis of {doc.get('bag', '')}", "",
             f"Baseline simulation: residual {doc['baseline']['residual_rel']:.4f} "
             "(||measured - simulated|| / ||measured||, every sample of every experiment, ramps excluded).", ""]
    if not diag.findings:
        lines += ["**No finding**: no effect of the catalogue lowers the residual beyond what the noise explains.", ""]
    else:
        lines += ["| # | effect | parameters (+- 1 sigma) | residual before | after | gain |", "|---|---|---|---|---|---|"]
        for k, f in enumerate(diag.findings, 1):
            lines.append(f"| {k} | `{f.effect}` | {_params_text(f.parameters, f.uncertainty)} | "
                         f"{f.residual_rel_before:.4f} | {f.residual_rel_after:.4f} | {f.gain:.3f} |")
        lines.append("")
        for k, f in enumerate(diag.findings, 1):
            lines.append(f"{k}. **{f.effect}**: {f.evidence}.")
        lines.append("")
    lines.append(f"Extended model: residual {doc['extended']['residual_rel']:.4f}.")
    lines.append("")
    if doc.get("not_accepted"):
        lines.append("Tried and not accepted (last round): " + ", ".join(
            f"`{r['effect']}` (chi2 drop {r['delta_chi2']:.1f}, needed {r['threshold']:.1f})"
            for r in doc["not_accepted"]) + ".")
        lines.append("")
    ident = doc.get("identification")
    if ident:
        lines += [f"Identification against the reference ({ident['reference']}; for a bag simulated from this "
                  "set-up, the truth):", "", "| DOF | total mass before | after | reference | rel. RMSE before | "
                  "after | damping RMSE before | after |", "|---|---|---|---|---|---|---|---|"]
        for d, b in ident["before"]["errors"].items():
            a = ident["after"]["errors"][d]
            lines.append(f"| {d} | {b['total_mass_mean']:.4g} | {a['total_mass_mean']:.4g} | {b['reference_mean']:.4g} "
                         f"| {100 * b['total_mass_rel_rmse']:.2f} % | {100 * a['total_mass_rel_rmse']:.2f} % | "
                         f"{b['damping_rmse']:.4g} | {a['damping_rmse']:.4g} |")
        lines.append("")
        for eid, v in ident.get("input", {}).items():
            lines.append(f"- {eid}: input {v['input']} ({v['reason']}); aligned by "
                         f"{ident.get('alignment', {}).get(eid, 'stamps')}")
        lines.append("")
        lines.append(f"Delay removed: before {1e3 * ident['before']['delay_s']:.2f} ms (estimated), after "
                     f"{1e3 * ident['after']['delay_s']:.2f} ms.")
        lines.append("")
    if plots:
        lines += ["![residual spectra](residual_spectra.png)", "", "![line ratios](line_ratios.png)", ""]
    return "\n".join(lines)


def _params_text(params: dict, unc: dict) -> str:
    def one(v, s):
        if v is None:
            return "n/a"
        return f"{v:.4g}" + (f" +- {s:.2g}" if s is not None else "")
    parts = []
    for k, v in params.items():
        u = unc.get(k)
        if isinstance(v, dict):
            parts.append(", ".join(f"{k}.{kk} {one(vv, (u or {}).get(kk))}" for kk, vv in v.items()))
        elif isinstance(v, list):
            parts.append(f"{k} [" + ", ".join(one(vv, (u or [None] * len(v))[i]) for i, vv in enumerate(v)) + "]")
        else:
            parts.append(f"{k} {one(v, u)}")
    return "; ".join(parts)


def cmd_diagnose(args) -> int:
    check_out_dir(args.out)
    check_bag_argument(args.bag)

    def progress(msg):
        if not args.quiet:
            print(f"hexapod-sysid diagnose: {msg}", file=sys.stderr, flush=True)
    doc, diag = run_diagnose(args.bag, args.out, setup_file=args.setup, effects=args.effects,
                             min_gain=args.min_gain, identify=not args.no_identify, plots=not args.no_plots,
                             progress=progress, input=args.input)
    for w in doc.get("warnings", []):
        print(f"hexapod-sysid: warning: {w}", file=sys.stderr)
    print("\n".join(summary_lines(diag)))  # --quiet silences the progress, not the result
    ident = doc.get("identification")
    if ident:
        for d, b in ident["before"]["errors"].items():
            a = ident["after"]["errors"][d]
            print(f"  {d:>5s}: total mass {b['total_mass_mean']:.4g} -> {a['total_mass_mean']:.4g} "
                  f"(reference {b['reference_mean']:.4g}), relative RMSE {100 * b['total_mass_rel_rmse']:.2f} % -> "
                  f"{100 * a['total_mass_rel_rmse']:.2f} %")
    print(f"wrote {Path(args.out) / 'diagnosis.json'} and {Path(args.out) / 'model.yaml'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("identify", help="identify a bag: identification.json, npz, plots")
    p.add_argument("bag")
    p.add_argument("--out", required=True)
    p.add_argument("--setup", help=f"set-up YAML overriding the bag's {SETUP_TOPIC}")
    p.add_argument("--delay", default="auto", help="auto (estimate from the phase), none, or seconds to remove")
    p.add_argument("--delay-from", help="take delay_s from an identification.json (e.g. of the dry run)")
    p.add_argument("--degree", type=whole(0, 6), default=2, help="degree of the local polynomials (default 2)")
    p.add_argument("--input", choices=INPUT_CHOICES, default=None,
                   help="motion input: commanded, measured or imu (default: measured where the bag has it)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-prediction", action="store_true", help="no panel-code prediction in the plots")
    p.add_argument("--model", help="model file (diagnose's model.yaml): correct its delay, servo lag, load-cell "
                                   "effects and centre of gravity before estimating")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_identify)
    s = sub.add_parser("simulate", help="play a design on the twin and record the bag")
    s.add_argument("design")
    s.add_argument("--setup", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--noise-force", type=number(0, 1000, "N"), default=0.5,
                   help="N, standard deviation per sample (0.5)")
    s.add_argument("--noise-torque", type=number(0, 100, "N m"), default=0.05,
                   help="N m, standard deviation per sample (0.05)")
    s.add_argument("--delay", type=number(0, MAX_DELAY_S, "s"), default=0.0,
                   help="s, the platform moves this long after its command")
    s.add_argument("--servo-lag", type=number(0, 1, "s"), default=0.0,
                   help="s, time constant of a first-order servo lag")
    s.add_argument("--measured", action="store_true",
                   help="play the commands through the fake controller's PID (40 Hz, TM 1000) and record "
                        f"{MEASURED_POSE_TOPIC} and the trigger edges")
    s.add_argument("--imu", action="store_true",
                   help=f"record {IMU_TOPIC} from the fake IMU (BMI088-like noise and bias, its own clock) for the "
                        "motion played; the set-up needs imu_in_platform")
    s.add_argument("--imu-rate", type=number(IMU_RATE_RANGE[0], IMU_RATE_RANGE[1], "Hz"), default=None,
                   help="Hz, the IMU's output data rate with --imu (default 400; the BMI088's 1 to 2000)")
    s.add_argument("--wrench-rate", type=number(0, MAX_WRENCH_RATE_HZ, "Hz", lo_open=True), default=None,
                   help="Hz of the wrench stream (default: setpoint's)")
    s.add_argument("--wrench-phase", type=number(0, 1, "s"), default=0.0,
                   help="s, offset of the wrench clock (< one sample)")
    s.add_argument("--drift", type=number(-1000, 1000, "N"), default=0.0,
                   help="N, load-cell zero drift after the trigger (a transient)")
    s.add_argument("--hydro-method", choices=("periodic", "impulse"), default="periodic")
    s.add_argument("--model", help="model file: its effects are added to the twin (after the options above)")
    s.add_argument("--seed", type=whole(0, 2 ** 32 - 1), default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_simulate)

    g = sub.add_parser("diagnose", help="what the simulation gets wrong: diagnosis.json, model.yaml, report")
    g.add_argument("bag")
    g.add_argument("--out", required=True)
    g.add_argument("--setup", help=f"set-up YAML overriding the bag's {SETUP_TOPIC}")
    g.add_argument("--effects", help="comma-separated effects to try (default: the whole catalogue)")
    g.add_argument("--min-gain", type=number(0, 1, hi_open=True), default=0.01,
                   help="smallest share of the misfit beyond noise an effect must remove (default 0.01)")
    g.add_argument("--no-identify", action="store_true", help="skip the identifications before and after")
    g.add_argument("--input", choices=INPUT_CHOICES, default=None,
                   help="motion input of the identifications (default: measured where the bag has it)")
    g.add_argument("--no-plots", action="store_true")
    g.add_argument("--quiet", action="store_true", help="no progress (the result is still printed)")
    g.set_defaults(func=cmd_diagnose)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run(PROG, args.func, args, out=getattr(args, "out", None))


if __name__ == "__main__":
    sys.exit(main())
