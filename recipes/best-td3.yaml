# recipes/best-sac.yaml with TD3: the same maps, smoothing and networks, and what TD3
# needs beside them (docs/results.md, "Probes toward the best recipes"): lr 3e-4 with
# batch 256. At best-sac's 0.5 updates and lr 1e-3 (batch
# 100, as the paper's Table 1), before the guidance and the pre-activation penalty
# below, seeds 2 and 3 of study `best` failed both test maps
# (0% deterministic): their policies flew into the first circle, or round it and back
# into it. Without the CAPS terms seed 3 succeeds but turns 112-116 a route. With
# those alone seed 2 failed (its actor saturated, |a| = 1, circling at the start):
# a tanh actor at its flat end gets no Q gradient and both CAPS terms are zero there,
# so nothing pulls it back. SAC's log-probability term penalises saturation and TD3
# has nothing like it, hence a small penalty on the actor's pre-tanh output
# (td3.preactivation_l2: probes on seeds 0 and 2 gave 100% with M_a 46-58).
# Policy selection as best-sac.yaml's (training.select, inherited): on that recipe
# without it seed 1 flew into test I's first circle from the fixed start; a probe of
# seed 1 with it succeeded on both maps (docs/results.md).
# Guidance by the shortest-route pilot, as best-sac.yaml had it before its teacher read the preview (algorithm.guidance): the
# study's TD3 cells before it (kept as deleted runs, docs/results/best-td3-no-guidance)
# turned 31.0 / 38.9 on average, one seed chattering (71.0 / 90.7); with it 16.8 / 21.1
# at gain 1 (those cells kept as deleted runs, docs/results/best-td3-gain1). At gain 0.5,
# as best-sac.yaml's, probes of seeds 0, 3 and 4 turned 17.5 / 21.8, 15.8 / 21.2 and
# 15.9 / 19.9 (their gain-1 cells 17.6 / 23.8, 16.7 / 21.9, 18.4 / 23.2).
# The route preview (env.route_preview, as best-sac.yaml's at 24) with guidance weight 10,
# but the pilot's labels (teacher: pilot), not field pursuit's: probes of seed 0 turned
# 12.2 / 14.9 on routes 396.7 / 397.7 with the pilot's, 12.5 / 15.0 on 401.7 / 403.4
# with field pursuit's, against 17.5 / 21.7 on 403.1 / 405.1 without the preview
# (docs/results.md, "A teacher that reads the preview"). The preview at 30 (env.route_preview
# below), not best-sac.yaml's 24: a probe of seed 0 turned 11.5 / 13.9 on routes 397.6 / 398.6
# with it, 0.7 / 1.0 less than at 24, every row 100% (docs/results.md, the same subsection).
# Guidance weight 30 and 0.5 updates per timestep of 256 (best-sac.yaml's ratio until 1c6aa40): the five cells at
# weight 10 and one update a timestep turned 12.73 / 15.22 from the fixed start, above the
# paper's 14.9 on test II (a probe of seed 2 at 30: 12.0 / 14.3 against its cell's 12.51 /
# 15.18), and trained 18.7 minutes a seed alone, above the 15 of issue 9
# (docs/benchmarks.md, "Training time of recipes/best-td3.yaml"); the cells at weight 10 are kept as deleted
# runs (docs/results/best-td3-w10).
# Input class: map-wide (36 inputs); training-only help: teacher, selection.
extends: best-sac.yaml
name: best-td3
env:
  route_preview: 30.0   # best-sac.yaml's 24 turned 0.7 / 1.0 more in a probe (header)
algorithm:
  name: td3
  lr: 3.0e-4
  batch_size: 256
  updates_per_step: 0.5   # best-sac.yaml's until 1c6aa40; 1.0 trained 18.7 min a seed (header)
  td3: {preactivation_l2: 0.1}
  n_steps: 1   # 3-step targets lost with TD3: seed 1 failed test II (study --redo TD3, docs/results.md)
  guidance: {weight: 30.0, teacher: pilot, lookahead: 12.0, gain: 0.5}   # the pilot's labels, at 30 (header)
