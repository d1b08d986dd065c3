"""Work handed out through a shared store, to workers on one machine or on several: the
(algorithm, seed) cells of a study and the trials of a tune, each held by one worker
at a time.

The store is Optuna's RDB storage (SQLite for one machine, PostgreSQL or MySQL for
several), used through its public storage API; Optuna already does the three things a
work queue needs, so nothing here reimplements them:

- a claim is a trial moved from WAITING to RUNNING, which the storage does atomically
  (a row lock; a second worker's move fails), as ``Study.ask`` does for queued trials;
- a worker holding a trial records a heartbeat every ``heartbeat`` seconds;
- a trial whose heartbeat is older than its grace period is failed by the next worker
  that looks (:func:`optuna.storages.fail_stale_trials`) and queued again as a copy
  (:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`, which keeps its params
  and user attributes); the worker that takes it resumes it from its checkpoint.

What the workers share beyond the queue (the MLflow parent run's id) is written as the
Optuna study's user attributes by the worker that created the study; the others wait
for it. Creating a study is atomic too (its name is unique in the storage).

Optuna's ``Study`` has no public handle on its storage or its queue: ``study._storage``,
``study._study_id`` and ``study._pop_waiting_trial_id()`` are what its own ``ask``
uses; every other call here is a public method of the storage.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState
from sqlalchemy import event

from uavrl.records.urls import masked, scrub

__all__ = ["DEFAULT_HEARTBEAT", "default_storage", "open_storage", "open_queue", "claims", "Claim", "spawn_workers"]

#: Seconds between a worker's heartbeats; a cell is taken over after 4 missed ones.
DEFAULT_HEARTBEAT = 30
#: How long a joining worker waits for the creator to write the study's setup.
SETUP_WAIT_S = 300.0


def default_storage(tracking_uri: str, folder: Path) -> str:
    """One machine's store: ``optuna.db`` beside an SQLite ``mlflow.db``, else in
    ``folder`` (made when the store is opened, not here)."""
    if tracking_uri.startswith("sqlite:///"):
        db = Path(tracking_uri[len("sqlite:///"):])
        return f"sqlite:///{db.parent / 'optuna.db'}"
    return f"sqlite:///{folder / 'optuna.db'}"


def open_storage(url: str, heartbeat: int = DEFAULT_HEARTBEAT):
    """Optuna's RDB storage at ``url`` with heartbeats and the retry of stale trials."""

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sqlite = url.startswith("sqlite")
    if url.startswith("sqlite:///") and url != "sqlite:///:memory:":
        Path(url[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    # SQLite: wait for the file's lock rather than fail; and no transaction of pysqlite's
    # own (isolation_level None), so that the one begun below is the only one.
    engine_kwargs: dict[str, Any] = (
        {"connect_args": {"timeout": 60, "isolation_level": None}} if sqlite else {"pool_pre_ping": True})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        for attempt in range(3):
            try:
                storage = RDBStorage(url, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat,
                                     grace_period=4 * heartbeat,
                                     heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback())
                break
            except Exception as exc:  # a bad URL, a missing driver, a server that does not answer
                # Workers starting together on a new database race to create its tables;
                # the loser's second try finds them made.
                if attempt == 2 or "duplicate" not in str(exc).lower() and "exists" not in str(exc).lower():
                    reason = scrub(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, url)
                    raise StorageUnavailable(f"--storage {masked(url)}: {reason}") from None
                time.sleep(1.0 + attempt)
    if sqlite:
        # Optuna's claim reads a trial "FOR UPDATE" and then moves it to RUNNING; SQLite
        # ignores FOR UPDATE and pysqlite begins a transaction only at its first write,
        # so two processes could both read WAITING and both claim it (measured:
        # tests/test_workers.py). BEGIN IMMEDIATE takes SQLite's write lock at the start
        # of every transaction, which makes the read-then-write atomic, as the row lock
        # does on PostgreSQL and MySQL.

        event.listen(storage.engine, "begin", lambda conn: conn.exec_driver_sql("BEGIN IMMEDIATE"))
        storage.engine.dispose()
    return storage


class StorageUnavailable(RuntimeError):
    """The work store could not be opened."""


def open_queue(storage, name: str, cells: list[dict[str, Any]], setup: Callable[[], dict[str, Any]],
               direction: str = "maximize", sampler=None, pruner=None):
    """The Optuna study ``name``: created with ``cells`` queued and ``setup()``'s values
    as its user attributes by the first worker, loaded (once they are there) by the others.

    ``setup`` runs only in the creating worker (it opens the MLflow parent run).
    """

    try:
        study = optuna.create_study(study_name=name, storage=storage, direction=direction, sampler=sampler,
                                    pruner=pruner)
    except optuna.exceptions.DuplicatedStudyError:
        study = None
    if study is None:  # another worker created it: wait for its setup
        study = optuna.load_study(study_name=name, storage=storage, sampler=sampler, pruner=pruner)
        t0 = time.monotonic()
        while "setup_done" not in study.user_attrs:
            if time.monotonic() - t0 > SETUP_WAIT_S:
                raise RuntimeError(f"work store study {name!r}: the worker that created it never finished its setup "
                                   f"(waited {SETUP_WAIT_S:.0f} s); delete the study from the store to start over")
            time.sleep(0.5)
        _use_heartbeat(storage, int(study.user_attrs.get("heartbeat", storage.heartbeat_interval)))
        return study
    try:
        for key, value in setup().items():
            study.set_user_attr(key, value)
        study.set_user_attr("heartbeat", storage.heartbeat_interval)
        for cell in cells:
            study.enqueue_trial(cell)
        study.set_user_attr("setup_done", True)
    except BaseException:  # no half-made study left for the next worker to wait on
        optuna.delete_study(study_name=name, storage=storage)
        raise
    return study


def _use_heartbeat(storage, heartbeat: int) -> None:
    """Every worker of a study beats as its creator does: a worker started with another
    ``--heartbeat`` would judge the others' cells stale too early (or too late)."""
    storage.heartbeat_interval, storage.grace_period = heartbeat, 4 * heartbeat


class Claim:
    """A trial this worker holds: its cell (the queued params). Used as a context
    manager: a heartbeat while inside; leaving it without :meth:`complete` (an
    exception, Ctrl-C) gives the cell back to the queue."""

    def __init__(self, study, trial_id: int) -> None:
        self.study, self.trial_id = study, trial_id
        # The first heartbeat at once: Optuna never counts a RUNNING trial without one
        # as stale, so a worker killed before its first beat would hold the cell forever.
        study._storage.record_heartbeat(trial_id)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: Set when another worker took the cell over (this worker's heartbeats were late).
        self.lost = threading.Event()
        self.frozen = study._storage.get_trial(trial_id)
        self.number = self.frozen.number
        self.cell: dict[str, Any] = trial_cell(self.frozen)
        self.retried_from: int | None = self.frozen.system_attrs.get("failed_trial")

    def __enter__(self) -> Claim:
        storage, interval = self.study._storage, self.study._storage.get_heartbeat_interval()

        def beat() -> None:
            while True:
                with contextlib.suppress(Exception):  # a storage hiccup: the next beat tries again
                    if storage.get_trial(self.trial_id).state.name != "RUNNING":
                        self.lost.set()
                        return
                    storage.record_heartbeat(self.trial_id)
                if self._stop.wait(interval):
                    return

        self._thread = threading.Thread(target=beat, name=f"uavrl-heartbeat-{self.trial_id}", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.study._storage.get_trial(self.trial_id).state.name == "RUNNING":
            _give_back(self.study, self.trial_id)

    def set_user_attr(self, key: str, value: Any) -> None:
        try:
            self.study._storage.set_trial_user_attr(self.trial_id, key, value)
        except optuna.exceptions.UpdateFinishedTrialError:  # taken over meanwhile
            self.lost.set()

    def complete(self, value: float) -> None:
        self._finish("COMPLETE", [float(value)])

    def fail(self) -> None:
        """The work raised: the cell ends FAIL and is not queued again (marked
        ``uavrl.failed``, unlike the FAIL a stop or a takeover leaves beside its copy)."""
        self.set_user_attr("uavrl.failed", True)
        self._finish("FAIL")

    def prune(self) -> None:
        self._finish("PRUNED")

    def _finish(self, state: str, values: list[float] | None = None) -> None:
        if self.lost.is_set():
            return
        try:
            self.study._storage.set_trial_state_values(self.trial_id, TrialState[state], values)
        except optuna.exceptions.UpdateFinishedTrialError:
            # Its heartbeats came late and another worker took it over: that one's result stands.
            print(f"work store: trial {self.number} was taken over by another worker; this worker's "
                  f"{state.lower()} is not recorded", file=sys.stderr)



def trial_cell(trial) -> dict[str, Any]:
    """The cell a work-store trial stands for: its queued (fixed) params, else its params."""
    return dict(trial.system_attrs.get("fixed_params", trial.params))


def _give_back(study, trial_id: int) -> None:
    """The worker stops holding the cell (interrupted, or its work raised): the cell is
    failed and queued again for the next worker, once (a cell whose heartbeat went
    stale was already failed and queued by someone else)."""

    storage = study._storage
    try:
        if not storage.set_trial_state_values(trial_id, TrialState.FAIL):
            return
    except optuna.exceptions.UpdateFinishedTrialError:
        return
    storage.get_heartbeat_stale_trial_callback()(study, storage.get_trial(trial_id))


def _fail_stale(study) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def _pop_waiting(study) -> int | None:
    """Claim a queued cell: one that was begun and given back (a stopped worker's, a dead
    one's) before any new one, then in queue order.

    Optuna's own ``Study._pop_waiting_trial_id`` takes the lowest trial number, and a
    given-back cell is queued again at the end: a study stopped at night would leave its
    half-trained cell (and its checkpoint) until every other cell had run. The claim
    itself is Optuna's: WAITING -> RUNNING, refused if another worker moved it first.
    """

    storage = study._storage
    waiting = storage.get_all_trials(study._study_id, deepcopy=False, states=(TrialState.WAITING,))
    for trial in sorted(waiting, key=lambda t: ("failed_trial" not in t.system_attrs, t.number)):
        try:
            if storage.set_trial_state_values(trial._trial_id, state=TrialState.RUNNING):
                return trial._trial_id
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
    return None


def running(study) -> int:
    return len(study._storage.get_all_trials(study._study_id, deepcopy=False, states=(TrialState.RUNNING,)))


def claims(study, new_trial: Callable[[], int | None] | None = None, poll: float | None = None) -> Iterator[Claim]:
    """The cells this worker works on, one at a time: ``for c in claims(q): with c: ...``.

    Queued cells first; then, if ``new_trial`` is given, the trials it creates (a
    tune's sampler; it returns None when there should be no more). With nothing left to
    take, the worker waits while other workers hold cells, so that it takes over one
    whose worker dies, and stops when none is held.
    """
    poll = poll if poll is not None else float(study._storage.get_heartbeat_interval())
    while True:
        _fail_stale(study)  # dead workers' cells go back to the queue
        trial_id = _pop_waiting(study)
        if trial_id is None and new_trial is not None:
            trial_id = new_trial()
        if trial_id is None:
            if running(study) == 0:
                return
            time.sleep(poll)
            continue
        try:
            claim = Claim(study, trial_id)
        except BaseException:  # its first heartbeat failed: not held, so back to the queue
            _give_back(study, trial_id)
            raise
        yield claim


def work_through(queue, work: Callable[[Claim], None], finish: Callable[[str | None], None], what: str,
                 parent_id: str, new_trial: Callable[[], int | None] | None = None,
                 on_claim: Callable[[], None] | None = None) -> None:
    """One worker's life: claim cells (:func:`claims`) and ``work`` each until none is
    left, then ``finish(status)``, the status the parent MLflow run should end with:
    FINISHED; KILLED on Ctrl-C or SIGTERM, FAILED on an error, but only if no other
    worker holds a cell at that moment (None: the status is left to them).
    ``on_claim`` runs as each cell is taken (the parent run back to RUNNING)."""

    status: str | None = "FAILED"
    main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if main else None  # SIGTERM stops as Ctrl-C does
    try:
        for claim in claims(queue, new_trial):
            with claim:
                if on_claim is not None:
                    on_claim()
                work(claim)
        status = "FINISHED"
    except (KeyboardInterrupt, SystemExit) as exc:
        if isinstance(exc, SystemExit) and exc.code != 130:
            raise
        status = "KILLED" if running(queue) == 0 else None
        print(f"\n{what} interrupted; run it again to resume (parent run {parent_id})", file=sys.stderr)
        raise SystemExit(130) from None
    except BaseException:
        status = "FAILED" if running(queue) == 0 else None
        raise
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        finish(status)


def _raise_interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def spawn_workers(argv: list[str], workers: int) -> int:
    """Run ``workers`` processes of ``uavrl`` ``argv`` (each one worker, its index in
    ``$UAVRL_WORKER``), the torch threads of this machine shared between them; Ctrl-C
    and SIGTERM reach them all.
    Returns the first non-zero exit status, else 0."""

    threads = max(1, (os.cpu_count() or 1) // workers)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    base = int(os.environ.get("UAVRL_WORKER", "0")) * workers  # this machine's own index, if given
    procs: list[subprocess.Popen] = []

    def forward(signum, frame):  # noqa: ARG001
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM if signum == signal.SIGHUP else signum)

    # Each in a session of its own: a Ctrl-C at the terminal reaches only this process,
    # which forwards it once (a second SIGINT would make training stop at once); a
    # closed terminal (SIGHUP) stops them too, at a checkpoint.
    old = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        for i in range(workers):
            procs.append(subprocess.Popen([sys.executable, "-m", "uavrl.cli", *argv, "--workers", "1"],
                                          env=dict(env, UAVRL_WORKER=str(base + i)), start_new_session=True))
        codes = [p.wait() for p in procs]
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return next((c for c in codes if c != 0), 0)
