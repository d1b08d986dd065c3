"""Flying a policy and measuring it: the paper's five metrics over batched episodes and
M_t at batch 1 (:mod:`.evaluate`), the generalisation set (:mod:`.generalisation`), and
the pictures of maps, routes and curves (:mod:`.plots`). A policy here is any module
from a tensordict to an action; nothing is trained.

May import: :mod:`uavrl.world`, :mod:`uavrl.config`, :mod:`uavrl.pilots`,
:mod:`uavrl.records`.
"""
