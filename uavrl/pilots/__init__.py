"""The classical planners: the APF planner and field pursuit (:mod:`.planners`), the
shortest-route pilot (:mod:`.experts`), and the planners flown beside every learned
policy (:mod:`.yardsticks`).

May import: :mod:`uavrl.world`, :mod:`uavrl.config`, :mod:`uavrl.records`.
"""
