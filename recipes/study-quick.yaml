# A small study for 2 CPU cores: the quick recipe with each algorithm (local), 2 seeds.
name: quick
algorithms:
  SAC: quick.yaml
  PPO: quick-ppo.yaml
  TD3: quick-td3.yaml
seeds: [0, 1]
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  modes: [deterministic, stochastic]
  jitter: {radius: 5, heading_deg: 10}
  planning_trajectories: 3
yardsticks: true
tracking:
  experiment: uavrl-studies
