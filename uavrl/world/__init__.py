"""The world: what is flown and what is seen, with no learning in it.

Physics (:mod:`.physics`), scenarios and random maps (:mod:`.scenarios`), the batched
TorchRL env (:mod:`.env`), the paper's potential field (:mod:`.apf`) and the geodesic
one (:mod:`.geodesic`), the APF transforms (:mod:`.transforms`) stacked into the
observation (:mod:`.stack`), the same world as plain tensor calls (:mod:`.kernel`) and
the gymnasium view (:mod:`.gym`).

May import: nothing of uavrl outside this package (``uavrl.records`` included).
"""
