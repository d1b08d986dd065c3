# best-sac.yaml with the previous action in the observation (34 numbers).
extends: ../best-sac.yaml
name: ablation-rate-penalty-observed
env: {observe_previous_action: true}
