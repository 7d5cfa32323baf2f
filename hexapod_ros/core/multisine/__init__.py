"""Phase-optimised full random orthogonal multisines for 1 to 6 DOFs (paper, "System Identification", eqs. 10-11).

A design excites ``n_u`` DOFs over the same harmonic lines ``k`` of ``f0 = sample_rate / N`` in ``n_u``
experiments per realization (Pintelon and Schoukens 2012, the full random orthogonal multisine). Input ``i`` in
experiment ``e`` is

    u_ie(t) = s_i * sum_k A_k cos(2 pi k f0 t + phi_iek),    phi_iek = a_ik + b_ek + 2 pi i e / n_u,

so that at every line the n_u x n_u matrix of input spectra is ``U(k) = diag(s A_k e^{j a_ik}) T diag(e^{j b_ek})``
with ``T`` the n_u x n_u DFT matrix (a Hadamard matrix of order 6 does not exist): its columns are orthogonal for
any phases ``a`` and ``b``, which is what lets the frequency response matrix be recovered from the n_u experiments
as ``G(k) = Y(k) U(k)^-1``. The crest-factor optimisation moves only ``a`` and ``b`` and so keeps that
orthogonality exact.

The phases are optimised for the crest factors of displacement and acceleration together with the l_2p norm of
eq. 11 (Guillaume et al. 1991), summed over every signal of the realization, ``p`` raised step by step, with
analytical gradients (one FFT per signal) and scipy's L-BFGS-B. A minimax polish follows (sequential linear
programming on the active peaks): the l_2p norm balances every signal, the polish lowers the worst one.

- :mod:`~hexapod_ros.core.multisine.spec`: the specification and its lines;
- :mod:`~hexapod_ros.core.multisine.signals`: signals, crest factors and phases;
- :mod:`~hexapod_ros.core.multisine.optimise`: the crest-factor optimisation of eq. 11;
- :mod:`~hexapod_ros.core.multisine.design`: the designed campaign and one experiment's setpoints.
"""
from hexapod_ros.core.multisine.design import (SEGMENT_EXCITATION, SEGMENT_RAMP_IN, SEGMENT_RAMP_OUT, Design,
                                               design_multisine, experiment_signal, smoothstep)
from hexapod_ros.core.multisine.optimise import optimise_phases
from hexapod_ros.core.multisine.signals import (crest_factor, experiment_phases, multisine, random_phases,
                                                realization_crest_factors, schroeder_phases)
from hexapod_ros.core.multisine.spec import (SPECTRA, MultisineError, MultisineSpec, excited_lines,
                                             relative_amplitudes)

__all__ = ["MultisineError", "MultisineSpec", "excited_lines", "relative_amplitudes",
           "multisine", "crest_factor", "schroeder_phases", "random_phases", "experiment_phases",
           "optimise_phases", "realization_crest_factors", "Design", "design_multisine", "smoothstep",
           "experiment_signal", "SPECTRA", "SEGMENT_RAMP_IN", "SEGMENT_EXCITATION", "SEGMENT_RAMP_OUT"]
