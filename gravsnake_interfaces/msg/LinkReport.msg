# What happened to one link during a deployment.
string joint
bool skipped          # already within tolerance: nothing moved
string phase          # the phase it ended in (DONE, or where it failed)
float64 target        # rad
float64 final_angle   # rad
float64 error         # final_angle - target, rad
float64 max_tilt      # largest |tilt| during its move, rad
float64 elapsed       # s
float64 move_time     # s, its move's first non-zero tilt setpoint to the lock command (NaN: none)
float64 minimum_time  # s, the bang-bang bound of its move (docs/fast.md; NaN: none)
# s, where elapsed goes (with move_time they add up to it; NaN: not reached)
float64 check_time    # the start to the release command: CHECK, planning, the controller's admission
float64 release_time  # the release command to the first tilt
float64 lock_time     # the lock command to /brakes/state confirming it
float64 settle_time   # the lock confirmed to the link at rest, the tilt back at 0
float64 verify_time   # VERIFY: the link's encoder in its count, the tilt at 0
uint32 retries        # moves taken up again after joint_states stopped (sequencer move_retries)
Outcome outcome
