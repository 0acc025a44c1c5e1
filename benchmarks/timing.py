"""Median wall time of a call, after a warm-up; variants measured in turn."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping, Sequence


def median_seconds(fn: Callable[[], object], repeats: int = 50, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_ms(fn: Callable[[], object], repeats: int = 50) -> float:
    return 1e3 * median_seconds(fn, repeats)


def take_turns(variants: Mapping[str, Callable[[], float]], repeats: int) -> dict[str, list[float]]:
    """Each variant's measurement over `repeats` rounds, every variant once per round in turn.

    This machine's speed drifts by a third within minutes, so variants timed one after another
    differ by when they ran; ratios of the same round (`median_ratio`) compare neighbours.
    """
    out: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, measure in variants.items():
            out[name].append(measure())
    return out


def median_ratio(numerators: Sequence[float], denominators: Sequence[float]) -> float:
    """The median over rounds of one round's ratio."""
    return statistics.median(n / d for n, d in zip(numerators, denominators, strict=True))


def median_seconds_in_turns(
    calls: Mapping[str, Callable[[], object]], repeats: int = 200, rounds: int = 3
) -> dict[str, list[float]]:
    """Each call's median seconds over `repeats` calls, per round, the calls taking turns."""
    return take_turns(
        {
            name: (lambda fn=fn: median_seconds(fn, repeats, warmup=10))
            for name, fn in calls.items()
        },
        rounds,
    )
