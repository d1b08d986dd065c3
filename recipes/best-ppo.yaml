# recipes/best-sac.yaml with PPO: on-policy, so more timesteps for the same wall clock.
extends: best-sac.yaml
name: best-ppo
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10}
