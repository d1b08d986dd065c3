# local-sac.yaml without CAPS and without the action-rate penalty (and so without the previous action observed).
# Input class: local (33 inputs); training-only help: reward, teacher, selection.
extends: ../local-sac.yaml
name: local-no-smoothing
env: {action_rate_penalty: 0.0, observe_previous_action: false}
algorithm: {smoothness: {temporal: 0.0, spatial: 0.0}}
