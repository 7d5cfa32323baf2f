"""A designed multisine campaign (paper, "System Identification"): :class:`Design` (amplitudes, phases and crest
factors of every experiment), :func:`design_multisine` and the setpoint trajectory of one experiment with its
ramps (:func:`experiment_signal`)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.contract import DOFS
from hexapod_ros.core.motion import minimum_jerk
from hexapod_ros.core.multisine.optimise import optimise_phases
from hexapod_ros.core.multisine.signals import experiment_phases, multisine, random_phases, realization_crest_factors
from hexapod_ros.core.multisine.spec import MultisineError, MultisineSpec, excited_lines, relative_amplitudes

__all__ = ["Design", "design_multisine", "smoothstep", "experiment_signal", "SEGMENT_RAMP_IN", "SEGMENT_EXCITATION",
           "SEGMENT_RAMP_OUT"]

SEGMENT_RAMP_IN, SEGMENT_EXCITATION, SEGMENT_RAMP_OUT = 0, 1, 2


@dataclass
class Design:
    """A designed campaign: M realizations x n_u experiments, each exciting every DOF of ``spec.dofs``.

    ``amplitudes`` (n_u, F): displacement amplitude of each DOF at each excited line (m or rad), scaled so that each
    DOF's largest displacement over its experiments is ``spec.peak``. ``phases`` (M, n_u, n_u, F): the phase of
    DOF i in experiment e of realization r at each line, ``phases[r, e, i]``. ``a``/``b`` (M, n_u, F) the free
    phases of the orthogonal structure. ``crest`` (M, n_u, n_u, 2): crest factors of displacement and acceleration
    of DOF i in experiment e (over one period at the design's sample rate). Experiments are numbered
    ``r * n_u + e`` in recording order.
    """

    spec: MultisineSpec
    lines: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray
    a: np.ndarray
    b: np.ndarray
    crest: np.ndarray
    history: list = field(default_factory=list)
    seconds: float = 0.0
    optimised: bool = True

    @property
    def n_u(self) -> int:
        return len(self.spec.dofs)

    @property
    def n_experiments(self) -> int:
        return self.spec.realizations * self.n_u

    def locate(self, experiment: int) -> tuple[int, int]:
        """(realization, experiment within it) of a campaign experiment index."""
        if not 0 <= experiment < self.n_experiments:
            raise MultisineError(f"experiment {experiment}: the design has experiments 0 .. {self.n_experiments - 1}")
        return divmod(experiment, self.n_u)

    def design_json(self, experiment: int) -> dict:
        """The contract's ``design_json`` of one experiment, with amplitudes, phases and crest factors added."""
        r, e = self.locate(experiment)
        s = self.spec
        return {
            "experiment": int(experiment), "realization": int(r), "sample_rate": float(s.sample_rate),
            "period_samples": int(s.period_samples), "periods": int(s.periods),
            "ramp_in_s": float(s.ramp_s), "ramp_out_s": float(s.ramp_s),
            "excited_lines": [int(k) for k in self.lines], "dofs": list(s.dofs),
            "experiment_in_realization": int(e), "spectrum": s.spectrum,
            "amplitudes": {d: self.amplitudes[i].tolist() for i, d in enumerate(s.dofs)},
            "phases": {d: self.phases[r, e, i].tolist() for i, d in enumerate(s.dofs)},
            "crest_factors": {d: {"displacement": float(self.crest[r, e, i, 0]),
                                  "acceleration": float(self.crest[r, e, i, 1])} for i, d in enumerate(s.dofs)},
        }


def design_multisine(spec: MultisineSpec, optimise: bool = True, progress=None, **options) -> Design:
    """Design the campaign of ``spec``: random orthogonal phases per realization (seeded), crest-factor optimised
    unless ``optimise`` is false, amplitudes scaled to the requested peaks. ``progress(r, p, cf)`` is called after
    each step of p; ``options`` go to :func:`optimise_phases`."""
    t0 = time.perf_counter()
    lines = excited_lines(spec)
    rel = relative_amplitudes(spec, lines)
    n_u, F, M, N = len(spec.dofs), lines.size, spec.realizations, spec.period_samples
    rng = np.random.default_rng(spec.seed)
    A, B, history = np.empty((M, n_u, F)), np.empty((M, n_u, F)), []
    for r in range(M):
        a0, b0 = random_phases(rng, n_u, F)
        if optimise:
            cb = None if progress is None else (lambda p, cf, r=r: progress(r, p, cf))
            A[r], B[r], info = optimise_phases(rel, lines, n_u, a0, b0, progress=cb, rng=rng, **options)
            history.append(info["history"])
        else:
            A[r], B[r] = a0, b0
    phases = np.stack([experiment_phases(A[r], B[r]) for r in range(M)])  # (M, e, i, F)
    crest = np.stack([realization_crest_factors(rel, lines, phases[r], N, spec.f0) for r in range(M)])
    unit_peak = np.abs(multisine(rel, phases, lines, N)).max(axis=-1).max(axis=(0, 1))  # per DOF, over (r, e)
    scale = np.array([spec.peak[d] for d in spec.dofs]) / unit_peak
    return Design(spec, lines, scale[:, None] * rel[None, :], phases, A, B, crest, history,
                  time.perf_counter() - t0, optimise)


# The ramps' envelope w(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: 0 to 1 with zero slope and curvature at both ends,
# the minimum-jerk time law of the point-to-point moves.
smoothstep = minimum_jerk


def experiment_signal(design: Design, experiment: int, with_ramps: bool = True):
    """The setpoint trajectory of one experiment: ``(t, poses, segment)``.

    ``t`` (n,) s from the first ramp-in sample; ``poses`` (n, 6) datum poses relative to home (zero in the DOFs not
    excited); ``segment`` (n,) int8: SEGMENT_RAMP_IN, SEGMENT_EXCITATION, SEGMENT_RAMP_OUT (the ramps are flagged
    so that the identification can drop them). The ramp-in holds ``ramp_s * sample_rate`` samples and starts at
    rest; sample 0 of period 0 follows it; the ramp-out holds as many and its last sample is at rest. Total
    ``periods * period_samples + 2 * ramp samples``.

    Each ramp is the multisine itself, continued before period 0 and after the last period, faded by the polynomial
    :func:`smoothstep` over the ramp: value, slope and curvature are continuous into and out of the multisine
    (C2), the motion starts and ends at rest, and it never exceeds the designed peak. (A polynomial matched to the
    multisine's value, slope and curvature overshoots: up to twice the peak on the paper's SISO design.)
    """
    r, e = design.locate(experiment)
    s = design.spec
    N, P, nr, fs = s.period_samples, s.periods, s.ramp_samples if with_ramps else 0, s.sample_rate
    one = multisine(design.amplitudes, design.phases[r, e], design.lines, N)  # (n_u, N)
    n = P * N + 2 * nr
    idx = (np.arange(n) - nr) % N  # the periodic continuation: sample index within the period
    env = np.ones(n)
    seg = np.full(n, SEGMENT_EXCITATION, dtype=np.int8)
    if nr:
        seg[:nr], seg[-nr:] = SEGMENT_RAMP_IN, SEGMENT_RAMP_OUT
        env[:nr] = smoothstep(np.arange(nr) / nr)  # w(0) = 0: the first sample is at rest
        env[-nr:] = smoothstep(1.0 - np.arange(1, nr + 1) / nr)  # ... and w(0) = 0 for the last
    poses = np.zeros((n, 6))
    for i, d in enumerate(s.dofs):
        poses[:, DOFS.index(d)] = env * one[i, idx]
    t = np.arange(n) / fs
    return t, poses, seg
