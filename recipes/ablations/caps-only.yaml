# best-sac.yaml with the CAPS loss terms only (no action-rate penalty).
extends: ../best-sac.yaml
name: ablation-caps-only
env: {action_rate_penalty: 0.0}
