"""``hexapod-multisine``: design phase-optimised orthogonal multisine campaigns, check them, write them.

    hexapod-multisine design SPEC.yaml --out DIR [--setup SETUP.yaml] [--config HEXAPOD.yaml] [--no-clearance]
                             [--no-optimise] [--quiet] [--seed N] [overrides of the spec's keys]

designs the campaign of SPEC.yaml (M realizations x n_u experiments), runs the Part A safety check on every
experiment (ramps included, about the set-up's motion datum with its payload), finds the largest amplitude scale that
still passes, prints the crest factors and the check, and writes into DIR: ``design.json``, ``safety_reports.json``,
``crest_factors.csv``, the plots (PNG) and, only when every experiment passes, ``experiment_<NN>.npz``.

Exit status: 0 every experiment passes, 1 refused by the safety check (the design, the reports and the plots are still
written, the trajectories are not), 2 bad input (one line naming the file and key, or the option, at fault; nothing
is written).

Besides the spec's own validation, sizes are bounded (:data:`LIMITS`): at most 1000 periods, 100 realizations, a
100 kHz sample rate, 10,000,000 samples an experiment (2.8 h at 1 kHz; the paper's take 202,000), 60 s ramps, peaks
of 1 m (the stroke is 0.475 m) and 90 degrees.
"""
from __future__ import annotations

import inspect
import json
import math
import sys

from tqdm import tqdm

from hexapod_ros.cli.errors import Parser, check_out_dir, number, run, whole
from hexapod_ros.contract import DOFS
from hexapod_ros.core.excitation_check import check_design
from hexapod_ros.core.multisine import SPECTRA, MultisineError, MultisineSpec, design_multisine, optimise_phases
from hexapod_ros.io.clearance_file import table_for_hexapod
from hexapod_ros.io.config import Section, load_yaml
from hexapod_ros.io.design import (LIMITS, trajectory_name, write_crest_factors_csv, write_design,
                                   write_experiment_trajectories)
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.io.plots import write_plots
from hexapod_ros.io.setup import check_setup_matches, load_setup

__all__ = ["SPEC_KEYS", "spec_from_section", "load_spec", "main"]

SPEC_KEYS = ("description", "dofs", "band_hz", "resolution_hz", "sample_rate_hz", "periods", "realizations", "ramp_s",
             "spectrum", "weights", "translation_peak_m", "rotation_ratio", "peak", "seed")
_TRANSLATIONS = ("x", "y", "z")


