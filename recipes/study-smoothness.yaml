# What each part of best-sac.yaml buys: the smoothing methods and the random maps,
# each removed or swapped in turn, over 3 seeds (docs/results.md, "The study `smoothness`").
#   uavrl study recipes/study-smoothness.yaml && uavrl report smoothness --out docs/results/smoothness
name: smoothness
algorithms:
  best-sac: best-sac.yaml
  no-smoothing: ablations/no-smoothing.yaml
  caps-only: ablations/caps-only.yaml
  rate-penalty-only: ablations/rate-penalty-only.yaml
  rate-penalty-unobserved: ablations/rate-penalty-unobserved.yaml
  potential-shaping: ablations/potential-shaping.yaml
  fixed-map: ablations/fixed-map.yaml
seeds: [0, 1, 2]
# The overrides below pin each variant to best-sac.yaml as it was at the cells'
# commits (cfb2ec0 and before): no policy selection (training.select), the paper's
# field (env.attraction), no route preview, 1-step critic targets, no guidance, 0.5
# updates per timestep of 256. So every cell here is local (the paper's field and
# observation, plus the previous action where observed), with no training-only help,
# though the variant files alone are map-wide.
overrides: [training.select.every=0, env.attraction=paper, env.route_preview=0, algorithm.n_steps=1,
            algorithm.guidance.weight=0, algorithm.updates_per_step=0.5, algorithm.batch_size=256]
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  modes: [deterministic, stochastic]
  jitter: {radius: 5, heading_deg: 10}
  planning_trajectories: 1
  compile_planner: false
  generalisation: {maps: 100, episodes: 10}
yardsticks: false
tracking:
  experiment: uavrl-studies
