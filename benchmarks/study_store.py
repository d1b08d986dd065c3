"""The long studies' store, carried across machines in the repository.

A study (``benchmarks/studies.sh``) runs for many hours, longer than a working
session, and each session may start on a fresh clone. Its live store, an SQLite
MLflow store with its artifacts and the Optuna work store beside it, lives in
``runs/study-store/`` (ignored by git). ``save`` copies a consistent snapshot of it
into ``studies/store/`` (tracked): both databases through SQLite's backup API (a
copy taken while a worker writes would be torn), and every artifact but the
checkpoints (each is up to tens of MB; a cell stopped mid-training is trained again
from its start in the same run, see ``uavrl.study.train_child``). ``restore`` lays a
snapshot out as the live store of this clone, its artifact paths rewritten for
where this clone is, so the study resumes (``bash benchmarks/studies.sh``) and
``uavrl report`` reads it::

    python benchmarks/study_store.py restore     # once, on a fresh clone
    nohup bash benchmarks/studies.sh > studies.log 2>&1 &
    python benchmarks/study_store.py save        # whenever, then commit studies/store
    MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db uavrl report best --out docs/results
"""

from __future__ import annotations

import argparse
import shutil
import sqlite3
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIVE = ROOT / "runs" / "study-store"
SNAPSHOT = ROOT / "studies" / "store"
DATABASES = ("mlflow.db", "optuna.db")
ARTIFACTS = "mlruns"
STATE_GLOB = "outputs/studies/*/study.json"  # each study's parent run, written by its creator
ROOT_FILE = "live_root.txt"  # the live store's absolute path when the snapshot was taken


def _backup(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.unlink(missing_ok=True)
    with sqlite3.connect(src, timeout=60) as a, sqlite3.connect(tmp) as b:
        a.backup(b)
    a.close()
    b.close()
    tmp.replace(dst)


def _copy_tree(src: Path, dst: Path) -> int:
    """Copy ``src`` into ``dst`` without checkpoints; remove what ``src`` no longer has."""
    if dst.exists():
        shutil.rmtree(dst)
    if not src.exists():
        return 0
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("checkpoint", "*.tmp"))
    return sum(1 for p in dst.rglob("*") if p.is_file())


def save(live: Path = LIVE, snapshot: Path = SNAPSHOT) -> None:
    if not (live / "mlflow.db").is_file():
        sys.exit(f"study_store save: no live store at {live} (run benchmarks/studies.sh first)")
    snapshot.mkdir(parents=True, exist_ok=True)
    for db in DATABASES:
        if (live / db).is_file():
            _backup(live / db, snapshot / db)
    n = _copy_tree(live / ARTIFACTS, snapshot / ARTIFACTS)
    for state in live.glob(STATE_GLOB):
        out = snapshot / state.relative_to(live)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(state, out)
    (snapshot / ROOT_FILE).write_text(str(live) + "\n")
    size = sum(p.stat().st_size for p in snapshot.rglob("*") if p.is_file()) / 2**20
    print(f"saved {live} -> {snapshot}: {', '.join(DATABASES)}, {n} artifact files, {size:.1f} MiB")


def restore(live: Path = LIVE, snapshot: Path = SNAPSHOT, force: bool = False) -> None:
    if not (snapshot / "mlflow.db").is_file():
        sys.exit(f"study_store restore: no snapshot at {snapshot}")
    if (live / "mlflow.db").exists() and not force:
        sys.exit(f"study_store restore: {live} already holds a store; --force replaces it")
    live.mkdir(parents=True, exist_ok=True)
    for db in DATABASES:
        if (snapshot / db).is_file():
            shutil.copy2(snapshot / db, live / db)
    _copy_tree(snapshot / ARTIFACTS, live / ARTIFACTS)
    for state in snapshot.glob(STATE_GLOB):
        out = live / state.relative_to(snapshot)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(state, out)
    old = (snapshot / ROOT_FILE).read_text().strip()
    if old != str(live):  # MLflow keeps absolute artifact locations: point them at this clone
        with sqlite3.connect(live / "mlflow.db") as con:
            con.execute("UPDATE experiments SET artifact_location = replace(artifact_location, ?, ?)", (old, str(live)))
            con.execute("UPDATE runs SET artifact_uri = replace(artifact_uri, ?, ?)", (old, str(live)))
        con.close()
    print(f"restored {snapshot} -> {live}" + (f" (artifact paths moved from {old})" if old != str(live) else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["save", "restore"])
    ap.add_argument("--force", action="store_true", help="restore over an existing live store")
    args = ap.parse_args()
    save() if args.action == "save" else restore(force=args.force)


if __name__ == "__main__":
    main()
