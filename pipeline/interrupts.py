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
from collections.abc import Callable
from types import FrameType

# Why a deadline: the unwinding runs other libraries' cleanup (MLflow joins its
# system-metrics thread without a timeout), and an exception raised at an arbitrary point can
# leave a lock held that such cleanup then waits on for ever (seen in the fault tests of
# train-ensemble: a stop inside a database call, now deferred, below). Past the deadline the
# process exits as a hard kill would, and the next stage run of the scale marks its run
# KILLED; files are only ever renamed once complete.
UNWIND_DEADLINE_S = 30.0

# Why a stop waits for the tracking store: raised inside a database call, the exception leaves
# SQLAlchemy's transaction half done, and MLflow's cleanup (closing the run, the system-metrics
# thread) then waits on the database's lock until the deadline: a SIGTERM while a stage wrote
# to its sqlite store left the run RUNNING after a 30 s hang in 5 of 10 tries. The stop is
# delivered again every REDELIVER_S until the main thread is out of the store's code (and, below,
# out of a worker's launch).
STORE_MODULES = ("sqlalchemy", "alembic", "mlflow.store")
REDELIVER_S = 0.01

# Why a stop also waits for a worker's launch: raised inside multiprocessing's Process.start,
# after the child is spawned but before its preparation data is written to it, the exception
# leaves a child that reads an empty pipe and dies printing a traceback (`EOFError: Ran out of
# input`). The same traceback follows a stop inside Pool.__init__ after its workers are
# spawned (seen in CI after the first case was fixed): the half-built pool is never terminated,
# so at exit multiprocessing ends its daemonic workers, the pool's worker-handler thread
# (already running) starts replacements, and the exiting interpreter abandons them mid-launch.
# Both take milliseconds. `docs/analysis/stop_pool_builds.py` counts such stops.
LAUNCH_FUNCTIONS = (("multiprocessing.process", "start"), ("multiprocessing.pool", "__init__"))

_received: signal.Signals | None = None
_raised = False
_previous_unraisablehook: Callable[[sys.UnraisableHookArgs], None] = sys.unraisablehook


class Interrupted(KeyboardInterrupt):
    """The stage was asked to stop (SIGTERM or SIGINT)."""


def _must_wait(frame: FrameType | None) -> bool:
    """Whether the interrupted thread is inside the tracking store's database code or a
    worker's launch, where an exception would leave either half done."""
    while frame is not None:
        module = frame.f_globals.get("__name__", "")
        if any(module == name or module.startswith(f"{name}.") for name in STORE_MODULES):
            return True
        if (module, frame.f_code.co_name) in LAUNCH_FUNCTIONS:
            return True
        frame = frame.f_back
    return False


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    global _received, _raised
    if _received is None:
        _received = signal.Signals(signum)
        deadline = threading.Timer(UNWIND_DEADLINE_S, _exit_now, (_received,))
        deadline.daemon = True
        deadline.start()
    if _raised:  # a second signal during the unwinding must not cut the cleanup short
        return
    if _must_wait(frame):
        _deliver_again()
        return
    _raised = True
    raise Interrupted(_received.name)


def _deliver_again() -> None:
    assert _received is not None
    again = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), _received))
    again.daemon = True
    again.start()


def _unless_a_swallowed_stop(unraisable: sys.UnraisableHookArgs) -> None:
    """Python swallows an exception raised inside a finalizer or `__del__` (it only prints
    "Exception ignored in"), so a stop that landed in one would be lost and the stage would run
    on: it is delivered again instead (seen in `docs/analysis/stop_pool_builds.py`)."""
    global _raised
    if isinstance(unraisable.exc_value, Interrupted):
        _raised = False
        _deliver_again()
        return
    _previous_unraisablehook(unraisable)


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
    global _received, _raised, _previous_unraisablehook
    _received, _raised = None, False
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _raise_interrupted)
    if sys.unraisablehook is not _unless_a_swallowed_stop:
        _previous_unraisablehook = sys.unraisablehook
        sys.unraisablehook = _unless_a_swallowed_stop


def received() -> signal.Signals | None:
    """The signal that stopped this process, if any."""
    return _received
