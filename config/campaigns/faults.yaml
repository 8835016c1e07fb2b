# The plant-level faults of docs/faults.md (and the sensor faults a plant can have), each injected
# into experiment 1 (joint_2 35 -> 50 deg, joint_3 locked at 30 deg), the fast law at 100 Hz on the
# full dynamics. Times are from the move's first sample. Every run must end in the safe state: tilt
# within an encoder count of 0 and every brake engaged. (A node killed or restarted is a process
# fault: test/test_faults.py.)
name: faults
description: prototype
dynamics: full
seeds: [1]
moves:
  list:
    - {joint: joint_2, start_deg: [35, 30], target_deg: 50}
laws:
  fast: {rates_hz: [100], plant: perturbed}
plant:
  mass: 0.10
  com_m: 0.01
  friction_scale: 1.0
  encoder_noise_counts: 0.2
controller:
  tilt_limit_deg: 1.5
  position_tolerance_deg: 0.1
  timeout_s: 20
faults:
  - {name: 1 encoder dropout, kind: samples_withheld, at_s: 0.6}
  - {name: 4a brake fails to release, kind: brake_fails_release, joint: joint_2}
  - {name: 4b brake fails to engage, kind: brake_fails_engage, joint: joint_2, clears_after_s: 2.0}
  - {name: 4c brake slips, kind: brake_slips, joint: joint_3, holding_scale: 0.0}
  - {name: 5 10 % of joint_states lost, kind: samples_lost, fraction: 0.1}
  - {name: 5 joint_states delayed by 20 ms, kind: samples_delayed, delay_s: 0.02}
  - {name: encoder sticks, kind: encoder_sticks, at_s: 0.6}
  - {name: encoder loses 20 counts, kind: encoder_loses_counts, at_s: 0.6, counts: 20}
  - {name: encoder noise 2 counts, kind: sensor_noise, counts: 2.0}
  - {name: controller stops answering, kind: controller_stops, at_s: 0.6}
targets:
  all: {safe: true, until_safe_s: 12.0}
