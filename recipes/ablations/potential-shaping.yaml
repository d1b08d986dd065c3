# best-sac.yaml with potential-based shaping (gamma U' - U) instead of the paper's U - U'.
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
extends: ../best-sac.yaml
name: ablation-potential-shaping
env: {shaping: potential}
