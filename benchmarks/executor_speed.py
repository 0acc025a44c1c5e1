"""executor=ray (a local instance of 2 CPUs) against the local process pool, in the same run.

- flights per wall second: the same expert flights (one lap, nominal and noisy tracks) through
  `closed_loop.run_jobs` with two workers each, worker start-up included and Ray's instance
  started beforehand (a stage on a cluster joins a running one); goal >= 0.9x. Beside it the
  time to the first flight (workers started, worlds built) and the rate after it;
- the study's scaling: the local pool's two workers against one (flights inline in this
  process, as a stage with `workers=1` flies them) after the first flight, goal >= 1.7x (a
  study flies for an hour; spawning and building the workers' worlds, about 10 s, is reported
  apart, and with it included for these 12 flights);
- per-unit overhead in ms: a unit that does nothing, through each executor's `imap`.
Medians over repeats.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from benchmarks.timing import median_seconds
from pipeline import closed_loop, executor

WORKERS = 2


def _no_world() -> None:
    """A worker with nothing to build (the overhead measurement)."""


def _nothing(unit: int) -> int:
    return unit


def run(plain: dict[str, Any], flights: int = 12, units: int = 400, repeats: int = 3) -> dict:
    import ray

    one_lap = {**plain, "track": {**plain["track"], "laps": 1}}
    settings = {kind: {**one_lap, "executor": kind} for kind in ("local", "ray")}
    levels = [[0.0, 0.0], [1.0, 2.0]]
    jobs = closed_loop.make_jobs(["expert"], levels, flights // len(levels), 1, seed=7)

    def fly(kind: str, workers: int = WORKERS) -> tuple[float, float]:
        """(seconds to the first flight: workers started and worlds built, seconds in all)."""
        start, first, done = time.perf_counter(), 0.0, 0
        for _ in closed_loop.run_jobs(settings[kind], jobs, workers, None, {}, {}):
            first, done = first or time.perf_counter() - start, done + 1
        assert done == len(jobs)
        return first, time.perf_counter() - start

    def per_unit(kind: str) -> float:
        """Seconds per unit of a started pool (start-up excluded)."""
        with executor.worker_pool(settings[kind], WORKERS, _no_world, ()) as pool:

            def feed() -> None:
                assert sum(1 for _ in pool.imap(_nothing, range(units))) == units

            return median_seconds(feed, repeats, warmup=1) / units

    start = time.perf_counter()
    ray.init(num_cpus=WORKERS, include_dashboard=False, log_to_driver=False)
    ray_init_s = time.perf_counter() - start
    try:
        runs = {kind: [fly(kind) for _ in range(repeats)] for kind in settings}
        runs["one_worker"] = [fly("local", workers=1) for _ in range(repeats)]
        overhead = {kind: per_unit(kind) for kind in settings}
    finally:
        ray.shutdown()
    total = {kind: statistics.median(t for _, t in r) for kind, r in runs.items()}
    first = {kind: statistics.median(f for f, _ in r) for kind, r in runs.items()}
    steady = {
        kind: statistics.median((t - f) / (len(jobs) - 1) for f, t in r) for kind, r in runs.items()
    }
    return {
        "flights_per_s_local": len(jobs) / total["local"],
        "flights_per_s_ray": len(jobs) / total["ray"],
        "flights_ray_vs_local": total["local"] / total["ray"],
        "flights_per_s_one_worker": len(jobs) / total["one_worker"],
        "flights_two_vs_one_workers_with_start": total["one_worker"] / total["local"],
        "flights_two_vs_one_workers": steady["one_worker"] / steady["local"],
        "first_flight_s_one_worker": first["one_worker"],
        "flights_ray_vs_local_after_first": steady["local"] / steady["ray"],
        "first_flight_s_local": first["local"],
        "first_flight_s_ray": first["ray"],
        "unit_overhead_ms_local": 1e3 * overhead["local"],
        "unit_overhead_ms_ray": 1e3 * overhead["ray"],
        "ray_init_s": ray_init_s,
    }


if __name__ == "__main__":
    import json

    from pipeline.config import as_dict, load_config

    print(json.dumps(run(as_dict(load_config())), indent=1))
