#!/usr/bin/env bash
# Rebuild docs/img/mlflow-*.png: a tiny study into a fresh SQLite store, a real
# `mlflow server` on 127.0.0.1, and headless Chromium (Debian's `chromium`) for the shots.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d)
PORT=${PORT:-5055}
export MLFLOW_TRACKING_URI="sqlite:///$WORK/mlflow.db" MLFLOW_DISABLE_TELEMETRY=true MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false
cd "$WORK"
cat > study.yaml <<Y
name: quick-demo
algorithms: {SAC: $ROOT/recipes/quick.yaml, PPO: $ROOT/recipes/quick-ppo.yaml, TD3: $ROOT/recipes/quick-td3.yaml}
seeds: [0, 1]
evaluation: {scenarios: [test_unfamiliar, test_sudden_threat], episodes: 20, modes: [deterministic], jitter: {radius: 5, heading_deg: 10}, planning_trajectories: 1}
Y
uavrl study study.yaml network.actor=[16,16] network.critic=[16,16] training.progress=false \
  curriculum.0.timesteps=800 curriculum.1.timesteps=400 algorithm.learning_starts=200 \
  algorithm.ppo.frames_per_batch=400 algorithm.ppo.epochs=1 training.log_every=100
uavrl report quick-demo --out report
setsid mlflow server --host 127.0.0.1 --port "$PORT" --workers 1 --backend-store-uri "$MLFLOW_TRACKING_URI" > server.log 2>&1 &
trap 'pkill -f "mlflow server --host 127.0.0.1 --port $PORT" || true' EXIT
for _ in $(seq 90); do curl -sf "127.0.0.1:$PORT/health" >/dev/null && break; sleep 1; done
IDS=$(python - <<P
import json
from mlflow.tracking import MlflowClient
c = MlflowClient("http://127.0.0.1:$PORT")
exp = c.get_experiment_by_name("uavrl-studies").experiment_id
p = c.search_runs([exp], filter_string="tags.\`uavrl.study\` = 'quick-demo'")[0]
kids = c.search_runs([exp], filter_string=f"tags.\`mlflow.parentRunId\` = '{p.info.run_id}'")
print(exp, json.dumps([r.info.run_id for r in kids]).replace(" ", ""))
P
)
EXP=${IDS%% *}; RUNS=${IDS#* }
shot() { chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
  --disable-component-update --disable-sync --user-data-dir="$WORK/chrome-$1" --window-size=1600,1000 \
  --virtual-time-budget=25000 --screenshot="$ROOT/docs/img/$1.png" "$2"; }
shot mlflow-study "http://127.0.0.1:$PORT/#/experiments/$EXP/runs"
shot mlflow-compare "http://127.0.0.1:$PORT/#/compare-runs?runs=$RUNS&experiments=[\"$EXP\"]"
echo "screenshots in $ROOT/docs/img"
