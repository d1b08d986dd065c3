"""What a run leaves behind: checkpoint files (:mod:`.checkpoint`), MLflow runs
(:mod:`.tracking`), and URLs shown with their credentials hidden (:mod:`.urls`).

May import: nothing of uavrl outside this package. Every layer above may import it.
"""
