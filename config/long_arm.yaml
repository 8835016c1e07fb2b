# A 6-link arm (tilt + 5 passive links), about 3 m deployed span, same conventions as
# prototype.yaml. It exists to prove the code is n-link; its numbers are a design study, not
# a measured machine. Nested aluminium C-channels (webs on -y, 3-5 mm walls), each passive
# link with a brake caliper/hub at its proximal joint and a bearing/encoder block at its
# distal joint; a 0.5 kg tool plate on link 6. Folded (alternating +-178 deg) every link
# lies inside link 1: 64 cm long, 23 x 18 cm cross-section, through the 45 x 23 cm porthole.
# Brakes hold at least 7x the largest gravity torque at 1.5 deg tilt (arm straight:
# 4.1, 2.3, 1.1, 0.45, 0.11 N m on joints 2..6).
#   python -m gravsnake_control.robot.model --check long_arm
name: long_arm
gravity: 9.80665
servo:
  # A 3 m arm of 21.6 kg puts up to 260 N m of gravity on the tilt axis (the prototype: 25 N m),
  # so the longer arm has a larger drive: 2.4 N m motor behind 200:1 gives 480 N m at the output.
  gear_ratio: 200.0
  motor_torque: 2.4
  motor_speed_rpm: 3000.0
  bandwidth: 30.0
  cmd_timeout: 0.1
  setpoint_horizon: 0.025    # s a setpoint's rate and acceleration are followed, then held
azimuth:
  # Turns the whole arm about the vertical axis through the base, every brake on; the larger
  # drive of the tilt (about 60 kg m^2 about the vertical when deployed).
  joint: azimuth
  limits: {lower_deg: -90.0, upper_deg: 90.0}
  max_speed: 0.3            # rad/s
  max_accel: 0.3            # rad/s^2 (test_full: the brakes hold its inertial torques)
  bandwidth: 10.0
  cmd_timeout: 0.1
  gear_ratio: 200.0
  motor_torque: 2.4
  motor_speed_rpm: 3000.0
encoder:
  pulses_per_rev: 1000
  decoding: 4
links:
  - name: link_1
    joint: joint_1
    dh: {a: 0.6, d: 0.0, alpha_deg: -90.0}
    mass: 6.7704
    com: [-0.3359, -0.0344, 0.0000]
    inertia: {ixx: 0.063465, iyy: 0.315101, izz: 0.310258, ixy: 0.002689, ixz: 0.000000, iyz: 0.000000}
    size: {length: 0.64, width: 0.22, height: 0.18}
    limits: {lower_deg: -5.0, upper_deg: 5.0}
    friction: {coulomb: 0.0, viscous: 0.0}
  - name: link_2
    joint: joint_2
    dh: {a: 0.55, d: 0.0, alpha: 0.0}
    mass: 4.2164
    com: [-0.2837, -0.0359, -0.0011]
    inertia: {ixx: 0.033403, iyy: 0.162752, izz: 0.161550, ixy: -0.001546, ixz: -0.001063, iyz: -0.000189}
    size: {length: 0.59, width: 0.196, height: 0.16}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    friction: {coulomb: 0.005, viscous: 0.003}   # placeholder
    brake: {holding_torque: 30.0, engage_delay: 0.03, release_delay: 0.05}
  - name: link_3
    joint: joint_3
    dh: {a: 0.5, d: 0.0, alpha: 0.0}
    mass: 3.5260
    com: [-0.2594, -0.0324, -0.0013]
    inertia: {ixx: 0.020640, iyy: 0.114280, izz: 0.113652, ixy: -0.001110, ixz: -0.000948, iyz: -0.000151}
    size: {length: 0.54, width: 0.172, height: 0.14}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    friction: {coulomb: 0.005, viscous: 0.003}   # placeholder
    brake: {holding_torque: 18.0, engage_delay: 0.03, release_delay: 0.05}
  - name: link_4
    joint: joint_4
    dh: {a: 0.48, d: 0.0, alpha: 0.0}
    mass: 3.0413
    com: [-0.2504, -0.0282, -0.0015]
    inertia: {ixx: 0.012607, iyy: 0.091065, izz: 0.090697, ixy: -0.000812, ixz: -0.000898, iyz: -0.000116}
    size: {length: 0.52, width: 0.148, height: 0.12}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    friction: {coulomb: 0.005, viscous: 0.003}   # placeholder
    brake: {holding_torque: 10.0, engage_delay: 0.03, release_delay: 0.05}
  - name: link_5
    joint: joint_5
    dh: {a: 0.45, d: 0.0, alpha: 0.0}
    mass: 2.1074
    com: [-0.2389, -0.0257, -0.0021]
    inertia: {ixx: 0.005443, iyy: 0.058293, izz: 0.058089, ixy: -0.000478, ixz: -0.000815, iyz: -0.000074}
    size: {length: 0.49, width: 0.124, height: 0.1}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    friction: {coulomb: 0.005, viscous: 0.003}   # placeholder
    brake: {holding_torque: 5.0, engage_delay: 0.03, release_delay: 0.05}
  - name: link_6
    joint: joint_6
    dh: {a: 0.42, d: 0.0, alpha: 0.0}
    mass: 1.9709
    com: [-0.2054, -0.0212, -0.0023]
    inertia: {ixx: 0.002811, iyy: 0.050485, izz: 0.050287, ixy: 0.000079, ixz: -0.000831, iyz: -0.000039}
    size: {length: 0.46, width: 0.1, height: 0.08}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    friction: {coulomb: 0.005, viscous: 0.003}   # placeholder
    brake: {holding_torque: 2.0, engage_delay: 0.03, release_delay: 0.05}

