#!/usr/bin/env bash
# Rebuild docs/img/mlflow-*.png from the study behind docs/results.md: its saved store
# (studies/store, scripts/study_store.py) laid out in a temporary folder, a real
# `mlflow server` on 127.0.0.1, and headless Chromium driven by selenium
# (apt-get install chromium chromium-driver; pip install selenium).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d)
PORT=${PORT:-5055}
export MLFLOW_DISABLE_TELEMETRY=true MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false
python - "$WORK/store" <<P
import importlib.util, sys
from pathlib import Path
spec = importlib.util.spec_from_file_location("study_store", "$ROOT/scripts/study_store.py")
store = importlib.util.module_from_spec(spec)
spec.loader.exec_module(store)
store.restore(Path(sys.argv[1]))
P
setsid mlflow server --host 127.0.0.1 --port "$PORT" --workers 1 \
  --backend-store-uri "sqlite:///$WORK/store/mlflow.db" > "$WORK/server.log" 2>&1 &
trap 'pkill -f "mlflow server --host 127.0.0.1 --port $PORT" || true; rm -rf "$WORK"' EXIT
for _ in $(seq 90); do curl -sf "127.0.0.1:$PORT/health" >/dev/null && break; sleep 1; done
read -r EXP PARENT < <(python -c "
from mlflow.tracking import MlflowClient
c = MlflowClient('http://127.0.0.1:$PORT')
exp = c.get_experiment_by_name('uavrl-studies').experiment_id
parent = c.search_runs([exp], \"attributes.run_name = '${STUDY:-best}'\", order_by=['attributes.start_time DESC'])[0]
print(exp, parent.info.run_id)")
python "$ROOT/docs/mlflow_shots.py" "http://127.0.0.1:$PORT" "$EXP" "$PARENT" \
  "$ROOT/docs/img/mlflow-study.png" 'test_sudden_threat/(deterministic/(smoothness|length)|stochastic-jitter/success_rate)$' \
  "$ROOT/docs/img/mlflow-compare.png" '^gen/(success_rate|length_gap|smoothness)$'
