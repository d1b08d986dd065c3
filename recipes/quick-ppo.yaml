# recipes/quick.yaml with PPO.
# Input class: local (33 inputs); training-only help: none.
extends: quick.yaml
name: quick-ppo
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10}