def spec_from_section(s: Section) -> MultisineSpec:
    """A :class:`MultisineSpec` from a spec YAML (see the README): types and keys checked here with errors naming
    the file and key, the rest (band, grid, lines, weights) by the spec's own validation, its message prefixed
    with the file."""
    s.check_unknown(SPEC_KEYS)
    if s.has("description"):
        s.string("description")
    dofs = s.raw("dofs")
    if isinstance(dofs, str):
        dofs = [dofs]
    if not isinstance(dofs, list) or not dofs or not all(isinstance(d, str) for d in dofs):
        raise s.error("dofs", f"expected a non-empty list of DOF names ({', '.join(DOFS)}), got {dofs!r}")
    unknown = [d for d in dofs if d not in DOFS]
    if unknown:
        raise s.error("dofs", f"unknown DOF(s) {', '.join(unknown)} (use {', '.join(DOFS)})")
    dup = sorted({d for d in dofs if dofs.count(d) > 1})
    if dup:
        raise s.error("dofs", f"{', '.join(dup)} listed more than once")
    f_min, f_max = s.vector("band_hz", 2)
    spectrum = s.string("spectrum", choices=SPECTRA)
    weights = None
    if spectrum == "weighted":
        w = s.raw("weights")
        if not isinstance(w, list) or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in w):
            raise s.error("weights", f"expected a list of positive numbers, one per excited line, got {w!r}")
        weights = tuple(float(v) for v in w)
    elif s.has("weights"):
        raise s.error("weights", f"only for spectrum: weighted (spectrum is {spectrum})")
    # peaks: per-DOF overrides, else translation_peak_m for x y z and rotation_ratio * translation_peak_m for rotations
    overrides = {}
    if s.has("peak"):
        ps = s.section("peak")
        for k in ps.data:
            if k not in DOFS:
                raise ps.error(str(k), f"unknown DOF (use {', '.join(DOFS)})")
            if k not in dofs:
                raise ps.error(str(k), f"{k} is not among the excited dofs {dofs}")
            overrides[k] = ps.number(k, gt=0)
    tpk = s.number("translation_peak_m", None, gt=0) if s.has("translation_peak_m") else None
    ratio = s.number("rotation_ratio", None, gt=0) if s.has("rotation_ratio") else None
    peak = {}
    for d in dofs:
        if d in overrides:
            peak[d] = overrides[d]
        elif d in _TRANSLATIONS:
            if tpk is None:
                raise s.error("translation_peak_m", f"missing (required for the peak of {d}, or give peak.{d})")
            peak[d] = tpk
        else:
            if tpk is None or ratio is None:
                missing = "translation_peak_m" if tpk is None else "rotation_ratio"
                raise s.error(missing, f"missing (required for the peak of {d} = rotation_ratio x "
                                       f"translation_peak_m, or give peak.{d})")
            peak[d] = ratio * tpk
    for d, v in peak.items():
        top = LIMITS["translation_peak_m"] if d in _TRANSLATIONS else LIMITS["rotation_peak_rad"]
        if v > top:
            key = (f"peak.{d}" if d in overrides else
                   ("translation_peak_m" if d in _TRANSLATIONS else "rotation_ratio"))
            raise s.error(key, f"the peak of {d} ({v:g} {'m' if d in _TRANSLATIONS else 'rad'}) is above "
                               f"{top:g} {'m (the stroke is 0.475 m)' if d in _TRANSLATIONS else 'rad (90 deg)'}")
    resolution = s.number("resolution_hz", gt=0)
    sample_rate = s.number("sample_rate_hz", gt=0, le=LIMITS["sample_rate_hz"])
    periods = s.integer("periods", ge=1)
    realizations = s.integer("realizations", ge=1)
    ramp_s = s.number("ramp_s", 1.0, ge=0, le=LIMITS["ramp_s"])
    seed = s.integer("seed", 0, ge=0)
    for key, v in (("periods", periods), ("realizations", realizations)):
        if v > LIMITS[key]:
            raise s.error(key, f"expected at most {LIMITS[key]}, got {v}")
    if seed >= 2 ** 32:
        raise s.error("seed", f"expected below 2^32, got {seed}")
    n = periods * sample_rate / resolution + 2 * ramp_s * sample_rate
    if n > LIMITS["samples"]:
        raise s.error("resolution_hz", f"an experiment of {n:.3g} samples (periods x sample_rate_hz / resolution_hz "
                                       f"+ the ramps) is more than the {LIMITS['samples']:,} accepted")
    try:
        return MultisineSpec(
            dofs=tuple(dofs), f_min=f_min, f_max=f_max, resolution=resolution, sample_rate=sample_rate,
            periods=periods, realizations=realizations, ramp_s=ramp_s, spectrum=spectrum, weights=weights,
            peak=peak, seed=seed)
    except MultisineError as exc:
        raise MultisineError(f"{s.where}: {exc}") from exc


def load_spec(path, overrides: dict | None = None) -> MultisineSpec:
    """Read and validate a spec YAML; ``overrides`` (key -> value) replace its top-level keys first."""
    sec = load_yaml(path)
    if overrides:
        data = dict(sec.data)
        data.update(overrides)
        sec = Section(data, f"{path} (with command-line overrides {', '.join(sorted(overrides))})")
    return spec_from_section(sec)


# ------------------------------------------------------------------------------------------------ output
def _fmt_peak(dof: str, v: float) -> str:
    return f"{dof} {v * 1e3:.2f} mm" if dof in _TRANSLATIONS else f"{dof} {math.degrees(v):.2f} deg"


def _crest_table(design) -> str:
    s = design.spec
    head = f"{'exp':>4s} {'real':>4s} " + " ".join(f"{d:>15s}" for d in s.dofs)
    rows = ["crest factors over one period, displacement / acceleration (a single sine: 1.414):", head]
    for i in range(design.n_experiments):
        r, e = design.locate(i)
        rows.append(f"{i:4d} {r:4d} " + " ".join(
            f"{design.crest[r, e, j, 0]:7.3f}/{design.crest[r, e, j, 1]:<7.3f}" for j in range(design.n_u)))
    rows.append(f"{'worst':>9s} " + " ".join(
        f"{design.crest[:, :, j, 0].max():7.3f}/{design.crest[:, :, j, 1].max():<7.3f}" for j in range(design.n_u)))
    return "\n".join(rows)


