algorithm:
  batch_size: 256
  buffer_size: 1000000
  gamma: 0.99
  guidance:
    gain: 1.0
    line_of_sight: false
    lookahead: 6.0
    margin: 4.0
    replan_distance: 3.0
    teacher: pilot
    veer_left: 0.0
    weight: 0.0
  imitation: 0.0
  learning_starts: 1000
  lr: 0.0003
  lr_end: null
  n_steps: 1
  name: sac
  ppo:
    clip_epsilon: 0.2
    entropy_coef: 0.0
    epochs: 10
    frames_per_batch: 2048
    gae_lambda: 0.95
  sac:
    alpha: auto
    alpha_lr: null
    target_entropy: null
  smoothness:
    magnitude: 0.0
    power: 1.0
    spatial: 0.0
    spatial_sigma: 0.05
    temporal: 0.0
  tau: 0.005
  td3:
    exploration_noise: 0.1
    noise_clip: 0.5
    policy_delay: 2
    policy_noise: 0.2
    preactivation_l2: 0.0
  updates_per_step: 1.0
curriculum:
- demonstrations: 0
  expert_margin: 4.0
  name: train_I
  scenario: train_open
  timesteps: 100000
- demonstrations: 0
  expert_margin: 4.0
  name: train_II
  scenario: train_obstacles
  timesteps: 100000
env:
  action_rate_penalty: 0.0
  action_rate_power: 1.0
  apf:
    alpha_rep: 0.2
    attractive: improved
    beta_rep: 0.24
    k_att: 2.0
    k_rep: 1.0
    repulsive: improved
    rho0: 15.0
    walls: true
  attraction: paper
  compile_probes: false
  geodesic_margin: 5.0
  geodesic_solver: stencil
  num_envs: 1
  observe_previous_action: false
  probe_spacing: null
  reward_baseline: 0.5
  route_preview: 0.0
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
  jitter_heading_deg: 0.0
  jitter_radius: 0.0
  mode: deterministic
  scenarios: []
name: sac
network:
  activation: relu
  actor:
  - 512
  - 512
  - 512
  critic:
  - 512
  - 512
  - 512
tracking:
  drain_timeout: 30.0
  enabled: true
  experiment: uavrl-studies
  run_name: SAC-seed0
  tracking_uri: sqlite:////work/main/runs/study-store/mlflow.db
training:
  carry_buffer: false
  checkpoint_buffer: true
  checkpoint_every: 10000
  compile: false
  device: cpu
  log_every: 1000
  output_dir: outputs/studies/paper-faithful/runs
  precision: float32
  progress: false
  seed: 0
  select:
    emergent: 0.0
    episodes: 200
    every: 0
    jitter_heading_deg: 10.0
    jitter_radius: 5.0
    modes:
    - deterministic
    prefer: smoothness
    tolerance: 0.0
