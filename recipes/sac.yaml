# The paper's SAC (Table 1): the 2018 form with a V network and its target,
# 3 x 512 networks, curriculum train I -> train II, 100,000 timesteps each.
# Input class: local (33 inputs); training-only help: none.
name: sac
env:
  num_envs: 1            # one UAV, as in the paper; raise it to collect faster
  # the paper's world and field (paper-spec: eqs. 12-24, the 15 degree turn, 800 steps)
  world: {step_length: 1.0, turn_limit_deg: 15.0, max_steps: 800, arrival_reward: 100.0, failure_reward: -100.0}
  apf: {k_att: 2.0, alpha_rep: 0.2, beta_rep: 0.24, rho0: 15.0, k_rep: 1.0, attractive: improved,
        repulsive: improved, walls: true}
  reward_baseline: 0.5   # R_0
algorithm:
  name: sac
  lr: 3.0e-4
  gamma: 0.99
  batch_size: 256
  buffer_size: 1000000
  learning_starts: 1000
  updates_per_step: 1.0
  tau: 0.005
  # the temperature learned from 1.0 towards -dim(a) at algorithm.lr (the paper gives none)
  sac: {alpha: auto, target_entropy: null, alpha_lr: null}
network:
  actor: [512, 512, 512]
  critic: [512, 512, 512]
  activation: relu
curriculum:
  - {name: train_I, scenario: train_open, timesteps: 100000}
  - {name: train_II, scenario: train_obstacles, timesteps: 100000}
training:
  seed: 0
  device: cpu
  carry_buffer: false     # the paper migrates the parameters, not stage I's transitions
  checkpoint_every: 10000
  checkpoint_buffer: true # a stopped run resumes exactly (the faithful study's 5-hour cells)
  log_every: 1000
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  mode: deterministic
