# How a goal or request ended: a code a program can branch on and a message a person can act on.
# Codes in the manner of control_msgs/FollowJointTrajectory, plus gravsnake's own.
int32 SUCCESSFUL = 0
int32 INVALID_GOAL = -1
int32 INVALID_JOINTS = -2
int32 GOAL_TOLERANCE_VIOLATED = -5
int32 NOT_CERTIFIED = -10
int32 TILT_LIMIT = -11
int32 BUSY = -12
int32 STALE_JOINT_STATES = -13
int32 CANCELED = -14
int32 TIMEOUT = -15
int32 BRAKE_FAULT = -16
int32 NOT_READY = -17
int32 NOT_SAFE = -18
int32 HARDWARE_FAULT = -19  # a device of the hardware reported a fault (EMCY, drive fault, heartbeat lost)
int32 INTERNAL_ERROR = -99

int32 code
string message
