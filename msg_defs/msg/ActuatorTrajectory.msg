# A joint-space trajectory for the motion controller: actuator lengths sampled uniformly in time.
std_msgs/Header header      # stamp: when sample 0 is due; frame_id: base
string trajectory_id        # unique per plan
float64 sample_rate         # samples per second
string[] actuators          # actuator names, e.g. a1 .. a6
float64[] lengths           # row-major N x 6: actuator length (joint centre to joint centre), m
float64[] velocities        # row-major N x 6: actuator speed, m/s
string limits_digest        # sha256 of the limits configuration that checked this trajectory
uint32 first_sample         # chunked delivery: this message's first sample in the trajectory
uint32 total_samples        # samples of the whole trajectory; 0 = the whole trajectory is in this message
