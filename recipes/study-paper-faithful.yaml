# The paper's comparison study as the paper ran it: the Table 1 recipes (`sac.yaml`, the
# 2018 SAC with a V network; `ppo.yaml`; `td3.yaml`: 3 x 512 networks, their learning
# rates, batches and buffers, gamma 0.99, 800 steps an episode), one UAV per env step,
# one gradient update per timestep for SAC and TD3 (200,000 each), PPO's own epochs over
# each batch of 2,048 timesteps, train I then train II with 100,000 timesteps each and
# the parameters carried over. Evaluated as the study `paper` is, on both test maps with
# 10,000 episodes per row, on the selection family (where the median seed is chosen)
# and beside the APF planner.
# Every recipe is local (the paper's field and observation, 33 inputs); training-only
# help: none.
# Cost: one update of the 3 x 512 SAC takes about 70 ms on a 2-core CPU, about 5 hours a
# SAC seed on one core; each cell checkpoints every 10,000 timesteps and a stopped study
# resumes from there (`bash scripts/studies.sh`, or `uavrl study` on this file).
name: paper-faithful
algorithms:
  PPO: ppo.yaml
  SAC: sac.yaml
  TD3: td3.yaml
seeds: [0, 1, 2]
overrides: [env.num_envs=1, algorithm.updates_per_step=1.0]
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
