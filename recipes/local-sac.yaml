# uavrl's SAC on local inputs: at flight time the policy reads what a flight computer
# with the goal and its own sensing has, the paper's observation (26 probe potentials of
# the paper's field, the goal and the nearest obstacle in the body frame, the map
# position and the range used) plus its previous action: nothing solved from the whole
# map. Whatever sees the whole map does so in training only, recorded as training help:
# - the reward (env.shaping: geodesic): progress along the shortest route round the
#   circles, D_t - D_{t+1} - R_0, instead of the paper's potential difference;
# - guidance (algorithm.guidance, uavrl/learning/guidance.py): each collected state is
#   labelled with the shortest-route pilot's action (it reads the whole map, replans
#   3 off its route, aims 12 along it, half its heading error a step) and
#   30 x |pi(s) - a_pilot|^2 joins the actor's loss (DAgger);
# - policy selection (training.select): every 5,000 timesteps of stage II the actor
#   flies 200 validation maps (never the test maps) and the run keeps the best one.
# From uavrl's own recipe too: CAPS terms and a 1.0 x |a_t - a_{t-1}| penalty, random
# maps in stage II (maps/random-four.yaml), SAC v2 with 64 x 64 networks, 8 UAVs a step,
# 0.25 updates per timestep of 512 transitions, 3-step critic targets.
# These were chosen on the selection family (validation, validation_emergent) only.
# Input class: local (34 inputs); training-only help: reward, teacher, selection.
name: local-sac
env:
  num_envs: 8
  attraction: paper               # the paper's field: the observation is local
  shaping: geodesic               # training only: the reward reads the shortest route
  action_rate_penalty: 1.0
  observe_previous_action: true   # the observation's 34th number: what the penalty charges against
algorithm:
  name: sac_v2
  lr: 1.0e-3
  batch_size: 512
  buffer_size: 100000
  learning_starts: 1000
  updates_per_step: 0.25
  n_steps: 3
  smoothness: {temporal: 1.0, spatial: 0.5}
  guidance: {weight: 30.0, teacher: pilot, lookahead: 12.0, gain: 0.5}
network:
  actor: [64, 64]
  critic: [64, 64]
curriculum:
  - {name: open, scenario: train_open, timesteps: 15000}
  - {name: random, scenario: maps/random-four.yaml, timesteps: 45000}
training:
  seed: 0
  log_every: 1000
  checkpoint_every: 10000
  select: {every: 5000, episodes: 200, modes: [deterministic, stochastic]}
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  mode: deterministic
  jitter_radius: 5
  jitter_heading_deg: 10
