# local-sac.yaml without the shortest-route pilot's labels (no guidance term in the actor's loss).
# Input class: local (34 inputs); training-only help: reward, selection.
extends: ../local-sac.yaml
name: local-no-teacher
algorithm: {guidance: {weight: 0.0}}
