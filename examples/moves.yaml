# A pose sequence for `hexapod-plan move` or the planner node: minimum-jerk moves from home through each pose,
# stopping at each, as fast as the limits allow (move_time_s: 0). Poses of the motion datum relative to home.
units: {translation: mm, rotation: deg}
move_time_s: 0
poses:
  - [50, 0, 0, 0, 0, 0]
  - [0, 50, 0, 0, 0, 0]
  - [0, 0, 80, 0, 0, 0]
  - [0, 0, 0, 10, 0, 0]
  - [0, 0, 0, 0, -15, 0]
  - [0, 0, 0, 0, 0, 30]
  - [0, 0, 0, 0, 0, 0]
