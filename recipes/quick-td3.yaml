# recipes/quick.yaml with TD3.
# Input class: local (33 inputs); training-only help: none.
extends: quick.yaml
name: quick-td3
algorithm:
  name: td3
  batch_size: 100
