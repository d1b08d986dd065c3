"""The long studies' store, carried across machines in the repository.

A study (``scripts/studies.sh``) runs for many hours, longer than a working
session, and each session may start on a fresh clone. Its live store, an SQLite
MLflow store with its artifacts and the Optuna work store beside it, lives in
``runs/study-store/`` (ignored by git). ``save`` writes a snapshot of it into
``studies/store/`` (tracked):

- the MLflow database as text (``mlflow/``: its schema, one file per run with that
  run's rows, one per other table), dumped from a consistent copy (SQLite's backup
  API: a copy taken while a worker writes would be torn). A binary database is stored
  again whole by git at every save; here a save adds the files of the runs that
  changed, no others;
- the Optuna work store (``optuna.db``, a row per cell);
- every artifact but the checkpoints (each up to tens of MB; a cell stopped
  mid-training is trained again from its start in the same run, see
  ``uavrl.orchestration.study.train_child``).

``restore`` builds the live store of this clone from a snapshot, its artifact paths
rewritten for where this clone is, so the study resumes (``bash scripts/studies.sh``)
and ``uavrl report`` reads it::

    python scripts/study_store.py restore     # once, on a fresh clone
    nohup bash scripts/studies.sh > studies.log 2>&1 &
    python scripts/study_store.py save        # whenever, then commit studies/store
    MLFLOW_TRACKING_URI=sqlite:///runs/study-store/mlflow.db uavrl report best --out docs/results
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIVE = ROOT / "runs" / "study-store"
SNAPSHOT = ROOT / "studies" / "store"
MLFLOW_DB = "mlflow.db"
OPTUNA_DB = "optuna.db"  # the work store: small (a row per cell), kept as the SQLite file
DUMP = "mlflow"  # the MLflow store as text: schema.sql, tables/<table>.json, runs/<run id>.json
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


def _write(path: Path, data) -> None:
    """``data`` as JSON, one row a line, rewritten only when it differs (git sees no change)."""
    text = "{\n" + ",\n".join(
        f"{json.dumps(k)}: " + ("[\n" + ",\n".join(json.dumps(r) for r in v) + "\n]" if isinstance(v, list) and v
                                and isinstance(v[0], list) else json.dumps(v))
        for k, v in data.items()) + "\n}\n"
    if not path.is_file() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def dump_database(db: Path, out: Path) -> dict[str, int]:
    """The SQLite MLflow store ``db`` as text under ``out``: its schema, each table's rows
    sorted (``tables/<table>.json``), and the rows of every table keyed by run in one file
    per run (``runs/<run id>.json``). A binary database changes as a whole at each save and
    git stores it again; here a save changes the files of the runs that changed and no
    other. Returns rows written per table."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    schema = [sql for (sql,) in con.execute("SELECT sql FROM sqlite_master WHERE sql IS NOT NULL ORDER BY rowid")]
    _write(out / "schema.json", {"statements": schema})
    counts: dict[str, int] = {}
    per_run: dict[str, dict[str, list]] = {}
    written = set()
    for (table,) in con.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name").fetchall():
        columns = [c[1] for c in con.execute(f"PRAGMA table_info('{table}')")]
        rows = [list(r) for r in con.execute(f"SELECT * FROM '{table}' ORDER BY " + ", ".join(f'"{c}"' for c in columns))]
        counts[table] = len(rows)
        if not rows:
            continue
        if "run_uuid" in columns:
            at = columns.index("run_uuid")
            for r in rows:
                per_run.setdefault(r[at], {}).setdefault(table, []).append(r)
            per_run.setdefault("_columns", {})[table] = columns
        else:
            _write(out / "tables" / f"{table}.json", {"columns": columns, "rows": rows})
            written.add(out / "tables" / f"{table}.json")
    con.close()
    columns = per_run.pop("_columns", {})
    _write(out / "run_columns.json", columns)
    for run, tables in per_run.items():
        _write(out / "runs" / f"{run}.json", dict(sorted(tables.items())))
        written.add(out / "runs" / f"{run}.json")
    for stale in [*(out / "tables").glob("*.json"), *(out / "runs").glob("*.json")]:
        if stale not in written:  # a run deleted from the store since the last save
            stale.unlink()
    return counts


