# local-sac.yaml keeping the last actor of the run (no validation flights choose it).
# Input class: local (34 inputs); training-only help: reward, teacher.
extends: ../local-sac.yaml
name: local-no-selection
training: {select: {every: 0}}
