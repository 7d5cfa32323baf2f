# The IIHR towing-tank hexapod (paper: "Physical Design and Electronics").
# Units: metres, kilograms, seconds, newtons; angles in degrees where the key says _deg.
# Values marked [paper] come from the paper; values marked [chosen] are the project's physically plausible choices
# where the paper gives no number, tuned so that `hexapod-plan workspace` reproduces Table 2 of the paper (the range
# of each DOF and which constraint limits it: X, Y, Z and Rz by actuator extension, Rx and Ry by U-joint angles).
hexapod:
  name: IIHR hexapod (6-UPU, inverted under the towing carriage)
  base:
    attachment_radius: 0.799     # [chosen] AB joint centres 1 mm inside the 1.6 m diameter base [paper]
    pair_center_deg: 0.0         # [chosen] a base pair straddles +x
    pair_separation_deg: 20.0    # [paper] attachment points spaced alternately 20 and 100 degrees
    joint_z: -0.060              # [chosen] AB U-joint centres 60 mm below the base plate (b_i minus the yoke height)
  platform:
    attachment_radius: 0.3872    # [chosen] CD joint centres 13 mm inside the 0.8 m diameter platform [paper]
    pair_separation_deg: 20.0    # [paper]
    joint_z: 0.0854              # [chosen] CD joint centres 60 mm above the 25.4 mm plate; origin on its lower face
    thickness: 0.0254            # [paper] 1 inch 6061 aluminium
    mass: 34.5                   # [chosen] a 0.8 m disc of 25.4 mm aluminium, plus U-joint yokes
    cg: [0.0, 0.0, 0.0127]
    inertia: [[1.40, 0.0, 0.0], [0.0, 1.40, 0.0], [0.0, 0.0, 2.76]]
  platform_home_z: -1.0092       # [chosen] platform origin 1.009 m below the base frame at home
  actuator:
    model: Tolomatic ERD20
    retracted_length: 0.7834     # [chosen] joint centre to joint centre, fully retracted (stroke + 308 mm)
    stroke: 0.475                # [paper]
    stroke_margin: 0.0256        # [chosen] kept free at each end: where the limit switches sit
    max_speed: 0.82              # [paper] m/s
    max_acceleration: 8.9        # [paper] m/s^2
    max_thrust: 2200.0           # [paper] N
    screw_lead: 0.010            # [chosen] m/rev: 10 mm ball screw (5,500 rpm gives 0.92 m/s > the rated 0.82)
    max_motor_rpm: 5500.0        # [paper] Kinco servo drive
    encoder_counts_per_rev: 10000  # [paper]
  ujoint:
    first_axis_angle_to_edge_deg: -20.0 # [paper] the first yoke sits at 20 degrees to the plate edge (the sign
                                        # [chosen] turns it towards the plate's centre for the first joint of a pair)
    base_max_angle_deg: [50.0, 50.0]      # [chosen] AB joint: largest angle about its [first, second] axis
    platform_max_angle_deg: [69.8, 45.35] # [chosen] CD joint: the same
  yoke:                          # [chosen] yokes milled from 2.5 inch (63.5 mm) rod [paper]; see core/clearance.py
    rod_diameter: 0.0635
  clearance:
    min_clearance: 0.002         # [chosen] smallest allowed distance between the two yokes of a U-joint
    table_step_deg: 0.1          # [paper] grid of the lookup table: 0 to 90 degrees in 0.1 degree steps
  trajectory:
    min_sample_rate: 100.0       # [chosen] Hz, slowest sample rate the controller's contour mode is fed at
    max_step: 0.010              # [chosen] m, largest actuator length change between two samples
    start_tolerance: 1.0e-6      # [chosen] m or rad: a trajectory must start where the platform is