def load_database(dump: Path, db: Path) -> None:
    """The SQLite store :func:`dump_database` wrote, made again at ``db``: tables first,
    then the rows, then the indexes and triggers."""
    schema = json.loads((dump / "schema.json").read_text())["statements"]
    tmp = db.with_name(db.name + ".tmp")
    tmp.unlink(missing_ok=True)
    con = sqlite3.connect(tmp)
    tables = [s for s in schema if s.lstrip().upper().startswith("CREATE TABLE")]
    for sql in tables:
        con.execute(sql)

    def insert(table: str, columns: list[str], rows: list[list]) -> None:
        names = ", ".join(f'"{c}"' for c in columns)
        con.executemany(f"INSERT INTO '{table}' ({names}) VALUES ({', '.join('?' * len(columns))})", rows)

    for f in sorted((dump / "tables").glob("*.json")):
        data = json.loads(f.read_text())
        insert(f.stem, data["columns"], data["rows"])
    columns = json.loads((dump / "run_columns.json").read_text())
    for f in sorted((dump / "runs").glob("*.json")):
        for table, rows in json.loads(f.read_text()).items():
            insert(table, columns[table], rows)
    for sql in schema:
        if sql not in tables:
            con.execute(sql)
    con.commit()
    con.close()
    tmp.replace(db)


def save(live: Path = LIVE, snapshot: Path = SNAPSHOT) -> None:
    if not (live / MLFLOW_DB).is_file():
        sys.exit(f"study_store save: no live store at {live} (run scripts/studies.sh first)")
    snapshot.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:  # a consistent copy first: a worker may be writing
        copy = Path(tmp) / MLFLOW_DB
        _backup(live / MLFLOW_DB, copy)
        counts = dump_database(copy, snapshot / DUMP)
    (snapshot / MLFLOW_DB).unlink(missing_ok=True)  # the binary form of earlier snapshots
    if (live / OPTUNA_DB).is_file():
        _backup(live / OPTUNA_DB, snapshot / OPTUNA_DB)
    n = _copy_tree(live / ARTIFACTS, snapshot / ARTIFACTS)
    for state in live.glob(STATE_GLOB):
        out = snapshot / state.relative_to(live)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(state, out)
    (snapshot / ROOT_FILE).write_text(str(live) + "\n")
    size = sum(p.stat().st_size for p in snapshot.rglob("*") if p.is_file()) / 2**20
    print(f"saved {live} -> {snapshot}: {counts.get('runs', 0)} runs, {counts.get('metrics', 0):,} metric points, "
          f"{OPTUNA_DB}, {n} artifact files, {size:.1f} MiB")


def restore(live: Path = LIVE, snapshot: Path = SNAPSHOT, force: bool = False) -> None:
    dumped, binary = (snapshot / DUMP / "schema.json").is_file(), (snapshot / MLFLOW_DB).is_file()
    if not dumped and not binary:
        sys.exit(f"study_store restore: no snapshot at {snapshot}")
    if (live / MLFLOW_DB).exists() and not force:
        sys.exit(f"study_store restore: {live} already holds a store; --force replaces it")
    live.mkdir(parents=True, exist_ok=True)
    if dumped:
        load_database(snapshot / DUMP, live / MLFLOW_DB)
    else:  # a snapshot saved before the text form
        shutil.copy2(snapshot / MLFLOW_DB, live / MLFLOW_DB)
    if (snapshot / OPTUNA_DB).is_file():
        shutil.copy2(snapshot / OPTUNA_DB, live / OPTUNA_DB)
    _copy_tree(snapshot / ARTIFACTS, live / ARTIFACTS)
    for state in snapshot.glob(STATE_GLOB):
        out = live / state.relative_to(snapshot)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(state, out)
    old = (snapshot / ROOT_FILE).read_text().strip()
    if old != str(live):  # MLflow keeps absolute artifact locations: point them at this clone
        with sqlite3.connect(live / MLFLOW_DB) as con:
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
