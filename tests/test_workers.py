"""The work queue itself (uavrl.orchestration.workers), on a real SQLite store shared by real processes:
each cell is held by one worker, a dead worker's cell is taken over, the setup is made
once. No training here: tests/test_scale.py runs studies and tunes through it."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uavrl.orchestration.workers import claims, default_storage, open_queue, open_storage

ROOT = Path(__file__).resolve().parent.parent

WORKER = r"""
import json, sys, time
from uavrl.orchestration.workers import claims, open_queue, open_storage
url, log, hold = sys.argv[1], sys.argv[2], float(sys.argv[3])
q = open_queue(open_storage(url, heartbeat=1), "q", [{"cell": i} for i in range(6)],
               lambda: {"made_by": sys.argv[4]})
print("made_by", q.user_attrs["made_by"], flush=True)
for claim in claims(q, poll=0.2):
    with claim:
        with open(log, "a") as f:
            f.write(json.dumps({"worker": sys.argv[4], "cell": claim.cell["cell"], "retry": claim.retried_from}) + "\n")
        time.sleep(hold)
        claim.complete(claim.cell["cell"])
"""


def _worker(tmp_path: Path, name: str, hold: float = 0.3) -> subprocess.Popen:
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    return subprocess.Popen([sys.executable, str(script), f"sqlite:///{tmp_path / 'q.db'}", str(tmp_path / "log.jsonl"),
                             str(hold), name], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent)))


def _log(tmp_path: Path) -> list[dict]:
    return [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]


def test_two_workers_take_every_cell_exactly_once(tmp_path):
    open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1)  # the tables, made once (as `--workers` does)
    procs = [_worker(tmp_path, name) for name in ("a", "b")]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    log = _log(tmp_path)
    assert sorted(e["cell"] for e in log) == list(range(6))
    assert {e["worker"] for e in log} == {"a", "b"}  # both worked
    made = {o[0].split()[1] for o in outs}
    assert len(made) == 1  # one setup, seen by both


def test_a_killed_workers_cell_is_taken_over_after_its_heartbeat_stops(tmp_path):
    open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1)
    slow = _worker(tmp_path, "dies", hold=600)
    t0 = time.monotonic()
    log_file = tmp_path / "log.jsonl"
    # its claim's line written whole: open(..., "a") makes the file before the line is in it
    while not (log_file.exists() and log_file.read_text().endswith("\n")):
        assert slow.poll() is None and time.monotonic() - t0 < 120, slow.stderr.read()[-2000:]
        time.sleep(0.1)
    slow.send_signal(signal.SIGKILL)
    slow.wait()
    taken = _log(tmp_path)[0]["cell"]
    other = _worker(tmp_path, "lives", hold=0.05)
    out, err = other.communicate(timeout=300)
    assert other.returncode == 0, err[-2000:]
    log = _log(tmp_path)
    lives = [e for e in log if e["worker"] == "lives"]
    assert sorted(e["cell"] for e in lives) == list(range(6))  # it did them all, the dead one's included
    retried = next(e for e in lives if e["cell"] == taken)
    assert retried["retry"] is not None  # as a retry of the dead worker's trial


def test_a_body_that_raises_gives_its_cell_back(tmp_path):
    q = open_queue(open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1), "q", [{"cell": 0}], dict)
    with pytest.raises(RuntimeError):
        for claim in claims(q, poll=0.1):
            with claim:
                raise RuntimeError("the machine went down")
    queue = claims(q, poll=0.1)
    again = next(queue)  # queued again
    with again:
        assert again.cell == {"cell": 0} and again.retried_from is not None
        again.complete(1.0)
    assert list(queue) == []  # once


def test_a_cell_given_back_is_taken_again_before_the_new_ones(tmp_path):
    q = open_queue(open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1), "q",
                   [{"cell": i} for i in range(3)], dict)
    with pytest.raises(KeyboardInterrupt):
        for claim in claims(q, poll=0.1):
            with claim:
                raise KeyboardInterrupt  # stopped during its first cell
    order = []
    for claim in claims(q, poll=0.1):
        with claim:
            order.append((claim.cell["cell"], claim.retried_from is not None))
            claim.complete(1.0)
    assert order == [(0, True), (1, False), (2, False)]  # its checkpoint resumed first, not last


def test_a_failed_setup_leaves_no_study_behind(tmp_path):
    import optuna

    store = open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1)

    def broken() -> dict:
        raise OSError("the tracking server is down")

    with pytest.raises(OSError):
        open_queue(store, "q", [{"cell": 0}], broken)
    assert optuna.get_all_study_names(store) == []


def test_default_storage_sits_beside_an_sqlite_mlflow_db(tmp_path):
    assert default_storage(f"sqlite:///{tmp_path}/m/mlflow.db", tmp_path / "out") == f"sqlite:///{tmp_path}/m/optuna.db"
    assert default_storage("http://127.0.0.1:5000", tmp_path / "out") == f"sqlite:///{tmp_path}/out/optuna.db"


def test_a_cell_claimed_by_a_worker_that_dies_before_its_work_starts_is_taken_over(tmp_path):
    q = open_queue(open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1), "q", [{"cell": 0}], dict)
    next(claims(q, poll=0.1))  # claimed, then this "worker" never beats again
    t0 = time.monotonic()
    taker = claims(q, poll=0.2)
    again = next(taker)  # the next worker waits, then takes it
    assert again.cell == {"cell": 0} and again.retried_from is not None
    assert time.monotonic() - t0 >= 3  # only once its heartbeat is stale (4 x 1 s)
    again.complete(1.0)
    assert list(taker) == []


def test_a_worker_learns_that_its_cell_was_taken_over(tmp_path):
    from optuna.trial import TrialState

    q = open_queue(open_storage(f"sqlite:///{tmp_path / 'q.db'}", heartbeat=1), "q", [{"cell": 0}], dict)
    claim = next(claims(q, poll=0.1))
    with claim:
        q._storage.set_trial_state_values(claim.trial_id, TrialState.FAIL)  # what a stale verdict does
        assert claim.lost.wait(5)
        claim.complete(1.0)  # too late: not recorded, and no crash
    assert q._storage.get_trial(claim.trial_id).state == TrialState.FAIL


def test_every_worker_beats_as_the_creator_of_the_study_does(tmp_path):
    url = f"sqlite:///{tmp_path / 'q.db'}"
    open_queue(open_storage(url, heartbeat=7), "q", [{"cell": 0}], dict)
    late = open_storage(url, heartbeat=1)
    open_queue(late, "q", [{"cell": 0}], dict)
    assert (late.heartbeat_interval, late.grace_period) == (7, 28)


@pytest.mark.parametrize("what, recipe", [("study", "recipes/study-quick.yaml"), ("tune", "recipes/tune/best-sac.yaml")])
@pytest.mark.parametrize("workers", ["1", "2"])
def test_an_unreachable_storage_is_refused_before_anything_is_made_and_its_password_never_shown(
        tmp_path, what, recipe, workers):
    """A PostgreSQL URL with a password on a port nobody listens on: exit 2, a message
    that names the store with its password hidden, and the working folder as it was."""
    import socket

    with socket.socket() as s:  # a free port, closed again: nothing answers there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"postgresql+psycopg://uavrl:s3cretpw@127.0.0.1:{port}/optuna"
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    r = subprocess.run([sys.executable, "-m", "uavrl.cli", what, str(ROOT / recipe), "--storage", url,
                        "--workers", workers, "training.seed=1"],
                       capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "s3cretpw" not in r.stdout + r.stderr
    assert f"--storage postgresql+psycopg://uavrl:***@127.0.0.1:{port}/optuna" in r.stderr, r.stderr[-2000:]
    assert list(tmp_path.iterdir()) == []  # no mlflow.db, no outputs/
