# hexapod-multisine spec: the paper's dry SISO multisine surge (Table 1, figures 8-10).
# Two realizations of ten 20 s periods over 0.4-2.35 Hz at 0.05 Hz (40 lines), 1 kHz, 1 s ramps, 10 mm peak:
# 2 experiments of 202 s each [paper]. Motions about the set-up's motion datum (give --setup, e.g.
# config/setup_dry_cylinder.yaml: the cylinder's centre of gravity).
#   hexapod-multisine design config/multisine_siso_surge.yaml --setup config/setup_dry_cylinder.yaml --out out/siso
description: dry SISO multisine surge (paper, Table 1)
dofs: [x]
band_hz: [0.4, 2.35]              # [paper]
resolution_hz: 0.05               # [paper] a 20 s period
sample_rate_hz: 1000              # [paper] the setpoint stream of the Galil controller
periods: 10                       # [paper]
realizations: 2                   # [paper] two experiments
ramp_s: 1.0                       # [paper] ramp-in and ramp-out
# [chosen] flat acceleration (displacement amplitude ~ 1/f^2): the paper designs the acceleration envelope so that it
# does not grow with f^2 (figure 9) and aims at a constant FRF uncertainty, i.e. a flat force spectrum on a mass.
spectrum: flat_acceleration
translation_peak_m: 0.010         # [paper] 10 mm
seed: 1
