# hexapod-multisine spec: a "load test" for the diagnosis (Part E, the README's worked example). Surge and heave
# together, orthogonal (2 experiments per realization), so that the axial load through the cell swings by tens of
# newtons while fx carries a signal: a load-dependent gauge sensitivity (the paper's damaged gauge) is then told
# apart from a constant gain. [chosen] The paper found its gauge defect with empty-versus-full load tests; this
# varies the load within one bag instead.
#   hexapod-multisine design config/multisine_load_test.yaml --setup config/setup_wet_cylinder.yaml --out out/load_test
description: surge and heave load test (diagnosis)
dofs: [x, z]
band_hz: [1.0, 2.35]              # [chosen] the upper part of the paper's band: large accelerations
resolution_hz: 0.05               # [paper] a 20 s period
sample_rate_hz: 1000              # [paper]
periods: 4                        # [chosen] enough periods for the noise; the diagnosis averages them
realizations: 1                   # [chosen]
ramp_s: 1.0                       # [paper]
spectrum: flat_displacement       # [chosen] the acceleration (and the axial load) grows with f^2
translation_peak_m: 0.015         # [chosen] 15 mm
seed: 5
