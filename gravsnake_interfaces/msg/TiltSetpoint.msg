# Desired tilt of link 1 (joint_1) for the servo, with the feed-forward terms
# the computed-torque drive needs (paper, Appendix A, law (23)).
# header.stamp: the joint_states stamp this setpoint answers (lock-step simulation
# relies on it); header.frame_id: unused.
std_msgs/Header header
float64 position      # rad
float64 velocity      # rad/s
float64 acceleration  # rad/s^2
