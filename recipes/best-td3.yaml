# recipes/best-sac.yaml with TD3: the same maps, smoothing and networks, and what TD3
# needs beside them (docs/results.md, "Probes toward the best recipes"): one update
# per timestep at lr 3e-4 with batch 256. At best-sac's 0.5 updates and lr 1e-3 (batch
# 100, as the paper's Table 1), seeds 2 and 3 of study `best` failed both test maps
# (0% deterministic): their policies flew into the first circle, or round it and back
# into it. Without the CAPS terms seed 3 succeeds but turns 112-116 a route. On this
# recipe the study's seeds 0, 1, 3, 4 succeed and seed 2 fails (a saturated actor
# circling at the start), and the routes turn more than on the old one.
extends: best-sac.yaml
name: best-td3
algorithm:
  name: td3
  lr: 3.0e-4
  batch_size: 256
  updates_per_step: 1.0
