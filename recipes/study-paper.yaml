# The paper's comparison study: SAC, PPO and TD3 through the curriculum (Table 1
# recipes), evaluated on test I and test II with 10,000 episodes per mode.
name: paper
algorithms:
  SAC: sac.yaml
  PPO: ppo.yaml
  TD3: td3.yaml
seeds: [0, 1, 2]
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 10000
  modes: [deterministic, stochastic]
  jitter: {radius: 5, heading_deg: 10}
  planning_trajectories: 5
  compile_planner: true
yardsticks: true
tracking:
  experiment: uavrl-studies
