"""Stopping a training run cleanly on Ctrl-C or SIGTERM.

A signal asks the loop to stop after the batch in hand (an exception raised inside a
vmapped loss would surface as an unrelated error); the loop then writes a checkpoint
and exits, the run marked KILLED. A second Ctrl-C stops at once, except while a
checkpoint is being written: then it waits for the write to end. One process trains
one run at a time, so the state is this module's (:data:`STOP`).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["STOP", "Interrupted", "stop_point", "handle_signals", "writing"]

#: ``requested``: a stop was asked for; ``writing``: a checkpoint is being written;
#: ``hard``: a second Ctrl-C came during that write.
STOP = {"requested": False, "writing": False, "hard": False}


class Interrupted(Exception):
    """Raised at a stop point once a stop was asked for."""


def stop_point() -> None:
    """Where the loop may stop: raise :class:`Interrupted` if a stop was asked for."""
    if STOP["requested"]:
        raise Interrupted


def _on_signal(signum, frame) -> None:  # noqa: ARG001 - a signal handler's signature
    if STOP["requested"] and signum == signal.SIGINT:
        if STOP["writing"]:
            STOP["hard"] = True
            return
        raise KeyboardInterrupt
    STOP["requested"] = True


@contextlib.contextmanager
def handle_signals() -> Iterator[None]:
    """SIGINT and SIGTERM ask for a stop while inside (on the main thread; elsewhere
    Python lets no handler be set); the handlers of before come back after."""
    STOP.update(requested=False, writing=False, hard=False)
    main = threading.current_thread() is threading.main_thread()
    old = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)} if main else {}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def writing() -> Iterator[None]:
    """A checkpoint being written: a second Ctrl-C waits for it to end."""
    STOP["writing"] = True
    try:
        yield
    finally:
        STOP["writing"] = False
