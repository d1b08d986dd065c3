# What each training-time help of local-sac.yaml buys: each removed in turn (and one
# added: the critics reading the route preview), 3 seeds each, judged on the selection
# family and reported on the test maps beside the planners (docs/results.md).
# Every cell is local: the policies fly on the paper's observation and their previous action.
#   uavrl study recipes/study-local-helps.yaml && uavrl report local-helps --out docs/results/local-helps
name: local-helps
algorithms:
  local-sac: local-sac.yaml
  no-reward: ablations/local-no-reward.yaml
  no-teacher: ablations/local-no-teacher.yaml
  no-selection: ablations/local-no-selection.yaml
  no-smoothing: ablations/local-no-smoothing.yaml
  critic-preview: ablations/local-critic-preview.yaml
seeds: [0, 1, 2]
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
