# best-sac.yaml without the previous action in the observation (the rate penalty kept).
# Input class: map-wide (35 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-rate-penalty-unobserved
env: {observe_previous_action: false}
