"""executor=ray (a local instance of 2 CPUs) against the local process pool, in the same run.

Each executor configuration starts one pool (its workers spawned and their worlds built), is
warmed up with two flights per worker, and then flies the same batch of expert flights (one
lap, nominal and noisy tracks) through the pool `closed_loop.run_jobs` uses. The pools of a
comparison stay open side by side and take turns, batch after batch, so each ratio is a median
of ratios of neighbouring batches: this machine's speed drifts by a third within minutes,
and timing the variants one after another swung the scaling figure between 1.4 and 2.4 for the
same code.

- the study's scaling: the local pool's two workers against one (flights inline in this
  process, as a stage with `workers=1` flies them), started pools, goal >= 1.7x. A study flies
  for an hour, so its throughput is the started pool's; the start-up (time to the first
  warm-up flight, 10-20 s) is reported apart. Measured before Ray is started, as a user of
  `executor=local` runs;
- Ray against the local pool, two workers each: with worker start-up (start-up plus one batch;
  Ray's instance started beforehand, as a stage on a cluster joins a running one), goal >= 0.9x,
  and started pools;
- per-unit overhead in ms: a unit that does nothing, through each executor's `imap`;
- a fresh process's way to its first flight (`worker_start`), which every spawned worker and
  stage process pays: PyFlyt's numba-compiled controllers against the plain ones.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from contextlib import ExitStack
from typing import Any

from benchmarks import timing
from pipeline import executor, flight_worker

WORKERS = 2

FIRST_FLIGHT = """
import time
start = time.perf_counter()
{before}
from pipeline import flight_worker
from pipeline.config import as_dict, load_config
plain = as_dict(load_config(["scale=smoke"]))
flight_worker.init_worker(plain, None, {{}}, {{}})
flight_worker.run_fleet(flight_worker.make_jobs(["expert"], [[1.0, 2.0]], 1, 1, seed=7))
print(time.perf_counter() - start)
"""


def _no_world() -> None:
    """A worker with nothing to build (the overhead measurement)."""


def _nothing(unit: int) -> int:
    return unit


def run(plain: dict[str, Any], flights: int = 12, units: int = 400, repeats: int = 3) -> dict:
    import ray

    one_lap = {**plain, "track": {**plain["track"], "laps": 1}}
    settings = {kind: {**one_lap, "executor": kind} for kind in ("local", "ray")}
    levels = [[0.0, 0.0], [1.0, 2.0]]
    jobs = flight_worker.make_jobs(["expert"], levels, flights // len(levels), 1, seed=7)
    warmup = flight_worker.make_jobs(["expert"], levels, WORKERS, 1, seed=8)
    pools: dict[str, Any] = {}
    first: dict[str, float] = {}  # seconds to a fresh pool's first flight
    started: dict[str, float] = {}  # seconds to the end of its warm-up

    def start(stack: ExitStack, name: str, kind: str, workers: int) -> None:
        begin = time.perf_counter()
        pools[name] = stack.enter_context(
            executor.worker_pool(
                settings[kind],
                workers,
                flight_worker.init_worker,
                (settings[kind], None, {}, {}),
                flight_worker.close_worker,
            )
        )
        for _ in pools[name].imap(flight_worker.run_fleet, flight_worker.fleets(warmup, 1)):
            first[name] = first.get(name) or time.perf_counter() - begin
        started[name] = time.perf_counter() - begin

    def batch_s(name: str) -> float:
        begin = time.perf_counter()
        units = flight_worker.fleets(jobs, 1)
        assert sum(1 for _ in pools[name].imap(flight_worker.run_fleet, units)) == len(jobs)
        return time.perf_counter() - begin

    def take_turns(a: str, b: str) -> tuple[dict[str, float], float]:
        """Median batch seconds of pools a and b, and the median of b's time over a's."""
        times = timing.take_turns({name: lambda n=name: batch_s(n) for name in (a, b)}, repeats)
        medians = {name: statistics.median(t) for name, t in times.items()}
        return medians, timing.median_ratio(times[b], times[a])

    def per_unit(kind: str) -> float:
        """Seconds per unit of a started pool (start-up excluded)."""
        with executor.worker_pool(settings[kind], WORKERS, _no_world, ()) as pool:

            def feed() -> None:
                assert sum(1 for _ in pool.imap(_nothing, range(units))) == units

            return timing.median_seconds(feed, repeats, warmup=1) / units

    overhead = {"local": per_unit("local")}
    with ExitStack() as stack:
        start(stack, "local", "local", WORKERS)
        start(stack, "one_worker", "local", 1)
        scaling_s, two_vs_one = take_turns("local", "one_worker")
        begin = time.perf_counter()
        ray.init(num_cpus=WORKERS, include_dashboard=False, log_to_driver=False)
        ray_init_s = time.perf_counter() - begin
        try:
            start(stack, "ray", "ray", WORKERS)
            ray_s, ray_vs_local = take_turns("ray", "local")
            stack.close()
            overhead["ray"] = per_unit("ray")
        finally:
            ray.shutdown()
    with_start = {  # seconds of a fresh pool: its start-up and warm-up, then one batch
        name: started[name] + batch for name, batch in ray_s.items()
    }
    return {
        "flights_per_s_local": len(jobs) / scaling_s["local"],
        "flights_per_s_one_worker": len(jobs) / scaling_s["one_worker"],
        "flights_per_s_ray": len(jobs) / ray_s["ray"],
        "flights_two_vs_one_workers": two_vs_one,
        "flights_ray_vs_local": with_start["local"] / with_start["ray"],
        "flights_ray_vs_local_started": ray_vs_local,
        "first_flight_s_local": first["local"],
        "first_flight_s_ray": first["ray"],
        "first_flight_s_one_worker": first["one_worker"],
        "unit_overhead_ms_local": 1e3 * overhead["local"],
        "unit_overhead_ms_ray": 1e3 * overhead["ray"],
        "ray_init_s": ray_init_s,
    }


def worker_start(repeats: int = 3) -> dict[str, float]:
    """Seconds from a fresh process's first import to the end of its first flight (one smoke
    expert lap): with PyFlyt's numba-compiled controllers (PyFlyt imported before
    `pipeline.sim`, which compiles them in that process) and with the plain ones that
    `pipeline.sim` imports. The variants take turns; medians over `repeats` rounds."""

    def measure(before: str) -> float:
        script = FIRST_FLIGHT.format(before=before)
        done = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, check=True
        )
        return float(done.stdout.split()[-1])

    times = timing.take_turns(
        {"compiled": lambda: measure("import PyFlyt.core"), "plain": lambda: measure("")},
        repeats,
    )
    return {
        "worker_first_flight_compiled_s": statistics.median(times["compiled"]),
        "worker_first_flight_plain_s": statistics.median(times["plain"]),
        "worker_first_flight_compiled_vs_plain": timing.median_ratio(
            times["compiled"], times["plain"]
        ),
    }


if __name__ == "__main__":
    import json

    from pipeline.config import as_dict, load_config

    print(json.dumps(run(as_dict(load_config())), indent=1))
