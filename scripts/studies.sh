#!/usr/bin/env bash
# The long studies behind docs/results.md, one after another. Each resumes where it
# stopped (finished cells are skipped, a stopped one continues from its checkpoint),
# so rerunning this script after an interruption carries on. The store is
# runs/study-store (MLflow, its artifacts, the work store); scripts/study_store.py
# saves it into studies/store (tracked) and restores it on a fresh clone.
#
#   python scripts/study_store.py restore            # on a fresh clone with a snapshot
#   WORKERS=2 nohup bash scripts/studies.sh > studies.log 2>&1 &
#   python scripts/study_store.py save               # then commit studies/store
#   MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db uavrl report best --out docs/results --ship policies
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
store="${STUDY_STORE:-${root}/runs/study-store}"
mkdir -p "${store}"
cd "${store}"
export MLFLOW_TRACKING_URI="sqlite:///${store}/mlflow.db"
for study in study-best study-smoothness study-paper study-paper-faithful; do
    echo "$(date -u +%FT%TZ) start ${study}"
    uavrl study "${root}/recipes/${study}.yaml" training.progress=false --workers "${WORKERS:-1}"
    echo "$(date -u +%FT%TZ) done ${study}"
done
