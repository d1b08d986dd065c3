# The paper's PPO (Table 1): lr 3e-4, minibatch 64, no replay buffer, 3 x 512 networks.
# Input class: local (33 inputs); training-only help: none.
extends: sac.yaml
name: ppo
env:
  num_envs: 8
algorithm:
  name: ppo
  lr: 3.0e-4
  batch_size: 64
  ppo: {frames_per_batch: 2048, epochs: 10, clip_epsilon: 0.2, gae_lambda: 0.95, entropy_coef: 0.0}
