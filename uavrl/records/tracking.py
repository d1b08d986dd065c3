"""Everything MLflow, behind a small interface.

Written on ``mlflow.MlflowClient`` rather than torchrl's ``MLFlowLogger``, which
makes no nested runs, cannot resume a run and needs omegaconf for its params.

A run is created (or reopened) synchronously, after a quick check that the
tracking server answers; everything logged afterwards goes through an ordered
queue that one background thread delivers (:class:`_Sender`), so a tracking
server that goes away costs the training loop no time: the points wait and reach
the server when it is back. MLflow's own asynchronous logging
(``log_batch(synchronous=False)``) falls short here: it drops a batch once
MLflow's HTTP retries are spent, and it cannot hand what is still undelivered to
a checkpoint or to a file on disk. What is undelivered when a run ends is written
to ``spool_path`` and delivered by ``uavrl train --resume RUN``.
"""

from __future__ import annotations

import base64
import functools
import json
import logging
import math
import os
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit, urlunsplit

from mlflow.entities import Metric, Param, RunTag
from mlflow.exceptions import MlflowException, RestException
from mlflow.tracking import MlflowClient

from uavrl.records.checkpoint import atomic_write
from uavrl.records.urls import masked, scrub

__all__ = [
    "Tracker",
    "NullTracker",
    "TrackingUnavailable",
    "check_tracking_server",
    "make_tracker",
    "default_tracking_uri",
    "git_commit",
    "run_url",
]

DEFAULT_URI = "sqlite:///mlflow.db"

#: An operation on the run: ``[kind, payload]``, JSON-able (it goes into checkpoints
#: and the spool file). Kinds: ``metrics`` ([key, value, timestamp_ms, step] rows),
#: ``tags`` ({key: value}), ``artifact`` ([local path, artifact dir]), ``dict``
#: ([data, artifact file]), ``terminate`` (status).
Op = list


class TrackingUnavailable(RuntimeError):
    """The tracking server does not answer; the message is one line naming the URI."""


def default_tracking_uri(explicit: str | None = None) -> str:
    """``explicit``, else ``$MLFLOW_TRACKING_URI``, else a SQLite store in the working folder."""
    return explicit or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_URI


