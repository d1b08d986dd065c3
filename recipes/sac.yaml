# The paper's SAC (Table 1): the 2018 form with a V network and its target,
# 3 x 512 networks, curriculum train I -> train II, 100,000 timesteps each.
# Input class: local (33 inputs); training-only help: none.
name: sac
env:
  num_envs: 1            # one UAV, as in the paper; raise it to collect faster
algorithm:
  name: sac
  lr: 3.0e-4
  gamma: 0.99
  batch_size: 256
  buffer_size: 1000000
  learning_starts: 1000
  updates_per_step: 1.0
  tau: 0.005
network:
  actor: [512, 512, 512]
  critic: [512, 512, 512]
curriculum:
  - {name: train_I, scenario: train_open, timesteps: 100000}
  - {name: train_II, scenario: train_obstacles, timesteps: 100000}
training:
  seed: 0
  device: cpu
  carry_buffer: false     # the paper migrates the parameters, not stage I's transitions
  checkpoint_every: 10000
  log_every: 1000
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  mode: deterministic
