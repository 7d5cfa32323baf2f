# hexapod-multisine spec: the paper's MIMO multisine (Table 1): all six DOFs, 5 mm translations, 0.4-2.35 Hz at
# 0.05 Hz, 1 kHz, 10 periods, 2 realizations of 6 orthogonal experiments = 12 experiments of 202 s [paper].
#   hexapod-multisine design config/multisine_mimo.yaml --setup config/setup_dry_cylinder.yaml --out out/mimo
description: MIMO multisine, all six DOFs (paper, Table 1)
dofs: [x, y, z, roll, pitch, yaw]
band_hz: [0.4, 2.35]              # [paper]
resolution_hz: 0.05               # [paper]
sample_rate_hz: 1000              # [paper]
periods: 10                       # [paper]
realizations: 2                   # [paper]
ramp_s: 1.0                       # [paper]
spectrum: flat_acceleration       # [chosen] as in multisine_siso_surge.yaml
translation_peak_m: 0.005         # [paper] 5 mm
# [chosen] 4 rad per m: 0.02 rad (1.15 deg) of rotation peak. For the dry cylinder (16.67 kg, about 0.62 kg m^2 in
# roll and pitch at its cg) this loads the ATI Omega 160's torque channels (400 N m range) about as much, relative to
# range, as the translations load its force channels (2500 N): m * 400 / (I * 2500) = 4.3. It is of the order of
# 1 / (radius of gyration, 0.19 m) = 5.2, and far inside the U-joint limits (the check passes with a wide margin).
rotation_ratio: 4.0
seed: 1
