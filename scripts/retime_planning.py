"""Time M_t again for the finished cells of a study, on the code of now, and write it back.

``M_t`` (the wall clock of one trajectory at batch 1, observe-act-step, as on board) is
measured when a study evaluates a cell, on the code of that moment. When the planning
step gets faster (or a cell was evaluated on code that could not compile it), the
study's cells carry times of different code. :func:`uavrl.orchestration.study.retime_planning`
times every finished cell's ``M_t`` again and writes it into the cell's MLflow run
(the ``eval/<map>/<row>/planning_*`` metrics and its ``evaluation.json``, which
``uavrl report`` reads), tagged ``uavrl.planning_retimed`` with the commit.

    MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db \\
        python scripts/retime_planning.py recipes/study-best.yaml [--labels SAC] [--rows deterministic] [--dry-run]
"""

from __future__ import annotations

import argparse

import torch

from uavrl.orchestration.study import retime_planning


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", help="the study recipe (its name, maps, rows and planning settings)")
    ap.add_argument("--labels", nargs="*", help="only these algorithms (default: every one)")
    ap.add_argument("--dry-run", action="store_true", help="print the new times, write nothing")
    ap.add_argument("--rows", nargs="*", help="only these rows, e.g. deterministic (default: every row)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for c in retime_planning(args.study, labels=args.labels, dry_run=args.dry_run, rows=args.rows):
        print(f"{c['cell']} {c['scenario']} {c['row']}: M_t {c['old']} -> {c['new']:.4f} s (compiled {c['compiled']})")


if __name__ == "__main__":
    main()
