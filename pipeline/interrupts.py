"""SIGTERM and SIGINT as an exception, so that a stopped stage unwinds like Ctrl-C.

Python's default SIGTERM ends the process at once: no `finally`, so the MLflow run stays
RUNNING and worker pools are orphaned. `install` makes both signals raise `Interrupted` where
the stage is; `tracking.stage_run` then marks its run KILLED and `cli.run` exits 128 + signal.
Lightning composes this handler with its own and turns the exception into `SystemExit(1)`,
which `received()` still lets the caller recognise.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

# Why a deadline: the unwinding runs other libraries' cleanup (MLflow joins its
# system-metrics thread without a timeout), and an exception raised at an arbitrary point can
# leave a lock held that such cleanup then waits on for ever (seen once in 20 fault-test stops
# of train-ensemble). Past the deadline the process exits as a hard kill would, and the next
# stage run of the scale marks its run KILLED; files are only ever renamed once complete.
UNWIND_DEADLINE_S = 30.0

_received: signal.Signals | None = None


class Interrupted(KeyboardInterrupt):
    """The stage was asked to stop (SIGTERM or SIGINT)."""


def _raise_interrupted(signum: int, frame) -> None:
    global _received
    first = _received is None
    _received = signal.Signals(signum)
    if first:  # a second signal during the unwinding must not cut the cleanup short
        deadline = threading.Timer(UNWIND_DEADLINE_S, _exit_now, (_received,))
        deadline.daemon = True
        deadline.start()
        raise Interrupted(_received.name)


def _exit_now(signum: signal.Signals) -> None:
    print(
        f"error: stopped by {signum.name}; its cleanup did not end within {UNWIND_DEADLINE_S:g} s, "
        "so the process exits now: the next stage run marks its MLflow run KILLED, and nothing "
        "half-written was kept: run the same command again to resume or redo it",
        file=sys.stderr,
        flush=True,
    )
    os._exit(128 + int(signum))


def install() -> None:
    """Route SIGTERM and SIGINT through `Interrupted` (main thread only, as Python requires)."""
    global _received
    _received = None
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _raise_interrupted)


def received() -> signal.Signals | None:
    """The signal that stopped this process, if any."""
    return _received
