# The paper's comparison study: SAC, PPO and TD3 through the curriculum (Table 1
# recipes: 3 x 512 networks, 200,000 timesteps in two stages), evaluated on test I and
# test II with 10,000 episodes per mode.
# Every recipe is local (the paper's field and observation). What differs from the
# paper, and why: 8 UAVs per env step at 0.125 updates per timestep (25,000 gradient
# steps per training, the paper's 200,000 at one UAV and one update per timestep),
# because one update of the 3 x 512 SAC takes about 70 ms on a 2-core CPU (`uavrl train
# recipes/sac.yaml` with a 4,000-timestep curriculum: 275 s for its 3,000 updates): the
# faithful form would be about 5 hours per SAC seed, this one about 40 minutes. PPO's
# updates are its own (epochs over each batch of 2,048). The median seed is chosen on
# the selection family (the default: validation, validation_emergent).
name: paper
algorithms:
  SAC: sac.yaml
  PPO: ppo.yaml
  TD3: td3.yaml
seeds: [0, 1, 2]
overrides: [env.num_envs=8, algorithm.updates_per_step=0.125]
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
