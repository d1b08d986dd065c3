# best-sac.yaml trained on the paper's fixed train II map instead of random maps.
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-fixed-map
curriculum:
  - {name: open, scenario: train_open, timesteps: 15000}
  - {name: obstacles, scenario: train_obstacles, timesteps: 45000}
