# A SAC run small enough for 2 CPU cores: through its curriculum in minutes.
# Input class: local (33 inputs); training-only help: none.
name: quick
env:
  num_envs: 8
algorithm:
  name: sac_v2
  lr: 1.0e-3
  batch_size: 256
  buffer_size: 100000
  learning_starts: 1000
  updates_per_step: 0.5
network:
  actor: [64, 64]
  critic: [64, 64]
curriculum:
  - {name: open, scenario: train_open, timesteps: 15000}
  - {name: obstacles, scenario: train_obstacles, timesteps: 35000}
training:
  seed: 0
  log_every: 1000
  checkpoint_every: 10000
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 100
  mode: deterministic
  jitter_radius: 5
  jitter_heading_deg: 10