def _check_table(checks, design) -> str:
    rows = [f"{'exp':>4s} {'result':6s} {'largest scale':>13s}  message"]
    for x in checks.experiments:
        sc = f"{x.scale:.3f}{'+' if x.capped else ' '}" if x.scale > 0 else "none "
        rows.append(f"{x.experiment:4d} {'pass' if x.passed else 'FAIL':6s} {sc:>13s}  {x.report.message()}")
    return "\n".join(rows)


def _optimiser_steps() -> int | None:
    try:
        params = inspect.signature(optimise_phases).parameters
        polish = 1 if params.get("polish") is not None and params["polish"].default else 0
        return len(params["p_schedule"].default) + polish  # the l_2p steps, then the minimax polish
    except Exception:  # the optimiser's signature is its own business
        return None


def _design(args, spec):
    steps = _optimiser_steps()
    total = spec.realizations * steps * args.starts if (steps and not args.no_optimise) else None
    bar = None
    if not args.quiet and not args.no_optimise:
        bar = tqdm(total=total, file=sys.stderr, desc="optimising phases", unit="step", dynamic_ncols=True)

    def progress(r, p, cf):
        if bar is not None:
            bar.set_postfix_str(f"realization {r + 1}/{spec.realizations}, p = {p}, worst crest factor {cf:.3f}")
            bar.update(1)

    try:
        return design_multisine(spec, optimise=not args.no_optimise, progress=progress, starts=args.starts)
    finally:
        if bar is not None:
            bar.close()


def _check(args, hexapod, design, datum, payload, table):
    bar = None
    if not args.quiet:
        bar = tqdm(total=design.n_experiments, file=sys.stderr, desc="safety check", unit="experiment",
                   dynamic_ncols=True)

    def progress(i, x):
        if bar is not None:
            bar.set_postfix_str(f"experiment {i}: {'pass' if x.passed else 'FAIL'}, scale {x.scale:.3f}")
            bar.update(1)

    try:
        return check_design(hexapod, design, datum, payload, table, progress=progress)
    finally:
        if bar is not None:
            bar.close()


def _design_cmd(args) -> int:
    overrides = {k: v for k, v in (
        ("dofs", args.dofs.split(",") if args.dofs else None), ("band_hz", args.band),
        ("resolution_hz", args.resolution), ("sample_rate_hz", args.sample_rate), ("periods", args.periods),
        ("realizations", args.realizations), ("ramp_s", args.ramp), ("spectrum", args.spectrum),
        ("translation_peak_m", args.translation_peak), ("rotation_ratio", args.rotation_ratio),
        ("seed", args.seed)) if v is not None}
    out = check_out_dir(args.out)
    spec = load_spec(args.spec, overrides)
    hexapod = load_hexapod(args.config)
    datum, payload = (0.0,) * 6, None
    if args.setup:
        setup = load_setup(args.setup)
        check_setup_matches(setup, hexapod, args.setup)
        datum, payload = tuple(float(v) for v in setup.motion_datum_in_platform), setup.payload
    table = None if args.no_clearance else table_for_hexapod(hexapod, progress=not args.quiet)

    s = spec
    n = s.periods * s.period_samples + 2 * s.ramp_samples
    print(f"hexapod-multisine: {s.realizations} realization(s) x {len(s.dofs)} experiment(s), DOFs "
          f"{' '.join(s.dofs)}; {s.spectrum}; band {s.f_min:g}-{s.f_max:g} Hz at {s.resolution:g} Hz; "
          f"N = {s.period_samples} samples at {s.sample_rate:g} Hz; {s.periods} periods + 2 x {s.ramp_s:g} s ramps "
          f"= {n} samples ({(n - 1) / s.sample_rate:.3f} s) per experiment; peaks "
          f"{', '.join(_fmt_peak(d, s.peak[d]) for d in s.dofs)}; seed {s.seed}")
    design = _design(args, spec)
    print(f"{'optimised' if design.optimised else 'random (not optimised)'} phases on {design.lines.size} lines "
          f"(k = {design.lines[0]} .. {design.lines[-1]}) in {design.seconds:.1f} s")
    print(_crest_table(design))

    checks = _check(args, hexapod, design, datum, payload, table)
    checks.setup = str(args.setup) if args.setup else None
    print(f"safety check about the datum {list(datum)} in platform, payload "
          f"{payload.mass if payload is not None else 0:g} kg, "
          f"{'with' if table is not None else 'WITHOUT'} the yoke clearance table (ramps included):")
    print(_check_table(checks, design))
    sc = checks.largest_scale
    if sc > 0:
        print(f"largest amplitude scale that passes for every experiment: {sc:.3f}{' or more' if checks.capped else ''}"
              f" (peaks {', '.join(_fmt_peak(d, sc * s.peak[d]) for d in s.dofs)})")
    else:
        print("no amplitude scale passes for every experiment")

    out.mkdir(parents=True, exist_ok=True)
    # trajectories of an earlier run must not lie next to a design they do not belong to
    stale = sorted(out.glob("experiment_[0-9]*.npz"))
    for p in stale:
        p.unlink()
    names = None
    if checks.passed:
        names = write_experiment_trajectories(design, out)
    extra = {"spec_file": str(args.spec), "hexapod_config": str(args.config) if args.config else None}
    write_design(out / "design.json", design, checks=checks, trajectories=names, extra=extra)
    (out / "safety_reports.json").write_text(json.dumps(
        [dict(experiment=x.experiment, largest_passing_scale=x.scale, scale_capped=x.capped,
              report=json.loads(x.report.to_json())) for x in checks.experiments], indent=1) + "\n")
    write_crest_factors_csv(design, out / "crest_factors.csv")
    plots = write_plots(design, out, checks)
    files = ["design.json", "safety_reports.json", "crest_factors.csv"] + [p.name for p in plots]
    if names:
        files += [trajectory_name(i) for i in sorted(names)]
    print(f"wrote in {out}: {', '.join(files)}" + (f" (removed {len(stale)} old experiment_*.npz)" if stale else ""))
    if not checks.passed:
        bad = checks.failed
        first = bad[0].report.message()
        first = first[len("REFUSED: "):] if first.startswith("REFUSED: ") else first
        print(f"hexapod-multisine: REFUSED: experiment(s) {', '.join(str(x.experiment) for x in bad)} of "
              f"{design.n_experiments} fail the safety check; no trajectory written (the design, the reports and "
              f"the plots are in {out}). Experiment {bad[0].experiment}: {first}", file=sys.stderr)
        if sc > 0:
            print(f"to pass, scale the peaks by at most {sc:.3f} (translation_peak_m / peak in {args.spec})",
                  file=sys.stderr)
        return 1
    print(f"accepted: all {design.n_experiments} experiments pass")
    return 0


