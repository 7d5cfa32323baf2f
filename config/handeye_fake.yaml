# The fake rig's camera and board placement (the truth of the synthetic camera, and a calibration that matches it):
# the camera 0.6 m from the platform's +x side at the platform's home height, looking back along -x; the board on
# that side of the platform, its x along +y of the base, y down, z into the platform [chosen]. T_A_in_B maps A's
# coordinates into B's (the pose of A in B). Write your own with the tracker's ~/save service.
T_cam_in_base: [[0.0, 0.0, -1.0, 0.65], [1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, -1.0092], [0.0, 0.0, 0.0, 1.0]]
T_board_in_platform: [[0.0, 0.0, -1.0, 0.05], [1.0, 0.0, 0.0, -0.135], [0.0, -1.0, 0.0, 0.105], [0.0, 0.0, 0.0, 1.0]]
method: fake rig geometry
