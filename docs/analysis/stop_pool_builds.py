"""Stop a process that builds and ends worker pools at random moments, and count bad stops.

Why this exists: the fault tests stop a real stage at a few drawn moments, so a stop that goes
wrong once in 25 shows up as a rare CI failure. This loop builds spawn pools the way
`pipeline.executor` does (with `pipeline.interrupts` installed), sends SIGTERM at a seeded
random moment, and counts the stops that did not end as they must: exit 143 and no traceback
from the process or its workers in the log (it exits 1 if any did). Measured on 2026-12-21
(2 cores, alone), the same seeded moments for both: at 87d819a 3 bad stops of 40 with
`--seed 1` (two EOFErrors from an abandoned worker, one stop swallowed in a finalizer) and 5
of 150 with `--seed 5`; with the pool deferral and the finalizer hook 0 of 40 and 0 of 150
(`--seed 0` found none in 40 at 87d819a: the rate is about one in 25).

    python docs/analysis/stop_pool_builds.py --stops 150 --seed 5
"""

from __future__ import annotations

import argparse
import multiprocessing
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[2]
POOLS_PER_PROCESS = 100


def _init(_: int) -> None:
    pass


def _unit(index: int) -> int:
    time.sleep(0.01)
    return index


def build_pools() -> None:
    """The stopped process: pools built, used and terminated, until the stop lands."""
    sys.path.insert(0, str(PROJECT_ROOT))
    from pipeline import interrupts

    interrupts.install()
    try:
        for _ in range(POOLS_PER_PROCESS):
            pool = multiprocessing.get_context("spawn").Pool(2, _init, (1,))
            try:
                list(pool.imap(_unit, range(4)))
            finally:
                pool.terminate()
                pool.join()
    except interrupts.Interrupted:
        sys.exit(128 + signal.SIGTERM)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stops", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        build_pools()
        return
    draw = random.Random(args.seed)
    bad = 0
    for stop in range(args.stops):
        proc = subprocess.Popen(
            [sys.executable, __file__, "--child"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        time.sleep(draw.uniform(0.3, 3.0))
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)  # until the workers, sharing the pipe, end too
        log = out.decode()
        if proc.returncode != 128 + signal.SIGTERM or "Traceback" in log:
            bad += 1
            print(f"stop {stop}: exit {proc.returncode}\n{log}", flush=True)
    print(f"{bad} bad stops of {args.stops}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
