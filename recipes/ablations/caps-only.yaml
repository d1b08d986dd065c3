# best-sac.yaml with the CAPS loss terms only (no action-rate penalty, the previous action not observed).
# Input class: map-wide (35 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-caps-only
env: {action_rate_penalty: 0.0, observe_previous_action: false}
