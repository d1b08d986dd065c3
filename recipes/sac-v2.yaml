# The modern SAC (Haarnoja et al. 2019): twin target Q nets, no V net, learned temperature.
# Input class: local (33 inputs); training-only help: none.
extends: sac.yaml
name: sac-v2
algorithm:
  name: sac_v2
