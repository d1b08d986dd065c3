# local-sac.yaml whose critics (not its policy) also read the route preview 24 down the geodesic field (asymmetric actor-critic).
# Input class: local (34 inputs); training-only help: reward, teacher, selection, critic.
extends: ../local-sac.yaml
name: local-critic-preview
env: {critic_preview: 24.0}
