# Parameters of the controller node (gravsnake_control/ros/controller_node.py; the numbers are
# gravsnake_control/core/settings.py's ControllerConfig), with their defaults. SI units, angles in
# rad. test/test_controller.py checks that the values are ControllerConfig's.
# `ros2 run gravsnake controller --ros-args --params-file controller.yaml`; the launch files
# give this file, then the launch arguments. Left out: use_sim_time (the launch files' mode)
# and start_type_description_service (rclpy's own). test/test_bringup.py checks that this
# file and the node's declarations agree.
/**:
  ros__parameters:
    # Robot description: a name in config/ (prototype, long_arm) or a YAML path. Read-only.
    robot_description: prototype
    # Scale factor of law (11)/(22): |sin tilt| <= 1/k bounds the tilt (1 .. 1e4).
    k: 12.0
    # Stiffness gain; the virtual spring is k1/k (> 0).
    k1: 1.2
    # Damping gain, s; the virtual damper is k2/k (> 0).
    k2: 0.2
    # Duration of the sigmoidal reference (21), s; 0 = step reference (law (11)).
    tf1: 0.0
    # Largest tilt setpoint, rad (1.5 deg); at most the servo's reach.
    tilt_limit: 0.026179938779914945
    # A move has arrived within this, rad (1 deg) ...
    position_tolerance: 0.017453292519943295
    # ... and below this speed, rad/s (0.5 deg/s) ...
    velocity_tolerance: 0.008726646259971648
    # ... for this long, s.
    settle_time: 0.3
    # At rest outside the tolerance this long: the move ends there (GOAL_TOLERANCE_VIOLATED), s.
    rest_time: 2.0
    # Longest move, s (0 = none).
    move_timeout: 120.0
    # joint_states older than this during a move: tilt 0, brakes on, goal aborted, s.
    joint_state_timeout: 0.05
    # Wait this long for /brakes/state to confirm, s.
    brake_timeout: 1.0
    # A released brake with no move running is engaged again after this long, s.
    release_timeout: 30.0
    # Rate at which the tilt returns to 0 after a move or a cancel, rad/s.
    tilt_return_rate: 0.05
    # Rate at which the tilt returns to 0 once /brakes/state confirms the arrived link locked
    # (every brake holds), rad/s.
    locked_return_rate: 0.5
    # Starts closer than this to a gravity-free direction begin with an escape phase, rad (5 deg).
    escape_angle: 0.08726646259971647
    # A locked joint moving more than this during a move has a slipping brake, rad (1 deg).
    slip_tolerance: 0.017453292519943295
    # Under a tilt of 0.3 of its limit or more the moving joint must leave its count before the
    # model gives it this many counts of travel (and 0.25 s): else its encoder is stuck or its
    # brake holds, and the move ends in the safe state.
    stall_counts: 10.0
    # A turn of the azimuth has arrived within this, rad (0.2 deg), below velocity_tolerance.
    azimuth_tolerance: 0.003490658503988659
    # Repeat rate of the commands when joint_states stop, Hz. Read-only.
    command_rate: 50.0
    # Every joint_states sample answered with all three commands (always under use_sim_time);
    # else what changed, and all three at command_rate. Read-only.
    answer_every_sample: false
    # Law of a move whose goal names none: paper (Roy and Asada's (11)/(22)), precise
    # (docs/precision.md) or fast (docs/fast.md).
    law: paper
    # Calibration file of `gravsnake identify` (docs/calibration.md): its A and alpha admit the
    # goals in place of the description's; "" = none.
    calibration: ""
    # Plan (the sequencer) / admit (the controller's worker) one typical move at start-up: the
    # first one imports scipy.ndimage and builds caches (0.3-0.7 s). Read-only.
    warm_up: true