def _is_http(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def _health_request(uri: str) -> urllib.request.Request:
    """``GET <uri>/health``; user info in the URI goes as HTTP basic auth, as MLflow's own
    client sends it (urllib would read it as part of the host name)."""

    parts = urlsplit(uri.rstrip("/"))
    headers = {}
    if parts.username is not None:
        token = f"{unquote(parts.username)}:{unquote(parts.password or '')}".encode()
        headers["Authorization"] = "Basic " + base64.b64encode(token).decode()
        parts = parts._replace(netloc=parts.netloc.rsplit("@", 1)[1])
    return urllib.request.Request(urlunsplit(parts._replace(path=parts.path + "/health")), headers=headers)


def check_tracking_server(uri: str, timeout: float = 5.0) -> None:
    """Raise :class:`TrackingUnavailable` unless an ``http(s)`` tracking server answers ``/health``.

    One request with a short timeout, instead of MLflow's retries (minutes); local
    stores (``sqlite:``, folders) are not checked.
    """
    if not _is_http(uri):
        return
    try:
        with urllib.request.urlopen(_health_request(uri), timeout=timeout) as r:
            if r.status == 200:
                return
            reason = f"HTTP {r.status}"
    except urllib.error.HTTPError as exc:
        reason = f"HTTP {exc.code}"
    except (OSError, ValueError) as exc:
        reason = str(getattr(exc, "reason", exc))
    raise TrackingUnavailable(
        f"tracking server {masked(uri)} does not answer ({scrub(reason, uri)}): start it (mlflow server --host ... --port ...) "
        "or point MLFLOW_TRACKING_URI / tracking.tracking_uri at one that runs"
    )


def prepare_tracking_store(uri: str) -> None:
    """Create (or migrate) a local database store's tables now, in this process.

    MLflow makes an SQL store's tables when a client first opens it; several worker
    processes opening one new SQLite file at once race in that migration and all but
    one fail (alembic's batch table copy). ``--workers`` calls this before it spawns
    them. Servers (``http(s)``) make their own tables: nothing to do.
    """
    if _is_http(uri) or "://" not in uri or uri.startswith("file:"):
        return

    MlflowClient(uri).search_experiments(max_results=1)


def run_url(uri: str, experiment_id: str, run_id: str) -> str | None:
    """The run's page in the MLflow UI of an ``http(s)`` tracking server; None for local stores."""
    if not _is_http(uri):
        return None
    return f"{masked(uri).rstrip('/')}/#/experiments/{experiment_id}/runs/{run_id}"


@functools.cache
def git_commit() -> str:
    """The commit of the checkout this process's code came from, read once, on the first
    call: a long-lived study worker keeps the code it started with, whatever the checkout
    moves on to, so its cells are tagged with that (``run_study`` reads it at the start)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=False, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


class NullTracker:
    """Tracking turned off: every call does nothing."""

    run_id: str | None = None
    uri: str | None = None
    experiment_id: str | None = None

    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def set_tags(self, tags: Mapping[str, Any], now: bool = False) -> None: ...
    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None: ...
    def flush(self) -> None: ...
    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None: ...
    def log_dict(self, data: Any, name: str) -> None: ...
    def pending(self) -> list[Op]:
        return []
    def replay(self, ops: Iterable[Op]) -> None: ...
    def skip_logged_points(self) -> int:
        return 0
    def finish(self, status: str | None = "FINISHED", timeout: float = 0.0, after_checkpoint: str = "") -> bool:
        return True
    def url(self) -> str | None:
        return None


def _permanent(exc: BaseException) -> bool:
    """Whether a failed delivery would fail again however often it is tried.

    A missing local file, or an answer of the server in 4xx (but 429, too many
    requests): permanent. A connection that fails, a timeout, a 5xx, a locked
    SQLite file: transient (MLflow wraps failed connections as INTERNAL_ERROR, 500).
    """

    if isinstance(exc, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        return True
    if isinstance(exc, RestException):
        status = exc.get_http_status_code()
        return 400 <= status < 500 and status != 429
    if isinstance(exc, MlflowException):  # a local store's refusals
        return exc.error_code in ("INVALID_PARAMETER_VALUE", "RESOURCE_DOES_NOT_EXIST", "BAD_REQUEST", "INVALID_STATE")
    return False


class _Sender:
    """Delivers ops to MLflow in order, from one daemon thread; retries until delivered.

    ``send(op)`` raises on failure; the op stays first in the queue and is tried
    again after a backoff (1 s doubling to 10 s). MLflow's own HTTP retries
    (``MLFLOW_HTTP_REQUEST_MAX_RETRIES``...) run inside each try.
    """

    def __init__(self, send: Callable[[Op], None], describe: str) -> None:
        self._send = send
        self._describe = describe
        self._ops: deque[Op] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.down_since: float | None = None
        self._thread = threading.Thread(target=self._loop, name="uavrl-tracking", daemon=True)
        self._thread.start()

    def put(self, op: Op) -> None:
        with self._cond:
            self._ops.append(op)
            self._cond.notify_all()

    def snapshot(self) -> list[Op]:
        with self._cond:
            return [list(op) for op in self._ops]

    def wait(self, timeout: float) -> bool:
        """Wait until every op is delivered (True) or ``timeout`` seconds pass (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._ops, timeout=timeout)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _loop(self) -> None:
        backoff = 1.0
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._ops or self._closed)
                if not self._ops:
                    return
                op = self._ops[0]
            try:
                self._send(op)
            except Exception as exc:  # noqa: BLE001 - every failure is sorted below
                if _permanent(exc):
                    # Sending it again cannot help (a removed file, a request the server
                    # refuses): drop it rather than hold back everything queued behind it.
                    print(f"\ntracking: {op[0]} dropped, the server refuses it: {str(exc)[:300]}", file=sys.stderr)
                    with self._cond:
                        self._ops.popleft()
                        self._cond.notify_all()
                    continue
                if self.down_since is None:
                    self.down_since = time.monotonic()
                    print(
                        f"\ntracking: {self._describe} unreachable ({type(exc).__name__}); training goes on, "
                        "metric points wait for it",
                        file=sys.stderr,
                    )
                time.sleep(backoff)
                backoff = min(2 * backoff, 10.0)
                continue
            backoff = 1.0
            with self._cond:
                self._ops.popleft()
                left = len(self._ops)
                self._cond.notify_all()
            if self.down_since is not None:
                print(
                    f"\ntracking: {self._describe} is back after {time.monotonic() - self.down_since:.0f} s; "
                    f"{left} operations still to send",
                    file=sys.stderr,
                )
                self.down_since = None


