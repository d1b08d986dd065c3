# uavrl's best recipes, every algorithm over 5 seeds: the study behind docs/results.md.
# All three are map-wide (their headers say so); the planners fly beside them on every
# seed's episodes (yardsticks). The median seed that --ship copies is chosen on the
# selection family (the default: validation, validation_emergent), never the test maps.
#   uavrl study recipes/study-best.yaml
#   uavrl report best --out docs/results --ship policies
name: best
algorithms:
  SAC: best-sac.yaml
  TD3: best-td3.yaml
  PPO: best-ppo.yaml
seeds: [0, 1, 2, 3, 4]
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 10000
  modes: [deterministic, stochastic]
  jitter: {radius: 5, heading_deg: 10}
  planning_trajectories: 5
  compile_planner: true
  generalisation: {maps: 100, episodes: 20}
yardsticks: true
tracking:
  experiment: uavrl-studies
