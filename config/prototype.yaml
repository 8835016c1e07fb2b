# The 3-link prototype of Roy and Asada: the single source of truth for every model.
# SI units, radians (keys ending in _deg are degrees). Conventions: gravsnake_control/robot/description.py
# and docs/model.md (standard DH, frame i at the distal joint of link i, COM and inertia in
# frame i, inertia about the COM with URDF element signs).
#
# Geometry: nested aluminium C-channels (6061, 2700 kg/m^3), webs on the -y side of each
# link's frame, flanges top and bottom. Link 2 folds back into link 1 (joint_2 = +178 deg),
# link 3 into link 2 (joint_3 = -178 deg): folded, the arm is 44 cm long with a
# 16 x 12 cm cross-section, through the 45 x 23 cm porthole lengthwise. Deployed span 0.83 m.
# Mass properties = channel + hardware blocks (hubs, brake calipers, encoders, tool plate):
#   link 1: 0.44 m channel 160 x 120 x 4 mm (2.05 kg) + tilt-shaft hub 0.8 kg at the base
#           + joint-2 bearing block/encoder 0.5 kg at the tip.
#   link 2: 0.29 m channel 130 x 95 x 4 mm (1.09 kg) + joint-2 brake caliper/hub 0.54 kg
#           + joint-3 brake and valve 0.45 kg, both against the web (y = -56 mm).
#   link 3: 0.22 m channel 100 x 75 x 3 mm (0.48 kg) + joint-3 hub/encoder 0.3 kg
#           + tool mounting plate 0.35 kg.
# Calibrated (joint-2 hardware mass and offset) so that experiment 1 (joint_2 = 35 deg,
# joint_3 locked at 30 deg, link 2 free) gives the paper's A = 32.8 s^-2, alpha = -3.2 deg:
#   python -m gravsnake_control.robot.model --check prototype
name: prototype
gravity: 9.80665
servo:
  gear_ratio: 100.0         # harmonic drive
  motor_torque: 0.64        # N m rated -> 64 N m at the tilt shaft
  motor_speed_rpm: 3000.0   # rated -> 3.14 rad/s at the tilt shaft
  # lambda of (23)-(24), rad/s: the tilt error decays as (1 + lambda t) exp(-lambda t),
  # settling in ~5/lambda = 0.17 s, 20x faster than the closed passive loop near the target
  # (sqrt(A sin^2(thf) k1 / k) ~ 1.4 rad/s in experiment 1) so the cascade of Appendix A
  # behaves like the pseudo-input law; and slow enough that one encoder count of error
  # (1.6 mrad) asks only lambda^2 * 1.6e-3 * H11 ~ 2.6 N m of the 64 N m available.
  bandwidth: 30.0
  cmd_timeout: 0.1          # s without a setpoint -> the drive returns the tilt to 0
  setpoint_horizon: 0.025    # s a setpoint's rate and acceleration are followed, then held
azimuth:
  # The azimuth mechanism (paper Sec. V): the same drive as the tilt's, outside the wing box;
  # it turns the whole deployed arm about the vertical axis through the base, every brake on.
  joint: azimuth
  limits: {lower_deg: -90.0, upper_deg: 90.0}
  max_speed: 0.5            # rad/s
  # rad/s^2; the inertial torques of a turn on the engaged brakes stay under a third of their
  # holding torque (test_full checks a margin of 2)
  max_accel: 1.0
  bandwidth: 10.0           # rad/s, lambda of the drive's position loop
  cmd_timeout: 0.1          # s without a setpoint -> the drive stops at max_accel and holds
  gear_ratio: 100.0
  motor_torque: 0.64
  motor_speed_rpm: 3000.0
encoder:
  pulses_per_rev: 1000
  decoding: 4               # quadrature x4 -> 0.09 deg per count
