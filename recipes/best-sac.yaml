# uavrl's best SAC: smooth routes that beat the paper's SAC on both test maps
# (docs/results.md, study recipes/study-best.yaml). What differs from the paper's
# recipe (sac.yaml), and why:
# - the potential field attracts by the distance to the goal round the circles
#   (env.attraction: geodesic) instead of the straight line: the paper's field sends a
#   greedy policy straight at a circle until its repulsion is felt, then round it (routes
#   8-12% over the shortest, and the turning where attraction and repulsion balance);
#   on this one the observation's 26 probe potentials and the paper's reward slope down
#   the shortest route (probes on seeds 0 and 2: M_l 411-419 against 433-444, M_a 18-27
#   against 39-89, docs/results.md);
# - smoothness: CAPS terms in the actor's loss (Mysore et al. 2021) and a penalty on
#   the change of the turn |a_t - a_{t-1}|, with a_{t-1} observed: the paper's reward
#   does not discourage the left-right chatter a max-entropy policy falls into;
# - stage II on random maps (maps/random-four.yaml: four circles per episode, one
#   across the start-target line in half the episodes, jittered starts, random
#   targets) instead of the one fixed train II map: it generalises, and with
#   smoothing on it is what stops the policy flying into a circle on the line;
# - SAC v2 (twin target Qs, learned temperature), 64 x 64 networks, 8 UAVs per env
#   step at 0.25 updates per timestep of 512 transitions each, with guidance at weight
#   30 (below): an update of 512 costs what one of 256 does at 64 x 64, so this replays
#   the transitions of 0.5 updates of 256 in half the updates, 6-8.5 minutes a seed alone
#   against 10-17 (issue 9's limit is 15). At guidance weight 10 it turned more: its five
#   study cells 14.14 on test II from jittered starts against 13.94 at 0.5 updates of 256
#   (docs/results.md, "SAC at 0.25 updates of 512, guidance weight 10"); at weight 30 probes of seeds 0, 1
#   and 3 turned 13.65, 13.46 and 13.61 (1,000 jittered episodes; their weight-10 cells
#   13.96, 14.16, 14.46; docs/benchmarks.md), and its five study cells 13.56 (10,000
#   episodes, docs/results.md). A compiled loss (7.8 minutes) turned more
#   too and is not used.
# - guidance (algorithm.guidance, uavrl/guidance.py): each collected state is labelled
#   with a teacher's action and weight x |pi(s) - a_teacher|^2 joins the actor's loss.
#   The teacher was first the shortest-route pilot (the whole map's shortest route,
#   planned again from where the UAV is once it is 3 off its route, aimed 12 ahead), at
#   weight 3, then 10 with the route preview; now it is field pursuit of the preview
#   (below). On the geodesic field the observation carries the pilot's action (a DAgger
#   clone flies 397-405 long).
#   Probes of seed 0: weight 1: M_l 407.2 / 410.1, M_a 15.0 / 19.0; weight 3: 402.2 /
#   404.2, 17.3 / 21.6; weight 10 with the aim 12 ahead: 396.8 / 398.7, 21.1 / 26.1
#   (without guidance 409.7 / 412.7, 17.3 / 22.1). The pilot is a teacher in training
#   only: the policy flies on its observation. Its labels turn half the heading error
#   to the point it pursues each step (gain 0.5), not all of it: the policy flies 1-3
#   beside the pilot's route, where full-gain labels sit at the turn limit; probes of
#   seeds 0 and 1 turned 1.0-1.8 less (13.8 / 17.7, 13.7 / 17.4) on routes 3-5 longer
#   (405.2 / 407.7, 405.7 / 408.3) than the study's same seeds at gain 1.
# - 3-step critic targets (algorithm.n_steps): a probe of seed 0 flew 4.7 / 6.2
#   shorter (409.7 / 412.7), one of seed 4 (the study's worst SAC seed) 2.4 / 0.8
#   shorter, turned less (17.4 / 25.6 against 27.8 / 39.8) and lost 0 / 0.3% of its
#   sampled episodes against 2.2 / 2.1% (jittered rows, docs/results.md);
# - policy selection (training.select): every 5,000 timesteps of stage II the actor
#   flies 200 validation maps (test I's start and target, random circles, half of them
#   head-on; never the test maps) deterministically and sampled, and the run keeps the
#   best one: the same seed has ended at 100% and at 0% on the test maps depending on
#   where training happened to stop (docs/results.md);
# - not emergent threats in stage II and the validation maps
#   (maps/random-four-emergent.yaml, select.emergent): with them a probe of seed 2
#   lifted its stochastic test II row from 52% to 99.6%, but seed 0 chose an actor that
#   fails both test maps (docs/results.md, "Selection candidates").
# - gamma 0.99, the paper's: at 0.995 (probes on seeds 0, 1 and 4 turned 40-60% less)
#   the study's seed 0 crashed into test I's first circle from the fixed start, seed
#   2 flew 554 long and seed 3 solved 74% of the unseen maps (docs/results.md).
# - the route preview (env.route_preview: 24): two more numbers, the angle from the
#   heading to the point 24 down the geodesic field; the 26 probes see 5 ahead, where
#   the route's next turn does not show yet. With it the pilot's labels are a simple
#   function of what the policy sees, so guidance weighed 10 instead of 3 (30 since
#   1c6aa40, above; at 10 without
#   the preview the policy wobbled round the pilot's route, at 6-10 steps a period).
#   Probes of seed 0 (1,000 jittered episodes per map; docs/results.md): M_a 13.4 / 16.1
#   with the preview at weight 3, 12.7 / 15.3 at weight 10 (M_l 395.6 / 396.6), against
#   the study's cell without it, 13.8 / 17.7 (405.2 / 407.7).
# - the guidance teacher is field pursuit of that preview (algorithm.guidance.teacher:
#   preview): each state's label is half the preview's angle a step, an exact function
#   of the observation, where the pilot's depends on the route it planned and on the
#   whole map. A probe of seed 0: M_a 11.3 / 13.8, M_l 397.1 / 398.3, against 12.7 /
#   15.3 with the pilot's labels (docs/results.md, "A teacher that reads the preview").
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
name: best-sac
env:
  num_envs: 8
  attraction: geodesic
  action_rate_penalty: 1.0
  observe_previous_action: true   # the observation's 34th number: what the penalty charges against
  route_preview: 24.0             # its 35th and 36th: where the field's shortest route goes 24 on
algorithm:
  name: sac_v2
  lr: 1.0e-3
  batch_size: 512                # 0.25 updates of 512: header
  buffer_size: 100000
  learning_starts: 1000
  updates_per_step: 0.25
  n_steps: 3
  smoothness: {temporal: 1.0, spatial: 0.5}
  guidance: {weight: 30.0, teacher: preview, gain: 0.5}   # field pursuit's action on every state flown (DAgger): half the preview's angle a step; 30 at 0.25 updates of 512 (header)
network:
  actor: [64, 64]
  critic: [64, 64]
curriculum:
  - {name: open, scenario: train_open, timesteps: 15000}
  - {name: random, scenario: maps/random-four.yaml, timesteps: 45000}
training:
  seed: 0
  log_every: 1000
  checkpoint_every: 10000
  select: {every: 5000, episodes: 200, modes: [deterministic, stochastic]}
evaluation:
  scenarios: [test_unfamiliar, test_sudden_threat]
  episodes: 1000
  mode: deterministic
  jitter_radius: 5
  jitter_heading_deg: 10
