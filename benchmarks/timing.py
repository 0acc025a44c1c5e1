"""Median wall time of a call, after a warm-up."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def median_seconds(fn: Callable[[], object], repeats: int = 50, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_us(fn: Callable[[], object], repeats: int = 200) -> float:
    return 1e6 * median_seconds(fn, repeats, warmup=10)


def median_ms(fn: Callable[[], object], repeats: int = 50) -> float:
    return 1e3 * median_seconds(fn, repeats)