links:
  - name: link_1
    joint: joint_1          # the tilt joint (servo, no brake)
    dh: {a: 0.40, d: 0.0, alpha_deg: -90.0}
    mass: 3.3529
    com: [-0.2122, -0.0255, 0.0]
    inertia: {ixx: 0.013156, iyy: 0.080889, izz: 0.080531, ixy: 0.000766, ixz: 0.0, iyz: 0.0}
    size: {length: 0.44, width: 0.16, height: 0.12}
    # mechanical stops; the deployment keeps |theta1| < 1.5 deg (law (11): |sin theta1| <= 1/k)
    limits: {lower_deg: -5.0, upper_deg: 5.0}
    friction: {coulomb: 0.0, viscous: 0.0}   # tilt friction is the servo's business
  - name: link_2
    joint: joint_2
    dh: {a: 0.25, d: 0.0, alpha: 0.0}
    mass: 2.0768
    com: [-0.1291, -0.0349, -0.0037]
    inertia: {ixx: 0.005054, iyy: 0.019006, izz: 0.019674, ixy: -0.000179, ixz: -0.000268, iyz: -0.000160}
    size: {length: 0.29, width: 0.13, height: 0.095}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    # Coulomb calibrated (tools/calibrate_friction.py, docs/calibration.md): with it, experiment 1
    # with the paper's law and gains ends 0.50 deg from the target on the full dynamics (paper:
    # 0.5 deg). Viscous not identified (small).
    friction: {coulomb: 0.003, viscous: 0.002}
    # largest gravity torque on this brake at 1.5 deg tilt (M g r sin 1.5 deg): 0.17 N m
    brake: {holding_torque: 3.0, engage_delay: 0.03, release_delay: 0.05}
  - name: link_3
    joint: joint_3
    dh: {a: 0.18, d: 0.0, alpha: 0.0}
    mass: 1.1294
    com: [-0.0856, -0.0168, 0.0013]
    inertia: {ixx: 0.001461, iyy: 0.005687, izz: 0.005780, ixy: 0.000016, ixz: 0.000104, iyz: 0.000005}
    size: {length: 0.22, width: 0.10, height: 0.075}
    limits: {lower_deg: -179.0, upper_deg: 179.0}
    # Coulomb: no experiment of the paper moves link 3, so it cannot be calibrated on its own;
    # joint_2's calibrated value scaled by the load on the bearing (link 3 carries about a third
    # of the mass joint_2 does).
    friction: {coulomb: 0.001, viscous: 0.001}
    # largest gravity torque on this brake at 1.5 deg tilt: 0.03 N m
    brake: {holding_torque: 1.5, engage_delay: 0.03, release_delay: 0.05}
configurations:
  # link 2 inside link 1, link 3 inside link 2. Folded is a range, not a point: near 180 deg the
  # field g sin(tilt) has almost no lever on the last link folded (sin th ~ 0.17) and Coulomb
  # friction holds it a few degrees short; any angle within the tolerance passes the porthole
  # (test_model checks the envelope at the edges).
  folded: {deg: [178.0, -178.0], tolerance_deg: 4.0}
  # folded onto the fold stops (link 2 on link 1's, link 3 on link 2's): the homing pose
  home: {deg: [178.0, -178.0], stops: true}
  experiment_1: {deg: [35.0, 30.0]}    # paper Fig. 8: link 2 35 -> 50 deg, link 3 locked at 30
  experiment_2: {deg: [10.0, 0.0]}     # paper Fig. 9: link 2 10 -> 70 deg, link 3 locked at 0
  # deployed along the span; both links well away from th = 0 and 90 deg (mod 180), where gravity
  # has no authority or the Lyapunov estimate of the domain of attraction shrinks to nothing
  working: {deg: [50.0, -80.0]}
canopen:
  # The arm's devices on one 1 Mbit/s CANopen bus (docs/hardware.md: wiring, objects, bus load).
  # The identities are the emulated bench's (config/canopen/*.eds); a real bench puts its
  # devices' own here. Counts per revolution of a drive are at the output shaft (1000-line
  # motor encoder x4, 100:1 harmonic drive).
  bitrate: 1000000
  sync_rate: 500.0          # Hz: one joint_states a SYNC; 49.7 % bus load (docs/hardware.md)
  channel: 239.74.163.2     # the emulated bench's udp_multicast group; can0 on a real bench
  master_id: 127
  heartbeat: 0.02           # s, every producer, the hardware node's included
  # s: a device that hears no heartbeat of the master for this long takes its error reaction
  # (drives quick-stop and hold, valves de-energise: every brake engages), as the sim's drive
  # does after servo.cmd_timeout
  consumer_time: 0.1
  home: home
  devices:
    - {name: tilt_drive, node_id: 1, profile: 402, joint: joint_1, vendor_id: 0x47534E4B,
       product_code: 0x0402, revision: 0x00010000, counts_per_rev: 400000, homing_method: 37}
    - {name: azimuth_drive, node_id: 2, profile: 402, joint: azimuth, vendor_id: 0x47534E4B,
       product_code: 0x0402, revision: 0x00010000, counts_per_rev: 400000, homing_method: 37}
    - {name: io_module, node_id: 3, profile: 401, brakes: [joint_2, joint_3], vendor_id: 0x47534E4B,
       product_code: 0x0401, revision: 0x00010000}
    - {name: encoder_2, node_id: 4, profile: 406, joint: joint_2, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000}
    - {name: encoder_3, node_id: 5, profile: 406, joint: joint_3, vendor_id: 0x47534E4B,
       product_code: 0x0406, revision: 0x00010000, counts_per_rev: 4000, direction: -1}
