# recipes/best-sac.yaml with PPO. On-policy, so it sees each transition once: more
# timesteps (200,000) for about the wall clock of SAC's 60,000. Without the CAPS
# terms: with them, PPO's deterministic policy turned for the target after the first
# circle of test I and flew into the second (0% on both test maps, seed 0); without
# them, 100% on both (docs/results.md, probes). No action-rate penalty: with it every
# seed flew 2-6 longer routes. Without it and without policy selection, seed 4's last
# actor chattered (M_a 116.5 / 151.6; docs/results/best-ppo-no-rate-penalty/), so the
# run keeps, of the actors with the best validation success, the smoothest (training.select,
# every 20,480 timesteps of stage II: ten PPO batches).
# Guidance as best-sac.yaml's (algorithm.guidance, gain 0.5; first by the shortest-route
# pilot, now by field pursuit of the preview): the study's PPO cells without it are
# kept as deleted runs and in docs/results/best-ppo-no-guidance/.
# With the pilot's labels (weight 3, aim 12, gain 0.5) the probe of seed 0 flew 396.5 /
# 397.4 and turned 15.3 / 19.5 (the study's seed 0 without guidance: 409.6 / 412.5,
# 16.6 / 20.5). The route preview and field pursuit's labels as best-sac.yaml's
# (env.route_preview 24, weight 10, teacher preview): a probe of seed 0 turned 10.7 /
# 13.2 on routes 396.9 / 398.1, sampled 100% on both maps; with the preview and the
# pilot's labels 11.8 / 15.1, sampled 94.7 / 88.0% (docs/results.md, "A teacher that
# reads the preview").
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
extends: best-sac.yaml
name: best-ppo
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10}
  smoothness: {temporal: 0.0, spatial: 0.0}
  n_steps: 1   # PPO's advantage is GAE's; best-sac.yaml's n-step targets are off-policy
  guidance: {weight: 10.0, teacher: preview, gain: 0.5}   # best-sac.yaml's until 1c6aa40 (it has 30 since; header)
curriculum:
  - {name: open, scenario: train_open, timesteps: 30000}
  - {name: random, scenario: maps/random-four.yaml, timesteps: 170000}
env:
  action_rate_penalty: 0.0
training:
  select: {every: 20480, episodes: 200, modes: [deterministic]}