def main(argv=None) -> int:
    ap = Parser(prog="hexapod-multisine", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("design", help="design, check and write a multisine campaign from a spec YAML")
    d.add_argument("spec", help="spec YAML (see config/multisine_*.yaml)")
    d.add_argument("--out", required=True, help="output directory")
    d.add_argument("--config", help="hexapod YAML (default: config/hexapod.yaml)")
    d.add_argument("--setup", help="set-up YAML (contract): motion datum and payload; default: datum at the "
                                   "platform origin, no payload")
    d.add_argument("--no-clearance", action="store_true", help="skip the yoke clearance table")
    d.add_argument("--no-optimise", action="store_true", help="random phases, no crest-factor optimisation")
    d.add_argument("--quiet", action="store_true", help="no progress bars")
    d.add_argument("--starts", type=whole(1, 100), default=1,
                   help="whole optimisations per realization from different random starts, the best kept "
                        "(default 1; the crest factor varies by a few hundredths between starts)")
    g = d.add_argument_group("overrides of the spec's keys")
    g.add_argument("--seed", type=whole(0, 2 ** 32 - 1))
    g.add_argument("--dofs", help="comma-separated, e.g. x,y")
    g.add_argument("--band", type=number(0, lo_open=True), nargs=2, metavar=("F_MIN", "F_MAX"), help="Hz")
    g.add_argument("--resolution", type=number(0, lo_open=True), help="Hz")
    g.add_argument("--sample-rate", type=number(0, LIMITS["sample_rate_hz"], lo_open=True), help="Hz")
    g.add_argument("--periods", type=whole(1, LIMITS["periods"]))
    g.add_argument("--realizations", type=whole(1, LIMITS["realizations"]))
    g.add_argument("--ramp", type=number(0, LIMITS["ramp_s"]), help="s")
    g.add_argument("--spectrum", choices=SPECTRA)
    g.add_argument("--translation-peak", type=number(0, LIMITS["translation_peak_m"], lo_open=True), help="m")
    g.add_argument("--rotation-ratio", type=number(0, LIMITS["rotation_ratio"], lo_open=True), help="rad per m")
    args = ap.parse_args(argv)
    if args.band is not None:
        args.band = list(args.band)
    return run("hexapod-multisine", _design_cmd, args, out=getattr(args, "out", None))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
