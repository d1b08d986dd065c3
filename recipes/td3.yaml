# The paper's TD3 (Table 1): lr 1e-3, batch 100, 3 x 512 networks.
# Input class: local (33 inputs); training-only help: none.
extends: sac.yaml
name: td3
algorithm:
  name: td3
  lr: 1.0e-3
  batch_size: 100
  td3: {policy_delay: 2, policy_noise: 0.2, noise_clip: 0.5, exploration_noise: 0.1}
