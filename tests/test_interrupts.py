"""A stop request whose cleanup hangs still ends the process, non-zero, within the deadline."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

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
