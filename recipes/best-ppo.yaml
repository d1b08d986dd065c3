# recipes/best-sac.yaml with PPO. On-policy, so it sees each transition once: more
# timesteps (200,000) for about the wall clock of SAC's 60,000. Without the CAPS
# terms: with them, PPO's deterministic policy turned for the target after the first
# circle of test I and flew into the second (0% on both test maps, seed 0); without
# them, 100% on both (docs/results.md, probes). Without the action-rate penalty
# either: PPO's deterministic policy does not chatter on the geodesic field, and the
# penalty spreads each turn over many steps, so the route swings wider (probes on
# seeds 0 and 1: M_l 408.9 / 411.6 and 405.9 / 408.7 on test I / II against the
# study's 413.4 / 417.2 and 414.5 / 418.9 with it, deterministic M_a alike; the
# sampled policy turns far more, M_a 80-142; docs/results.md). The previous action
# stays observed, as probed.
extends: best-sac.yaml
name: best-ppo
env:
  action_rate_penalty: 0.0
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10}
  smoothness: {temporal: 0.0, spatial: 0.0}
curriculum:
  - {name: open, scenario: train_open, timesteps: 30000}
  - {name: random, scenario: maps/random-four.yaml, timesteps: 170000}
training:
  # best-sac.yaml's policy selection is not measured for PPO yet: the study's PPO cells
  # ran without it, and this recipe stays what they ran.
  select: {every: 0}
