# best-sac.yaml with potential-based shaping (gamma U' - U) instead of the paper's U - U'.
extends: ../best-sac.yaml
name: ablation-potential-shaping
env: {shaping: potential}
