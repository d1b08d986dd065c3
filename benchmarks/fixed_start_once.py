"""A study cell's fixed-start deterministic rows flown once, beside what the cell logged.

``run_episodes`` flies a fixed start in deterministic mode as one episode counted N
times (``fly_copies_once``); cells evaluated before that flew all N. This evaluates a
cell's model both ways here and prints the metrics beside the cell's logged ones:

    MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db python benchmarks/fixed_start_once.py RUN_ID
"""

from __future__ import annotations

import argparse
import time

import torch
from mlflow.tracking import MlflowClient

from uavrl.evaluate import evaluate_scenarios, load_policy
from uavrl.tracking import default_tracking_uri

SCENARIOS = ["test_unfamiliar", "test_sudden_threat"]
KEYS = ("success_rate", "smoothness", "length", "return")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="the MLflow run id of a study cell")
    ap.add_argument("--episodes", type=int, default=10_000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    logged = MlflowClient(default_tracking_uri()).get_run(args.run).data.metrics
    actor, recipe = load_policy(args.run)
    t0 = time.perf_counter()
    rows = evaluate_scenarios(actor, SCENARIOS, args.episodes, "deterministic", env_section=recipe.env,
                              planning_trajectories=0)
    seconds = time.perf_counter() - t0
    print(f"| map | metric | flown once ({args.episodes:,} counted; {seconds:.1f} s both maps) | logged by the cell |")
    print("|---|---|---:|---:|")
    for r in rows:
        for k in KEYS:
            then = logged.get(f"eval/{r['scenario']}/deterministic/{k}", float("nan"))
            print(f"| {r['scenario']} | {k} | {r[k]:.6f} | {then:.6f} |")


if __name__ == "__main__":
    main()
