"""Time M_t again for the finished cells of a study, on the code of now, and write it back.

``M_t`` (the wall clock of one trajectory at batch 1, observe-act-step, as on board) is
measured when a study evaluates a cell, on the code of that moment. When the planning
step gets faster (or a cell was evaluated on code that could not compile it), the
study's cells carry times of different code. This measures every finished cell's
``M_t`` again with :func:`uavrl.evaluate.planning_time` (the study's trajectories,
compilation and seeds, each row's start jitter) and writes it into the cell's MLflow
run: the ``eval/<map>/<row>/planning_*`` metrics and the rows of its
``evaluation.json``, which ``uavrl report`` reads. Nothing else in a row changes. Each
cell gets the tag ``uavrl.planning_retimed`` with the commit that timed it.

    MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db \\
        python benchmarks/retime_planning.py recipes/study-best.yaml [--labels SAC] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import torch

from uavrl.evaluate import load_policy, planning_time
from uavrl.report import _download_json, find_study
from uavrl.study import _mode_rows, load_study
from uavrl.tracking import git_commit

PLANNING_KEYS = ("planning_seconds", "planning_seconds_per_step", "planning_trajectories", "planning_successes",
                 "planning_compile_seconds", "planning_compiled")


def main() -> None:
    from mlflow import MlflowClient

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", help="the study recipe (its name, maps, rows and planning settings)")
    ap.add_argument("--labels", nargs="*", help="only these algorithms (default: every one)")
    ap.add_argument("--dry-run", action="store_true", help="print the new times, write nothing")
    args = ap.parse_args()
    torch.set_num_threads(1)
    study, _ = load_study(args.study)
    ev = study.evaluation
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    client = MlflowClient(uri)
    parent = find_study(study.name, client, study.tracking.experiment)
    kids = client.search_runs([parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'",
                              max_results=10_000)
    commit = git_commit()
    for kid in sorted(kids, key=lambda k: k.info.run_name or ""):
        label = kid.data.tags.get("study_label", "?")
        if kid.data.tags.get("uavrl.evaluated") != "1" or (args.labels and label not in args.labels):
            continue
        seed = int(kid.data.tags.get("seed", 0))
        actor, recipe = load_policy(kid.info.run_id, uri)
        rows = _download_json(client, kid.info.run_id, "evaluation.json")
        metrics = []
        for row_label, _mode, jr, jh in _mode_rows(study):
            for sc in ev.scenarios:
                # The study times the deterministic planner of every row, as evaluate_scenarios does.
                t = planning_time(actor, sc, recipe.env, ev.planning_trajectories, jr, jh, "cpu", seed * 101,
                                  ev.compile_planner)
                for r in rows:
                    if r["scenario"] == sc and r.get("row") == row_label:
                        old = r.get("planning_seconds")
                        r.update({k: t[k] for k in PLANNING_KEYS})
                        print(f"{kid.info.run_name} {sc} {row_label}: M_t {old} -> {t['planning_seconds']:.4f} s "
                              f"(compiled {t['planning_compiled']:.0f})")
                metrics += [(f"eval/{sc}/{row_label}/{k}", float(t[k])) for k in PLANNING_KEYS]
        if args.dry_run:
            continue
        from mlflow.entities import Metric

        now = int(1000 * __import__("time").time())
        client.log_batch(kid.info.run_id, metrics=[Metric(k, v, now, 0) for k, v in metrics])
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "evaluation.json"
            out.write_text(json.dumps(rows, indent=1))
            client.log_artifact(kid.info.run_id, str(out))
        client.set_tag(kid.info.run_id, "uavrl.planning_retimed", commit)


if __name__ == "__main__":
    main()
