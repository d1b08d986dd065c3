"""Many runs at once: the shared work store (:mod:`.workers`), studies over seeds
(:mod:`.study`) and tunes (:mod:`.tune`). The command line (:mod:`uavrl.cli`) sits on top.

May import: every other package.
"""
