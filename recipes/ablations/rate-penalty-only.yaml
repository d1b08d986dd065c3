# best-sac.yaml with the action-rate penalty only (no CAPS terms).
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-rate-penalty-only
algorithm: {smoothness: {temporal: 0.0, spatial: 0.0}}
