algorithm:
  batch_size: 512
  buffer_size: 100000
  gamma: 0.99
  guidance:
    gain: 0.5
    line_of_sight: false
    lookahead: 6.0
    margin: 4.0
    replan_distance: 3.0
    teacher: preview
    veer_left: 0.0
    weight: 30.0
  imitation: 0.0
  learning_starts: 1000
  loss_function: l2
  lr: 0.001
  lr_end: null
  n_steps: 3
  name: sac_v2
  ppo:
    clip_epsilon: 0.2
    critic_coef: 0.5
    entropy_coef: 0.0
    epochs: 10
    frames_per_batch: 2048
    gae_lambda: 0.95
    max_grad_norm: 0.5
  sac:
    alpha: null
    alpha_init: null
    alpha_lr: null
    fixed_alpha: null
    target_entropy: null
  smoothness:
    magnitude: 0.0
    power: 1.0
    spatial: 0.5
    spatial_sigma: 0.05
    temporal: 1.0
  tau: 0.005
  td3:
    exploration_noise: 0.1
    noise_clip: 0.5
    policy_delay: 2
    policy_noise: 0.2
    preactivation_l2: 0.0
  updates_per_step: 0.25
curriculum:
- demonstrations: 0
  expert_margin: 4.0
  name: open
  scenario: train_open
  timesteps: 15000
- demonstrations: 0
  expert_margin: 4.0
  name: random
  scenario: recipes/maps/random-four.yaml
  timesteps: 45000
env:
  action_rate_penalty: 1.0
  action_rate_power: 1.0
  apf:
    alpha_rep: 0.2
    attractive: improved
    beta_rep: 0.24
    classic_min_distance: 0.001
    k_att: 2.0
    k_rep: 1.0
    repulsive: improved
    rho0: 15.0
    walls: true
  attraction: geodesic
  compile_probes: false
  geodesic_margin: 5.0
  geodesic_solver: stencil
  num_envs: 8
  observe_previous_action: true
  probe_spacing: null
  reward_baseline: 0.5
  route_preview: 24.0
  shaping: paper
  turn_penalty: 0.0
  world:
    arrival_reward: 100.0
    failure_reward: -100.0
    max_steps: 800
    step_length: 1.0
    turn_limit_deg: 15.0
evaluation:
  episodes: 1000
  jitter_heading_deg: 10.0
  jitter_radius: 5.0
  mode: deterministic
  scenarios: []
name: best-sac
network:
  activation: relu
  actor:
  - 64
  - 64
  critic:
  - 64
  - 64
tracking:
  drain_timeout: 30.0
  enabled: true
  experiment: uavrl-studies
  run_name: SAC-seed4
  tracking_uri: sqlite:///runs/study-store/mlflow.db
training:
  carry_buffer: true
  checkpoint_artifacts: true
  checkpoint_buffer: true
  checkpoint_every: 10000
  compile: false
  device: cpu
  log_every: 1000
  output_dir: outputs/studies/best/runs
  precision: float32
  progress: true
  seed: 4
  select:
    emergent: 0.0
    episodes: 200
    every: 5000
    jitter_heading_deg: 10.0
    jitter_radius: 5.0
    modes:
    - deterministic
    - stochastic
    prefer: smoothness
    tolerance: 0.0
