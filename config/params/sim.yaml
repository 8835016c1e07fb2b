# Parameters of the sim node (gravsnake_sim/sim_node.py), with their defaults. SI units,
# angles in rad. `ros2 run gravsnake sim --ros-args --params-file sim.yaml`; the launch files
# give this file, then the launch arguments. Left out: use_sim_time (the sim makes /clock) and
# start_type_description_service (rclpy's own). test/test_bringup.py checks that this file and
# the node's declarations agree.
/**:
  ros__parameters:
    # Plant model: full (MuJoCo, the whole arm) or reduced (the paper's model (10)). Read-only.
    dynamics: full
    # Robot description: a name in config/ (prototype, long_arm) or a path to a YAML file. Read-only.
    robot_description: prototype
    # Physics time step, s (1e-4 .. 0.01). Read-only.
    physics_step: 0.001
    # Rate of /joint_states in simulated time, Hz (1 .. 2000). Read-only.
    joint_state_rate: 500.0
    # Rate of /clock in simulated time, Hz (1 .. 1000). Read-only.
    clock_rate: 100.0
    # Publish /clock (for nodes with use_sim_time). Read-only.
    publish_clock: true
    # Named configuration of the description to start in. Read-only.
    initial_configuration: folded
    # Passive joint angles to start at, rad; used instead of initial_configuration when it has
    # one entry per passive joint. Read-only.
    initial_positions: [0.0]
    # realtime (paced by the wall clock) or fast (deterministic lock-step with the controller). Read-only.
    mode: realtime
    # fast mode: wall-clock time to wait for the controller's answer before stepping on, s. Read-only.
    lockstep_timeout: 2.0
    # Seed of encoder noise and message loss (0 .. 2^31-1). Read-only.
    seed: 0
    # Fault injection, settable at run time; these values inject none.
    # Stop publishing /joint_states.
    fault_encoder_dropout: false
    # Joints whose brake does not release ([""]: none).
    fault_brake_fails_release: [""]
    # Joints whose brake does not engage ([""]: none).
    fault_brake_fails_engage: [""]
    # Reduced holding torque, "joint:scale" entries, e.g. "joint_3:0.05" ([""]: none).
    fault_holding_scale: [""]
    # Delay of /joint_states, s (0 .. 1).
    fault_joint_states_delay: 0.0
    # Fraction of /joint_states lost (0 .. 1).
    fault_joint_states_loss: 0.0
    # Encoder noise, standard deviation in encoder counts (0 .. 100).
    fault_encoder_noise: 0.0
    # Factor on the joints' Coulomb friction (0 .. 10).
    fault_friction_scale: 1.0
    # 'ros': the drive side of docs/interfaces.md on ROS topics; 'canopen': the plant behind
    # emulated CANopen devices (docs/hardware.md).
    interface: ros
    # canopen: python-can interface and channel of the emulated bus ('' = the description's).
    bus_interface: udp_multicast
    bus_channel: ""
    # canopen: the devices power up as homing earlier in this power cycle left them (the home
    # configuration's counts, one token), the arm since moved to the initial configuration.
    homed: false
    # canopen faults: frames lost (0 .. 1), a device whose heartbeat stops, 'device:0xCODE' an
    # EMCY, a joint whose valve sticks, 'device:n' counts lost, a device that restarts.
    fault_can_drop_rate: 0.0
    fault_heartbeat_stop: ""
    fault_emcy: ""
    fault_stuck_valve: ""
    fault_lost_counts: ""
    fault_reboot: ""
