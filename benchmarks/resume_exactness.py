"""Exact resume at the size of issue 8's review: RECIPE with 4000 + 4000 timesteps, a
checkpoint every 2000, a point every 500, SIGKILL once MLflow holds timestep 5000,
then ``uavrl train --resume RUN``; the final weights and the whole metric history
are compared with the same run left alone (tests/test_resume.py does the same at CI size).

    python benchmarks/resume_exactness.py recipes/quick.yaml OUT_DIR   (or quick-ppo.yaml)
"""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
import test_resume as T  # noqa: E402
from mlflow.tracking import MlflowClient  # noqa: E402

recipe = Path(sys.argv[1]).name  # a recipe of recipes/
root = Path(sys.argv[2])
root.mkdir(parents=True, exist_ok=True)
extra = ["curriculum.0.timesteps=4000", "curriculum.1.timesteps=4000", "training.checkpoint_every=2000",
         "training.log_every=500"]
a, b = root / "alone", root / "killed"
a.mkdir(exist_ok=True)
T._train(a, T._args(a, recipe, extra))
ca = MlflowClient(f"sqlite:///{a / 'mlflow.db'}")
ra = T._only_run(ca).info.run_id
rb, cb = T._kill_and_resume(b, T._args(b, recipe, extra), ("point", 5000), 8000)
T._same_run(a, b, ra, rb, ca, cb)
h = T._history(cb, rb)
print(recipe, "OK: identical weights and metric history;", sum(len(v) for v in h.values()), "points,", len(h), "keys, none twice")
