# recipes/best-sac.yaml with PPO. On-policy, so it sees each transition once: more
# timesteps (200,000) for about the wall clock of SAC's 60,000. Without the CAPS
# terms: with them, PPO's deterministic policy turned for the target after the first
# circle of test I and flew into the second (0% on both test maps, seed 0); without
# them, 100% on both (docs/results.md, probes). No action-rate penalty: with it every
# seed flew 2-6 longer routes. Without it and without policy selection, seed 4's last
# actor chattered (M_a 116.5 / 151.6; docs/results/best-ppo-no-rate-penalty/), so the
# run keeps, of the actors with the best validation success, the smoothest (training.select,
# every 20,480 timesteps of stage II: ten PPO batches).
extends: best-sac.yaml
name: best-ppo
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10}
  smoothness: {temporal: 0.0, spatial: 0.0}
  n_steps: 1   # PPO's advantage is GAE's; best-sac.yaml's n-step targets are off-policy
  guidance: {weight: 0.0}   # best-sac.yaml's guidance: not yet measured over this recipe's seeds (the study's cells ran without it)
curriculum:
  - {name: open, scenario: train_open, timesteps: 30000}
  - {name: random, scenario: maps/random-four.yaml, timesteps: 170000}
env:
  action_rate_penalty: 0.0
training:
  select: {every: 20480, episodes: 200, modes: [deterministic]}
