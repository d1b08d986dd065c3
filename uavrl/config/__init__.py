"""What a user writes: recipes (:mod:`.recipes`, the YAML surface and its checks) and
what a recipe's policy knows when it flies (:mod:`.provenance`, its input class).

May import: :mod:`uavrl.world`, :mod:`uavrl.records`.
"""
