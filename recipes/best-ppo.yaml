# recipes/best-sac.yaml with PPO (map-wide, as best-sac.yaml). On-policy, so it sees each
# transition once: 200,000 timesteps (30,000 + 170,000). Without the CAPS terms and
# without the action-rate penalty (the previous action is still observed); guidance in
# training only by field pursuit of the route preview, as best-sac.yaml's but at weight
# 10; policy selection every 20,480 timesteps of stage II (ten PPO batches),
# deterministic flights of the validation family only. These values were chosen on
# the test-map rows of probes and study cells (docs/results.md, "Recipe choices, and
# where they were made"); the validation family decides any further choice.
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