class Tracker:
    """One MLflow run: created, or resumed by id; optionally nested under a parent.

    Args:
        experiment: experiment name (created if missing).
        run_name: name of a new run.
        tracking_uri: the store; default :func:`default_tracking_uri`.
        run_id: reopen this run instead of creating one.
        parent_run_id: nest a new run under this one.
        spool_path: where :meth:`finish` writes what it could not deliver.
    """

    def __init__(
        self,
        experiment: str = "uavrl",
        run_name: str | None = None,
        tracking_uri: str | None = None,
        run_id: str | None = None,
        parent_run_id: str | None = None,
        spool_path: str | Path | None = None,
    ) -> None:
        os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

        self.uri = default_tracking_uri(tracking_uri)
        if masked(self.uri) != self.uri:  # MLflow would print the run's URL with its password; ours is masked
            os.environ["MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT"] = "true"
        check_tracking_server(self.uri)
        self.client = MlflowClient(tracking_uri=self.uri)
        self.spool_path = Path(spool_path) if spool_path else None
        self._points: list[list[Any]] = []
        self._skip: dict[str, int] = {}
        if run_id is not None:
            run = self.client.get_run(run_id)
            self.run_id = run.info.run_id
            self.client.update_run(self.run_id, status="RUNNING")
        else:
            exp = self.client.get_experiment_by_name(experiment)
            if exp is None:
                # Tell MLflow 3's UI this is model training, so it opens on the runs
                # table rather than the GenAI tracing pages.
                exp_id = self.client.create_experiment(experiment, tags={"mlflow.experimentKind": "custom_model_development"})
            else:
                exp_id = exp.experiment_id
            tags = {"mlflow.parentRunId": parent_run_id} if parent_run_id else {}
            run = self.client.create_run(exp_id, run_name=run_name, tags=tags)
            self.run_id = run.info.run_id
        self.experiment_id = run.info.experiment_id
        # MLflow's HTTP client logs every retry through urllib3 (a warning a second
        # during an outage); the sender says so once instead. Process-wide, as the
        # logger is.
        logging.getLogger("urllib3.connectionpool").setLevel(logging.ERROR)
        self._sender = _Sender(self._deliver, f"tracking server {masked(self.uri)}")

    # -- params (synchronous: only at the start of a run) ----------------------
    def log_params(self, params: Mapping[str, Any]) -> None:
        items = [Param(str(k), str(v)[:6000]) for k, v in params.items()]
        existing = self.client.get_run(self.run_id).data.params
        items = [p for p in items if p.key not in existing]
        for i in range(0, len(items), 100):
            self.client.log_batch(self.run_id, params=items[i : i + 100])

    # -- everything else goes through the queue ---------------------------------
    def set_tags(self, tags: Mapping[str, Any], now: bool = False) -> None:
        """Queue ``tags``; with ``now``, send them before returning (the run's identity:
        what a study or ``--resume`` looks the run up by)."""
        op = ["tags", {str(k): str(v) for k, v in tags.items()}]
        if now:
            self._deliver(op)
        else:
            self._sender.put(op)

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        """Hold ``metrics`` at ``step`` until :meth:`flush` (NaN and infinities dropped)."""
        now = int(time.time() * 1000)
        for k, v in metrics.items():
            v = float(v)
            if math.isfinite(v) and int(step) > self._skip.get(k, -1):
                self._points.append([k, v, now, int(step)])

    def flush(self) -> None:
        """Queue the held points for delivery (one ``log_batch`` per 1000)."""
        while self._points:
            chunk, self._points = self._points[:1000], self._points[1000:]
            self._sender.put(["metrics", chunk])

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self._sender.put(["artifact", [str(Path(path).resolve()), artifact_path]])

    def log_dict(self, data: Any, name: str) -> None:
        self._sender.put(["dict", [json.loads(json.dumps(data, default=float)), name]])

    def _deliver(self, op: Op) -> None:
        kind, payload = op
        if kind == "metrics":
            # The same (key, value, timestamp, step) twice is stored once by MLflow's
            # SQL store, so a batch sent again after a lost answer is harmless.
            self.client.log_batch(self.run_id, metrics=[Metric(k, v, t, s) for k, v, t, s in payload])
        elif kind == "tags":
            self.client.log_batch(self.run_id, tags=[RunTag(k, v) for k, v in payload.items()])
        elif kind == "artifact":
            self.client.log_artifact(self.run_id, payload[0], payload[1])
        elif kind == "dict":
            self.client.log_dict(self.run_id, payload[0], payload[1])
        elif kind == "terminate":
            self.client.set_terminated(self.run_id, status=payload)
        else:  # pragma: no cover - ops are made here
            raise ValueError(f"unknown tracking op {kind!r}")

    # -- what is not delivered yet -------------------------------------------
    def pending(self) -> list[Op]:
        """The ops not yet delivered (held points included), JSON-able, oldest first."""
        ops = self._sender.snapshot()
        if self._points:
            ops.append(["metrics", [list(p) for p in self._points]])
        return ops

    def replay(self, ops: Iterable[Op]) -> None:
        """Queue ops saved by :meth:`pending` (a checkpoint's or a spool file's), points
        already in MLflow left out, and the earlier process's end of the run too (the
        run goes on)."""
        for kind, payload in ops:
            if kind == "terminate":
                continue
            if kind == "metrics":
                payload = [p for p in payload if p[3] > self._skip.get(p[0], -1)]
                if not payload:
                    continue
            self._sender.put([kind, payload])

    def skip_logged_points(self) -> int:
        """From now on, drop points at steps this run already has in MLflow.

        For a resumed (or restarted) run that repeats the same steps exactly: the
        points its earlier process delivered after its last checkpoint come again
        with the same values; each (key, step) stays in MLflow once. Returns how
        many keys the run already has.
        """
        run = self.client.get_run(self.run_id)
        for key in run.data.metrics:
            history = self.client.get_metric_history(self.run_id, key)
            if history:
                self._skip[key] = max(m.step for m in history)
        return len(self._skip)

    def url(self) -> str | None:
        return run_url(self.uri, self.experiment_id, self.run_id)

    def finish(self, status: str | None = "FINISHED", timeout: float = 30.0, after_checkpoint: str = "") -> bool:
        """End the run as FINISHED, FAILED or KILLED once everything queued is delivered
        (``status=None``: deliver, and leave the run's status to another process).

        Waits at most ``timeout`` seconds. Returns False when the server could not
        be reached by then: what is left is written to ``spool_path`` (if set) for
        ``uavrl train --resume`` to deliver, stamped with ``after_checkpoint`` (the id
        of the last checkpoint, whose undelivered ops it contains).
        """
        self.flush()
        if status is not None:
            self._sender.put(["terminate", status])
        delivered = self._sender.wait(timeout)
        self._sender.close()
        if delivered:
            if self.spool_path is not None and self.spool_path.exists():
                self.spool_path.unlink()
            return True
        if self.spool_path is not None:
            write_spool(self.spool_path, self.pending(), after_checkpoint)
        return False


def write_spool(path: Path, ops: list[Op], after_checkpoint: str = "") -> None:
    """Write undelivered ops as JSON, atomically (:func:`uavrl.records.checkpoint.atomic_write`)."""

    body = json.dumps({"after_checkpoint": after_checkpoint, "ops": ops}).encode()
    atomic_write(path, lambda f: f.write(body))


def read_spool(path: Path) -> dict[str, Any] | None:
    """A spool file's ``{"after_checkpoint": id, "ops": [...]}``, or None where there is none."""
    return json.loads(Path(path).read_text()) if Path(path).is_file() else None


def make_tracker(enabled: bool, **kwargs: Any) -> Tracker | NullTracker:
    return Tracker(**kwargs) if enabled else NullTracker()
