# Desired azimuth of the whole arm (the azimuth drive), with its feed-forward terms.
# header.stamp: the joint_states stamp this setpoint answers (as TiltSetpoint's).
std_msgs/Header header
float64 position      # rad, positive counter-clockwise seen from above
float64 velocity      # rad/s
float64 acceleration  # rad/s^2
bool hold             # true: hold where it is (the fields above unused); the controller's
                      # setpoint until its first turn
