"""Benchmark of the crest-factor optimiser (Part B).

The paper's MIMO design: 40 lines over 0.4-2.35 Hz at 0.05 Hz, 6 DOFs, 6 experiments (one realization), a flat
displacement spectrum. Prints the crest factor of displacement and of acceleration of every one of the 36 signals
(6 experiments x 6 DOFs) for random phases, Schroeder phases (the same for every DOF, with the orthogonal DFT
structure) and the project's optimiser, side by side, evaluated on the design's 20,000-sample period, and the
optimiser's time.

Last line: ``worst_crest_factor=<number> seconds=<number>`` (the worst of the optimiser's 72 signals).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hexapod_ros.core.multisine import (MultisineSpec, excited_lines, experiment_phases, optimise_phases,
                                        random_phases, realization_crest_factors, relative_amplitudes,
                                        schroeder_phases)
from hexapod_ros.contract import DOFS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spectrum", default="flat_displacement")
    args = ap.parse_args(argv)
    spec = MultisineSpec(dofs=DOFS, spectrum=args.spectrum, peak={d: 0.005 for d in DOFS}, realizations=1,
                         seed=args.seed)
    lines = excited_lines(spec)
    amp = relative_amplitudes(spec, lines)
    n_u, F, N = 6, lines.size, spec.period_samples
    print(f"{F} lines {lines[0] * spec.f0:.2f}-{lines[-1] * spec.f0:.2f} Hz, {n_u} DOFs x {n_u} experiments, "
          f"{spec.spectrum}, evaluated on {N} samples a period")
    a0, b0 = random_phases(np.random.default_rng(args.seed), n_u, F)
    sch = np.tile(schroeder_phases(amp), (n_u, 1))
    t0 = time.perf_counter()
    a, b, info = optimise_phases(amp, lines, n_u, a0, b0,
                                 progress=lambda p, cf: print(f"  p={p!s:>7}: worst crest factor {cf:.3f} "
                                                              f"({time.perf_counter() - t0:.1f} s)", flush=True))
    seconds = time.perf_counter() - t0
    cases = {"random": experiment_phases(a0, b0), "schroeder": experiment_phases(sch, np.zeros_like(sch)),
             "optimised": experiment_phases(a, b)}
    cf = {name: realization_crest_factors(amp, lines, ph, N, spec.f0) for name, ph in cases.items()}
    print(f"{'exp':>3s} {'dof':>5s} | {'random d':>9s} {'a':>6s} | {'Schroeder d':>11s} {'a':>6s} | "
          f"{'optimised d':>11s} {'a':>6s}")
    for e in range(n_u):
        for i, d in enumerate(DOFS):
            r, s, o = (cf[k][e, i] for k in ("random", "schroeder", "optimised"))
            print(f"{e:3d} {d:>5s} | {r[0]:9.3f} {r[1]:6.3f} | {s[0]:11.3f} {s[1]:6.3f} | {o[0]:11.3f} {o[1]:6.3f}")
    for name, c in cf.items():
        print(f"{name:>10s}: displacement worst {c[..., 0].max():.3f} (median {np.median(c[..., 0]):.3f}), "
              f"acceleration worst {c[..., 1].max():.3f} (median {np.median(c[..., 1]):.3f})")
    print(f"optimiser: {seconds:.1f} s; worst after each p: "
          + ", ".join(f"{p}: {w:.3f}" for p, w in info["history"]))
    print(f"worst_crest_factor={cf['optimised'].max():.3f} seconds={seconds:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
