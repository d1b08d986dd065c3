# recipes/best-sac.yaml with TD3 (batch 100, as the paper's Table 1).
extends: best-sac.yaml
name: best-td3
algorithm:
  name: td3
  batch_size: 100
