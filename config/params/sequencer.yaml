# Parameters of the sequencer node (gravsnake_control/ros/sequencer_node.py), with their
# defaults. SI units, angles in rad. `ros2 run gravsnake sequencer --ros-args --params-file
# sequencer.yaml`; the launch files give this file, then the launch arguments. Left out:
# use_sim_time (the launch files' mode) and start_type_description_service (rclpy's own).
# test/test_bringup.py checks that this file and the node's declarations agree.
/**:
  ros__parameters:
    # Robot description: a name in config/ or a YAML path. Read-only.
    robot_description: prototype
    # k of step moves (law (11)), >= 1.
    k: 12.0
    # k1 of step moves, > 0.
    k1: 1.2
    # k2 of all moves, s, > 0.
    k2: 0.2
    # k of sigmoid moves (law (22)), >= 1.
    sigmoid_k: 5.0
    # k1 of sigmoid moves, > 0.
    sigmoid_k1: 1.0
    # Average speed of sigmoid moves, rad/s (5 deg/s; tf1 = distance / nominal_speed).
    nominal_speed: 0.08726646259971647
    # Largest tilt a planned move may ask for, rad (1.5 deg).
    tilt_limit: 0.026179938779914945
    # A link within this of its target is done (and skipped if it starts there), rad (1 deg).
    position_tolerance: 0.017453292519943295
    # SETTLE: speed under this, rad/s (0.5 deg/s) ...
    velocity_tolerance: 0.008726646259971648
    # SETTLE (a link not locked at the move's end): speed under velocity_tolerance for this long, s.
    settle_time: 0.3
    # VERIFY: the locked link's encoder stays in its count this long (and until the tilt is back
    # at 0), s.
    verify_time: 0.05
    # joint_states older than this are stale, s.
    joint_state_timeout: 0.1
    # Wait this long for a brake confirmation, s.
    brake_timeout: 1.0
    # Longest move of one link, s.
    move_timeout: 120.0
    # Moves of one link that stale joint_states ended, taken up again from where it locked.
    move_retries: 3
    # Wait this long for joint_states to come back before a retry, s.
    retry_wait: 5.0
    # The controller's law for the moves: fast (the default), paper, precise or "" (the controller's parameter).
    law: fast
    # Wait this long for the controller's actions to answer, s (wall clock).
    controller_timeout: 5.0
    # The wing box the arm works in: a name in config/wing_boxes/ or a YAML path; "" = none
    # (Deploy goals are then not checked against walls).
    wing_box: ""
    # Distance every link keeps from the box's walls and obstacles, m.
    wall_margin: 0.01
    # A goal sent before fresh joint_states and the brake state arrive (start-up) waits this
    # long for them, s (wall clock).
    ready_timeout: 15.0
    # A move whose feedback (10 Hz) stops this long while joint_states keep coming has lost
    # its controller, s.
    controller_silence: 1.0
    # Calibration file (as the controller's): its A and alpha plan the moves; Identify goals
    # with no output write to it; "" = none.
    calibration: ""
    # Keep reading /joint_states and /brakes/state this long after a goal (or start-up), s: the
    # next goal then starts without waiting for a new reader's discovery; 0 = unsubscribe at once.
    watch_linger: 60.0
    # Plan (the sequencer) / admit (the controller's worker) one typical move at start-up: the
    # first one imports scipy.ndimage and builds caches (0.3-0.7 s). Read-only.
    warm_up: true
