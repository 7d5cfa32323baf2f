#!/usr/bin/env python3
"""Check one verification result of ``scripts/run.sh`` against its truth and tolerance, from the files it wrote.

    verify.py STEP mass FILE --truth KG --tol KG [--rmse KG] [--dof x] [--input measured]
    verify.py STEP mass FILE --prediction --tol KG [--rmse KG] [--dof x]
    verify.py STEP delay FILE --truth S --tol S
    verify.py STEP finding FILE --effect NAME --param KEY[.SUB] --truth V --rel-tol R
    verify.py STEP corrected FILE --rel-tol R [--dof x]
    verify.py STEP tracking FILE [--max-mm MM] [--max-deg DEG] [--max-mm-after-lag MM] [--lag-ms MS --lag-tol MS]

``mass``: the mean over the lines of the diagonal total mass of DOF ``--dof`` in an ``identification.json``
(``total_mass[:, j, j]``), against ``--truth``, or with ``--prediction`` against the set-up's prediction (solid
plus capytaine's added mass) stored beside it in ``identification.npz`` (``prediction_total_mass`` interpolated to
the identified lines); ``--rmse`` bounds the RMSE over the lines too; ``--input`` requires the identification's
``input`` (commanded, measured or imu: the motion it used) to be that one. ``delay``: ``delay_s`` of an
identification.json. ``finding``: a finding of a ``diagnosis.json`` must be there (by ``effect``) with its parameter
within ``--rel-tol`` of ``--truth``. ``corrected``: the diagnosis's identification after its corrections
(``identification.after.errors.<dof>``) against its reference. ``tracking``: the RMSEs of a ``tracking.json``
and its lag behind the command.

Prints one line per check (``verify STEP: ... ok`` or ``MISSED``); exit status 0 when it is within tolerance, 1 when
it misses (the line names the step, the figure, the truth and the tolerance), 2 when the file is missing or is not
what it should be. Only numbers from the JSON/NPZ files are used, never printed text.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


class Unreadable(Exception):
    """A result file that is missing or does not hold what the check needs."""


def _load(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise Unreadable(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise Unreadable(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise Unreadable(f"{path}: expected a JSON object")
    return doc


def _get(doc, dotted: str, where: str):
    cur = doc
    for part in dotted.split("."):
        if isinstance(cur, dict) and part in cur:
            cur = cur[part]
        else:
            raise Unreadable(f"{where}: no {dotted}")
    return cur


def _number(v, what: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise Unreadable(f"{where}: {what} is not a finite number ({v!r})")
    return float(v)


def _diagonal_mass(doc: dict, dof: str, where: str) -> tuple[np.ndarray, np.ndarray]:
    j = DOFS.index(dof)
    try:
        m = np.array([row[j][j] for row in _get(doc, "total_mass", where)], dtype=float)
        f = np.array(_get(doc, "frequencies_hz", where), dtype=float)
    except (TypeError, IndexError, ValueError):
        raise Unreadable(f"{where}: total_mass has no {dof} diagonal") from None
    if m.size == 0 or m.size != f.size or not np.isfinite(m).all():
        raise Unreadable(f"{where}: total_mass[:, {dof}, {dof}] is empty or not finite")
    return f, m


def check_mass(a) -> tuple[bool, str]:
    path = Path(a.file)
    doc = _load(path)
    f, m = _diagonal_mass(doc, a.dof, str(path))
    if a.prediction:
        npz = path.with_name("identification.npz")
        try:
            with np.load(npz) as z:
                fp, mp = z["prediction_frequencies_hz"], z["prediction_total_mass"][:, DOFS.index(a.dof),
                                                                                    DOFS.index(a.dof)]
        except (OSError, KeyError, ValueError) as exc:
            raise Unreadable(f"{npz}: no prediction ({exc})") from None
        ref = np.interp(f, fp, mp)
        what = "prediction"
    else:
        ref = np.full(f.size, float(a.truth))
        what = "truth"
    mean, ref_mean = float(m.mean()), float(ref.mean())
    rmse = float(np.sqrt(np.mean((m - ref) ** 2)))
    ok = abs(mean - ref_mean) <= a.tol and (a.rmse is None or rmse <= a.rmse)
    used = ""
    if a.input is not None:
        used = f" from the {doc.get('input')!s} input"
        if doc.get("input") != a.input:
            ok, used = False, f" from the {doc.get('input')!s} input (expected {a.input})"
    text = (f"{a.dof} total mass mean {mean:.3f} kg over {m.size} lines, {what} {ref_mean:.3f} kg +- {a.tol:g} kg; "
            f"RMSE {rmse:.3f} kg" + (f" (at most {a.rmse:g})" if a.rmse is not None else "") + used)
    return ok, text


def check_delay(a) -> tuple[bool, str]:
    path = Path(a.file)
    d = _number(_get(_load(path), "delay_s", str(path)), "delay_s", str(path))
    return abs(d - a.truth) <= a.tol, f"delay {d * 1e3:.2f} ms, truth {a.truth * 1e3:.2f} +- {a.tol * 1e3:g} ms"


def check_finding(a) -> tuple[bool, str]:
    path = Path(a.file)
    doc = _load(path)
    findings = _get(doc, "findings", str(path))
    found = [x for x in findings if isinstance(x, dict) and x.get("effect") == a.effect]
    if not found:
        names = [x.get("effect") for x in findings if isinstance(x, dict)]
        return False, f"no {a.effect} finding (found: {', '.join(map(str, names)) or 'nothing'})"
    v = _number(_get(found[0].get("parameters", {}), a.param, f"{path}: {a.effect}.parameters"), a.param, str(path))
    ok = abs(v - a.truth) <= a.rel_tol * abs(a.truth)
    return ok, f"{a.effect} {a.param} = {v:.4g}, truth {a.truth:.4g} +- {100 * a.rel_tol:g} %"


def check_corrected(a) -> tuple[bool, str]:
    path = Path(a.file)
    e = _get(_load(path), f"identification.after.errors.{a.dof}", str(path))
    m = _number(e.get("total_mass_mean"), "total_mass_mean", str(path))
    r = _number(e.get("reference_mean"), "reference_mean", str(path))
    ok = abs(m - r) <= a.rel_tol * abs(r)
    return ok, f"corrected {a.dof} total mass mean {m:.3f} kg, reference {r:.3f} kg +- {100 * a.rel_tol:g} %"


def check_tracking(a) -> tuple[bool, str]:
    path = Path(a.file)
    doc = _load(path)
    n = doc.get("samples", 0)
    ok, parts = isinstance(n, int) and n > 0, []
    for key, bound, unit in (("rmse_translation_mm", a.max_mm, "mm"), ("rmse_rotation_deg", a.max_deg, "deg"),
                             ("rmse_translation_after_lag_mm", a.max_mm_after_lag, "mm")):
        if bound is not None:
            v = _number(_get(doc, key, str(path)), key, str(path))
            ok &= v <= bound
            parts.append(f"{key} {v:.4f} {unit} (at most {bound:g})")
    if a.lag_ms is not None:
        lag = _number(_get(doc, "lag_ms", str(path)), "lag_ms", str(path))
        ok &= abs(lag - a.lag_ms) <= a.lag_tol
        parts.append(f"lag {lag:.1f} ms (truth {a.lag_ms:g} +- {a.lag_tol:g})")
    return ok, f"tracking {', '.join(parts)}, {n} poses"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="verify.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("step", help="the run.sh step, named in the output")
    sub = ap.add_subparsers(dest="check", required=True)
    m = sub.add_parser("mass")
    m.add_argument("file")
    g = m.add_mutually_exclusive_group(required=True)
    g.add_argument("--truth", type=float)
    g.add_argument("--prediction", action="store_true")
    m.add_argument("--tol", type=float, required=True)
    m.add_argument("--rmse", type=float)
    m.add_argument("--dof", choices=DOFS, default="x")
    m.add_argument("--input", choices=("commanded", "measured", "imu"))
    m.set_defaults(func=check_mass)
    d = sub.add_parser("delay")
    d.add_argument("file")
    d.add_argument("--truth", type=float, required=True)
    d.add_argument("--tol", type=float, required=True)
    d.set_defaults(func=check_delay)
    f = sub.add_parser("finding")
    f.add_argument("file")
    f.add_argument("--effect", required=True)
    f.add_argument("--param", required=True)
    f.add_argument("--truth", type=float, required=True)
    f.add_argument("--rel-tol", type=float, required=True)
    f.set_defaults(func=check_finding)
    c = sub.add_parser("corrected")
    c.add_argument("file")
    c.add_argument("--rel-tol", type=float, required=True)
    c.add_argument("--dof", choices=DOFS, default="x")
    c.set_defaults(func=check_corrected)
    t = sub.add_parser("tracking")
    t.add_argument("file")
    t.add_argument("--max-mm", type=float)
    t.add_argument("--max-deg", type=float)
    t.add_argument("--max-mm-after-lag", type=float)
    t.add_argument("--lag-ms", type=float)
    t.add_argument("--lag-tol", type=float, default=5.0)
    t.set_defaults(func=check_tracking)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        ok, text = a.func(a)
    except Unreadable as exc:
        print(f"verify {a.step}: MISSED: {exc}", file=sys.stderr)
        return 2
    if ok:
        print(f"   verify {a.step}: {text}: ok")
        return 0
    print(f"verify {a.step}: MISSED: {text}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
