"""Diagnosis: what the simulation gets wrong, why, and how much a better model gains (Part E). ROS-free.

The paper's identification under-predicted the added mass and over-predicted the damping; a debugging campaign
found a 41.1 ms trigger-to-motion delay, a residual phase lag and a gauge whose x and y sensitivity fell with the
axial load (paper, "Debugging Measures"). This package does that search on the data:

1. **Steady state** (:mod:`.steady_state`). A multisine experiment is exactly periodic after its ramp-in, so the
   measured wrench is averaged over its periods (:class:`PeriodData`) and compared with the twin's steady state for
   the recorded command (:func:`hexapod_ros.core.twin.simulate_period`). The scatter of the periods about their
   mean is the noise (as in the robust LPM, which estimates it the same way); it also splits the contract's
   residual exactly: ``||measured - simulated||^2 = P ||mean - simulated||^2 + sum_p ||period_p - mean||^2``.
2. **Candidate effects** (:data:`CATALOGUE`, :mod:`.catalogue`; one class per effect on the base
   :class:`Effect`, one module each), each a model extension with parameters that the twin already knows
   (:class:`hexapod_ros.core.twin.TwinModel`): the contract's ``time_delay``, ``servo_lag``, ``loadcell_gain``,
   ``loadcell_load_coupling`` and ``datum_offset``, and ``quadratic_drag``, ``loadcell_misalignment`` and
   ``trigger_jitter``. Each is fitted by least squares (:mod:`.fit`) on the band-limited mean periods (every excited
   line and its harmonics; the DC bin is left out, so tare offsets and drift do not bias the fit), weighted by the
   noise variance.
3. **Selection** (:mod:`.selection`), greedy and forward: every remaining candidate is fitted on top of the
   accepted ones; the one with the lowest Bayesian information criterion ``chi^2 + q ln n`` (q parameters, n
   residuals) is accepted if its drop of chi^2 passes ``q ln n`` and removes at least ``min_gain`` of the misfit
   beyond the noise (``chi^2 - n``) and the contract's residual by at least ``min_residual_gain`` (0.1 %: on
   nearly noise-free data a physically immaterial effect can be significant); then all accepted parameters are
   refitted jointly. Look-alikes: a delay and a first-order lag both bend the phase, but the lag also lowers the
   magnitude, so their chi^2 differ; a load-dependent sensitivity is named over a constant gain only when its
   load-dependent part is significant by itself (``2 ln n`` better than gains on fx and fy), i.e. when the axial
   load varied enough to tell them apart. Exact ties go to the earlier name in :data:`PREFERENCE`.
4. **Residual analysis** (:func:`analyse`, :mod:`.residuals`): per channel and line the ratio and phase of
   measured to simulated, the phase slope against frequency, coherence, energy at non-excited lines (nonlinear
   distortion), and the correlation of the residual with the datum's displacement, velocity, acceleration and the
   axial load.
5. **Corrections** (:mod:`.corrections`): what the accepted effects imply for the identification (the load-cell
   reading inverted, the centre of gravity moved, the delays and the lag as options of ``identify``).

Everything is numpy/scipy on arrays.
"""
from hexapod_ros.contract import WRENCH_CHANNELS as CHANNELS
from hexapod_ros.core.effects.base import Effect, Term, model_of
from hexapod_ros.core.effects.catalogue import (CATALOGUE, PREFERENCE, effects_to_model, jitter_effect,
                                                model_effects_dict)
from hexapod_ros.core.effects.corrections import (correct_wrench, corrected_inputs, corrected_setup,
                                                  identify_options, inverse_read)
from hexapod_ros.core.effects.fit import fit, screen
from hexapod_ros.core.effects.residuals import analyse, line_ratio, phase_slope
from hexapod_ros.core.effects.selection import Diagnosis, Finding, diagnose, evidence
from hexapod_ros.core.effects.steady_state import (PeriodData, chi2, chi2_terms, fit_points, period_data,
                                                   residual_rel, simulate_data)

__all__ = ["simulate_data", "line_ratio", "PeriodData", "period_data", "Effect", "CATALOGUE", "PREFERENCE",
           "Finding", "Diagnosis", "diagnose", "residual_rel", "analyse", "effects_to_model", "model_effects_dict",
           "CHANNELS", "fit_points", "chi2", "chi2_terms", "jitter_effect", "phase_slope", "evidence", "Term",
           "model_of", "fit", "screen", "inverse_read", "correct_wrench", "corrected_setup", "identify_options",
           "corrected_inputs"]
