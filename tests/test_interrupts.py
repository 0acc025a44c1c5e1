"""A stop request whose cleanup hangs still ends the process, non-zero, within the deadline."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

# A process that routes SIGTERM through `Interrupted` and then hangs in its cleanup, as a
# library's cleanup waiting on a lock that the interrupted frame held would.
HANGING_CLEANUP = textwrap.dedent(
    """
    import sys, threading, time
    from pipeline import interrupts
    interrupts.UNWIND_DEADLINE_S = 1.0
    interrupts.install()
    try:
        print("ready", flush=True)
        time.sleep(60)
    finally:
        threading.Event().wait()  # the cleanup never ends
    """
)


def test_a_hanging_cleanup_exits_128_plus_the_signal_at_the_deadline():
    proc = subprocess.Popen(
        [sys.executable, "-c", HANGING_CLEANUP],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready"
    started = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "cleanup did not end within 1 s" in err, err
    assert 0.9 < time.monotonic() - started < 20


# A stop that arrives while the main thread is inside a function of a module named like
# SQLAlchemy's (as a stage is while MLflow writes to its store), or inside multiprocessing's
# Process.start (as a stage is while it launches a worker), lands when that function has
# returned, not inside it.
STOP_INSIDE_A_CALL = textwrap.dedent(
    """
    import os, signal, sys, time
    from pipeline import interrupts
    interrupts.install()
    stand_in_module = {"__name__": sys.argv[1], "time": time}
    exec(
        "def " + sys.argv[2] + "(stop):\\n"
        "    stop()\\n"
        "    until = time.monotonic() + 0.3\\n"
        "    while time.monotonic() < until:\\n"
        "        pass\\n"
        "    return 'committed'\\n",
        stand_in_module,
    )
    result = None
    try:
        result = stand_in_module[sys.argv[2]](lambda: os.kill(os.getpid(), signal.SIGTERM))
        time.sleep(5)
        print("not stopped", flush=True)
    except interrupts.Interrupted:  # printed here: a stop inside print would split its line
        print(result, "stopped after it", flush=True)
    """
)


@pytest.mark.parametrize(
    "module, function, returned",
    [
        ("sqlalchemy.engine.stand_in", "transaction", "committed"),
        ("multiprocessing.process", "start", "committed"),
        ("multiprocessing.process", "join", "None"),  # a wait on a worker is not deferred
    ],
)
def test_a_stop_inside_a_store_call_or_a_launch_lands_after_it_returns(module, function, returned):
    proc = subprocess.run(
        [sys.executable, "-c", STOP_INSIDE_A_CALL, module, function],
        capture_output=True,
        text=True,
    )
    assert proc.stdout.split() == [returned, "stopped", "after", "it"], proc.stderr


# A stop that arrives while a real spawn pool is being built, after its workers are spawned
# (here: as its first handler thread starts), lands once the pool exists, so the stage's
# `finally` terminates it; raised inside, it left a pool nothing terminated, whose handler
# thread started a replacement worker at exit that the interpreter abandoned mid-launch.
STOP_WHILE_A_POOL_IS_BUILT = textwrap.dedent(
    """
    import multiprocessing, os, signal, threading, time
    from pipeline import interrupts
    interrupts.install()
    start = threading.Thread.start
    stop_sent = threading.Event()

    def start_then_stop(thread):
        start(thread)
        if not stop_sent.is_set():
            stop_sent.set()
            os.kill(os.getpid(), signal.SIGTERM)

    pool = None
    try:
        threading.Thread.start = start_then_stop
        pool = multiprocessing.get_context("spawn").Pool(2)
        threading.Thread.start = start
        time.sleep(5)
        print("not stopped", flush=True)
    except interrupts.Interrupted:
        print("built" if pool is not None else "unbuilt", "stopped", flush=True)
    finally:
        threading.Thread.start = start
        if pool is not None:
            pool.terminate()
            pool.join()
    """
)


def test_a_stop_while_a_pool_is_built_lands_after_it_is_built():
    proc = subprocess.run(
        [sys.executable, "-c", STOP_WHILE_A_POOL_IS_BUILT], capture_output=True, text=True
    )
    assert proc.stdout.split() == ["built", "stopped"], proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr


# A stop that lands while a finalizer runs (as multiprocessing's semaphore cleanup does when the
# garbage collector frees a pool's lock) is not swallowed with the finalizer's exception: the
# stage still stops, and the log shows no "Exception ignored" traceback.
STOP_INSIDE_A_FINALIZER = textwrap.dedent(
    """
    import os, signal, time, weakref
    from pipeline import interrupts
    interrupts.install()

    def finalizer():
        os.kill(os.getpid(), signal.SIGTERM)
        until = time.monotonic() + 0.3
        while time.monotonic() < until:
            pass

    class Resource:
        pass

    resource = Resource()
    weakref.finalize(resource, finalizer)
    try:
        del resource
        time.sleep(5)
        print("not stopped", flush=True)
    except interrupts.Interrupted:
        print("stopped after it", flush=True)
    """
)


def test_a_stop_inside_a_finalizer_is_not_swallowed():
    proc = subprocess.run(
        [sys.executable, "-c", STOP_INSIDE_A_FINALIZER], capture_output=True, text=True
    )
    assert proc.stdout.split() == ["stopped", "after", "it"], proc.stderr
    assert "Exception ignored" not in proc.stderr, proc.stderr
