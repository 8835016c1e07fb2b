# Brakes of the passive joints: on /brakes/command what is wanted, on
# /brakes/state what the brakes actually do. One entry per passive joint.
std_msgs/Header header
string[] name     # joint names, e.g. joint_2
bool[] engaged    # true = locked (the fail-safe state)
