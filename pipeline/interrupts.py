"""SIGTERM and SIGINT as an exception, so that a stopped stage unwinds like Ctrl-C.

Python's default SIGTERM ends the process at once: no `finally`, so the MLflow run stays
RUNNING and worker pools are orphaned. `install` makes both signals raise `Interrupted` where
the stage is; `tracking.stage_run` then marks its run KILLED and `cli.run` exits 128 + signal.
Lightning composes this handler with its own and turns the exception into `SystemExit(1)`,
which `received()` still lets the caller recognise.
"""

from __future__ import annotations

import signal

_received: signal.Signals | None = None


class Interrupted(KeyboardInterrupt):
    """The stage was asked to stop (SIGTERM or SIGINT)."""


def _raise_interrupted(signum: int, frame) -> None:
    global _received
    first = _received is None
    _received = signal.Signals(signum)
    if first:  # a second signal during the unwinding must not cut the cleanup short
        raise Interrupted(_received.name)


def install() -> None:
    """Route SIGTERM and SIGINT through `Interrupted` (main thread only, as Python requires)."""
    global _received
    _received = None
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _raise_interrupted)


def received() -> signal.Signals | None:
    """The signal that stopped this process, if any."""
    return _received
