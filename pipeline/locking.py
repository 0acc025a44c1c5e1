"""One writer at a time: an advisory lock file around a stage's outputs (or a store's creation).

Two `make collect` of one scale would otherwise write the same `<name>.h5.tmp`. The lock is
`flock`, so it is released by the kernel when its holder dies, even by SIGKILL: a stale lock
file never blocks anyone.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
from collections.abc import Iterator
from pathlib import Path

from pipeline.errors import BusyError


@contextlib.contextmanager
def exclusive(path: Path, what: str, wait: bool = False) -> Iterator[None]:
    """Hold the lock at `path` for the block. If another process holds it: a one-line error, or
    with `wait`, block until it lets go (for work of seconds that every process must see done)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            raise BusyError(
                f"{what} is in use by {holder} ({path}); wait for it to finish or stop it"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock
