# bench/bench_campaign.py's campaign (docs/fast.md, docs/precision.md): seeded moves of joint_2 and
# joint_3 of the prototype over the workspace, full dynamics. The fast law runs on a plant that is
# not its description (masses x U[0.9, 1.1], centres of mass +-1 cm) at three joint_states rates;
# the paper's and the precise law on the nominal plant with the model's A and alpha off by +-10 %.
name: bench
description: prototype
dynamics: full
seeds: [2024, 7]
moves:
  count: 50                  # a seed
  joints: [joint_2, joint_3]  # alternately; the other passive joint locked within other_deg
  other_deg: [-120, 120]
  th_deg: [12, 80]           # start and target: |th| (law coordinate, mod 180) in this band
  step_deg: [3, 60]
  limit_deg: 175
laws:
  paper: {rates_hz: [500], plant: model_error}
  precise: {rates_hz: [500], plant: model_error}
  fast: {rates_hz: [500, 250, 100], plant: perturbed}
plant:
  mass: 0.10                 # each link's mass x U[1 - 0.1, 1 + 0.1] (the perturbed plant)
  com_m: 0.01                # its centre of mass moved U[-1, 1] cm per axis
  friction_scale: [0.0, 2.0]       # x the calibrated Coulomb friction
  encoder_noise_counts: [0.05, 0.3]
  model_error: [-0.1, 0.1]   # relative error of the controller's A and alpha (model_error plant)
controller:
  tilt_limit_deg: 1.5
  position_tolerance_deg: 0.1
  timeout_s: 60
  auto_k: true
targets:
  precise: {final_error_deg: 0.1, max_tilt_deg: 1.5}
  fast:
    final_error_deg: 0.1
    setpoint_within_limit: true
    tilt_over_limit_counts: 1
    ratio_median: {500: 1.1, 250: 1.2, 100: 1.3}
    ratio_max: {500: 1.3, 250: 1.5, 100: 2.0}
