"""End a local worker pool right after both workers' failed inits raised, many times, and time it.

Why this exists: `multiprocessing.Pool.terminate` can wait for ever on the result queue's write
lock when it kills a worker in the middle of writing a result (CPython #96995). A unit that
raises at once from both workers makes that likely: CI's run of
`test_a_worker_whose_init_fails_fails_the_pool_with_its_error[local]` hung once in this way. The
`plain` variant ends the pool as `pipeline.executor` did before (terminate, then join); `stage`
is the pool as it is now, whose end is bounded by `executor.TERMINATE_S`. A try that takes
longer than `--hang-s` is counted as hung and killed. Measured on 2026-12-25 (2 cores, alone,
each try a whole process): plain 10 of 300 hung (5 of 300 in a first run); stage none hung,
2 ended at the bound and the rest within 0.2 s.

    python docs/analysis/pool_terminate.py --tries 300 --hang-s 20
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(PROJECT_ROOT))
from pipeline.executor import TERMINATE_S  # noqa: E402

MESSAGE_CHARS = 100_000  # about as long as the missing-keys error of a CM-VAE's state dict


def failing_init(chars: int) -> None:
    raise RuntimeError("Missing key(s): " + "k" * chars)


def end_a_failed_pool(variant: str) -> None:
    """The timed process: a pool whose workers' inits failed, ended when its first unit raises."""
    from pipeline import executor

    if variant == "plain":

        def plain_close(self: executor._Processes) -> None:
            self.pool.terminate()
            self.pool.join()

        executor._Processes.close = plain_close  # type: ignore[method-assign]
    try:
        with executor.worker_pool({"executor": "local"}, 2, failing_init, (MESSAGE_CHARS,)) as pool:
            list(pool.imap(time.sleep, [0, 0]))
    except RuntimeError:
        return
    raise SystemExit("the failed init did not fail the pool")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tries", type=int, default=40)
    parser.add_argument("--variants", default="plain,stage")
    parser.add_argument("--hang-s", type=float, default=30.0)
    parser.add_argument("--child", choices=["plain", "stage"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        end_a_failed_pool(args.child)
        return
    for variant in args.variants.split(","):
        seconds: list[float] = []
        hung = 0
        for _ in range(args.tries):
            start = time.perf_counter()
            try:
                subprocess.run(
                    [sys.executable, __file__, "--child", variant],
                    capture_output=True,
                    timeout=args.hang_s,
                    check=True,
                )
                seconds.append(time.perf_counter() - start)
            except subprocess.TimeoutExpired:
                hung += 1
        bounded = sum(s >= TERMINATE_S for s in seconds)
        quick = max((s for s in seconds if s < TERMINATE_S), default=0.0)
        print(
            f"{variant}: {hung} of {args.tries} hung, {bounded} ended after the bound "
            f"(>= {TERMINATE_S:g} s), the rest within {quick:.1f} s"
        )


if __name__ == "__main__":
    main()