configurations:
  folded: {deg: [178.0, -178.0, 178.0, -178.0, 178.0], tolerance_deg: 4.0}   # a range: see prototype.yaml
  home: {deg: [178.0, -178.0, 178.0, -178.0, 178.0], stops: true}   # on the fold stops: homing
  straight: {deg: [0.0, 0.0, 0.0, 0.0, 0.0]}
  half_deployed: {deg: [30.0, 0.0, 0.0, 150.0, -170.0]}
  # zig-zag: each link 45 deg (in the law's angle) from its gravity-free directions, and reached
  # from the fold without crossing one (see docs/sequencer.md, "Out of the fold")
  working: {deg: [50.0, -95.0, 95.0, -95.0, 95.0]}
canopen:
  # As the prototype's (prototype.yaml, docs/hardware.md), with five encoders and 200:1 drives
  # (800 000 counts/rev at the output): SYNC at 400 Hz
  # keeps the 1 Mbit/s bus at 54.9 %.
  bitrate: 1000000
  sync_rate: 400.0
  channel: 239.74.163.3
  master_id: 127
  heartbeat: 0.02
  consumer_time: 0.1
  home: home
  devices:
    - {name: tilt_drive, node_id: 1, profile: 402, joint: joint_1, vendor_id: 0x47534E4B,
       product_code: 0x0402, revision: 0x00010000, counts_per_rev: 800000, homing_method: 37}
    - {name: azimuth_drive, node_id: 2, profile: 402, joint: azimuth, vendor_id: 0x47534E4B,
       product_code: 0x0402, revision: 0x00010000, counts_per_rev: 800000, homing_method: 37}
    - {name: io_module, node_id: 3, profile: 401, brakes: [joint_2, joint_3, joint_4, joint_5, joint_6],
       vendor_id: 0x47534E4B, product_code: 0x0401, revision: 0x00010000}
    - {name: encoder_2, node_id: 4, profile: 406, joint: joint_2, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
    - {name: encoder_3, node_id: 5, profile: 406, joint: joint_3, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
    - {name: encoder_4, node_id: 6, profile: 406, joint: joint_4, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
    - {name: encoder_5, node_id: 7, profile: 406, joint: joint_5, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
    - {name: encoder_6, node_id: 8, profile: 406, joint: joint_6, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
