"""Silence the banners pybullet and PyFlyt write straight to the process's file descriptors.

They would otherwise interleave with the JSON lines, errors and progress bars the stages print.
"""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def quiet_fd(fd: int):
    stream = sys.stdout if fd == 1 else sys.stderr
    stream.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
            try:
                yield
            finally:
                stream.flush()
                os.dup2(saved, fd)
    finally:
        os.close(saved)


def quiet_stdout():
    return quiet_fd(1)
