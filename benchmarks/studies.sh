#!/usr/bin/env bash
# The long studies behind docs/results.md, one after another. Each resumes where it
# stopped (finished cells are skipped, a stopped one continues from its checkpoint),
# so rerunning this script after an interruption carries on.
#
#   nohup bash benchmarks/studies.sh > studies.log 2>&1 &
#   uavrl report best --out docs/results --ship policies       # when study-best is done
set -euo pipefail
cd "$(dirname "$0")/.."
export MLFLOW_TRACKING_URI="${MLFLOW_TRACKING_URI:-sqlite:///mlflow.db}"
for study in recipes/study-best.yaml recipes/study-smoothness.yaml recipes/study-paper.yaml; do
    echo "$(date -u +%FT%TZ) start ${study}"
    uavrl study "${study}" training.progress=false
    echo "$(date -u +%FT%TZ) done ${study}"
done
