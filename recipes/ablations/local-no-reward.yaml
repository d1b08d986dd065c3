# local-sac.yaml with the paper's reward (the potential difference of eqs. 23-24) instead of progress along the shortest route.
# Input class: local (34 inputs); training-only help: teacher, selection.
extends: ../local-sac.yaml
name: local-no-reward
env: {shaping: paper}
