"""Results handed on: a study's report and its shipped policies (:mod:`.report`), and
the policy or the whole planning step exported for a flight computer (:mod:`.export`).

May import: every package above it in :data:`uavrl.LAYERS` but :mod:`uavrl.orchestration`.
"""
