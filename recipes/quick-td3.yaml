# recipes/quick.yaml with TD3.
extends: quick.yaml
name: quick-td3
algorithm:
  name: td3
  batch_size: 100
