# Search around the best SAC recipe (docs/scale.md): its learning rate, the update
# ratio, the smoothing weights and the network size, 30 trials of 2 seeds each,
# judged on the validation family with start jitter (success first, then smoothness);
# the test maps are for the final table only (uavrl tune refuses them without
# allow_test_objective: true).
#
#   uavrl tune recipes/tune/best-sac.yaml                       # one worker
#   uavrl tune recipes/tune/best-sac.yaml --workers 2           # two on this machine
#   uavrl tune recipes/tune/best-sac.yaml --storage postgresql://uavrl@db-host/optuna   # on each machine
#   uavrl train outputs/tune/best-sac/best.yaml                 # the best recipe, as it is
name: best-sac
recipe: ../best-sac.yaml
trials: 30
seeds: [0, 1]
space:
  algorithm.lr: {log_uniform: [3.0e-4, 3.0e-3]}
  algorithm.updates_per_step: {choice: [0.25, 0.5, 1.0]}
  algorithm.smoothness.temporal: {uniform: [0.0, 2.0]}
  algorithm.smoothness.spatial: {uniform: [0.0, 1.0]}
  env.action_rate_penalty: {uniform: [0.0, 2.0]}
  network.actor: {choice: [[64, 64], [128, 128], [256, 256]]}
start:  # the shipped recipe itself, so the search starts from where we are
  - {algorithm.lr: 1.0e-3, algorithm.updates_per_step: 0.5, algorithm.smoothness.temporal: 1.0,
     algorithm.smoothness.spatial: 0.5, env.action_rate_penalty: 1.0, network.actor: [64, 64]}
objective:
  scenarios: [validation, validation_emergent]
  episodes: 200
  mode: deterministic
  jitter: {radius: 5, heading_deg: 10}
  # Success dominates; among policies that all succeed, the smoother (M_a, sum |a|) wins.
  metrics: {success_rate: 1.0, smoothness: -0.001}
  every: 15000
sampler: {name: tpe, seed: 0, startup_trials: 8}
pruner: {name: median, startup_trials: 4, warmup_steps: 15000}
tracking: {experiment: uavrl-tune}
