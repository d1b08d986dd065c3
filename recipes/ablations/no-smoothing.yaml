# best-sac.yaml without any smoothing: the paper's reward and losses on the same maps.
# Input class: map-wide (35 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-no-smoothing
env: {action_rate_penalty: 0.0, observe_previous_action: false}
algorithm: {smoothness: {temporal: 0.0, spatial: 0.0}}
