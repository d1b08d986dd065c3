"""Learning: the networks (:mod:`.nets`), SAC, TD3 and PPO on TorchRL's losses
(:mod:`.algos`), the teacher's labels (:mod:`.guidance`), policy selection
(:mod:`.selection`) and the training loop (:mod:`.train`), which evaluates with
:mod:`uavrl.evaluation` below it.

May import: :mod:`uavrl.world`, :mod:`uavrl.config`, :mod:`uavrl.pilots`,
:mod:`uavrl.evaluation`, :mod:`uavrl.records`.
"""
