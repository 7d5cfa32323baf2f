# A smaller synthetic camera for the fake graph (hexapod-run --fake --track): 1280 x 1024, f = 1300 px [chosen].
# The synthetic camera renders every frame; at 5 MP that takes 0.5 s and a core, which a real-time campaign on a
# 2-core machine cannot spare.
K: [[1300.0, 0.0, 639.5], [0.0, 1300.0, 511.5], [0.0, 0.0, 1.0]]
dist: [-0.1, 0.04, 0.0, 0.0, 0.0]
size: [1280, 1024]
