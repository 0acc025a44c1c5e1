"""Collection throughput against the raw simulator in the same run.

- perception: images/s of one worker against bare getCameraImage calls at 64x64 on the same
  shard's own views, in turn (goal >= 0.7; against random views too, which mostly miss the
  gates and rasterise less), on shards of the configured `collect.perception.shard_size` (each
  shard rebuilds its track's world, about 80 ms here, so the shard size is part of what is
  measured);
- policy: simulated s per wall s of expert flights (camera, expert, rules) against PyFlyt
  stepping without a camera (reported, no goal);
- both with two worker processes against one, started pools taking turns (goal >= 1.6x);
- PyFlyt stepping with pybullet calls bound once against pybullet_utils' per-call lookup;
- a frame without the drone's own (never visible) mesh against one with it.
"""

from __future__ import annotations

import functools
import math
import multiprocessing
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pybullet

from benchmarks import timing
from pipeline.data import units
from pipeline.sim.factory import build_track
from pipeline.sim.world import bind_pybullet_calls


def _rate(fn: Callable[[], float]) -> float:
    """Work per second of one call of fn (which returns its work)."""
    start = time.perf_counter()
    return fn() / (time.perf_counter() - start)


def _median_rate(fn: Callable[[], float], repeats: int) -> float:
    return statistics.median(_rate(fn) for _ in range(repeats))


def raw_camera(plain: dict, frames: int, vehicle_drawn: bool = False) -> Callable[[], int]:
    """Bare getCameraImage on the same scene and random poses (view matrices precomputed), set
    up and warmed up: a call renders `frames` and returns that count. `vehicle_drawn` puts
    back the drone's mesh that RacingWorld.hide_vehicle leaves out."""
    world = units._WORKER["world"]
    track = build_track(plain, 0.0, 0.0, seed=0)
    world.reset(track, laps=1, seed=0)
    world.park_vehicle()
    if vehicle_drawn:
        world.set_vehicle_alpha(1.0)
    rng = np.random.default_rng(0)
    views = [
        world.camera.view_matrix(
            np.array([rng.uniform(-8, 8), rng.uniform(-8, 8), 2.0]),
            np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)]),
        )
        for _ in range(frames)
    ]
    return bare_renders(world, views)


def raw_camera_on_shard(shard: int) -> Callable[[], int]:
    """Bare getCameraImage on perception shard `shard`'s own scene and views: what rendering
    its frames costs without the collection around it (a view framed on a gate rasterises
    more than a random one, so random views alone would charge the frames to the collection)."""
    world = units._WORKER["world"]
    views = [
        world.camera.view_matrix(position, rpy)
        for position, rpy, _ in units.perception_views(shard)
    ]
    return bare_renders(world, views)


def bare_renders(world, views: list) -> Callable[[], int]:
    """A warmed-up call that renders every view matrix in `views` and returns their count."""
    cam, client = world.camera, world.aviary

    def run() -> int:
        for view in views:
            client.getCameraImage(
                cam.cfg.width,
                cam.cfg.height,
                view,
                cam.projection,
                renderer=pybullet.ER_TINY_RENDERER,
                flags=pybullet.ER_NO_SEGMENTATION_MASK,
            )
        return len(views)

    run()  # warm-up
    return run


def raw_camera_rate(plain: dict, frames: int, vehicle_drawn: bool = False) -> float:
    return _median_rate(raw_camera(plain, frames, vehicle_drawn), 3)


def raw_physics_rate(steps: int) -> float:
    """Simulated seconds per wall second of PyFlyt stepping alone (no camera, no rules)."""
    world = units._WORKER["world"]
    av = world.aviary
    hz = world.sim.control_hz

    def run() -> float:
        av.set_setpoint(0, np.array([3.0, 0.0, 0.2, 0.0]))
        for _ in range(steps):
            av.step()
        return steps / hz

    return _median_rate(run, 3)


def unbound_physics_rate(steps: int) -> float:
    """raw_physics_rate with pybullet_utils' per-call lookup of functions and constants, the
    variant that pipeline.sim.world.bind_pybullet_calls removes (rebound afterwards)."""
    av = units._WORKER["world"].aviary
    for name, value in list(vars(av).items()):
        module_value = getattr(pybullet, name, None)
        if (isinstance(value, functools.partial) and value.func is module_value) or (
            isinstance(value, int) and value == module_value
        ):
            delattr(av, name)
    try:
        return raw_physics_rate(steps)
    finally:
        bind_pybullet_calls(av)


@contextmanager
def started_pool(plain: dict, fn, indices: list, workers: int) -> Iterator[Any]:
    """A pool of `workers` warmed up on fn (imports and numba compilation done)."""
    with multiprocessing.get_context("spawn").Pool(workers, units.init_worker, (plain,)) as pool:
        pool.map(fn, indices[:workers])
        yield pool


def scaling(plain: dict, fn, indices: list, weight, repeats: int) -> float:
    """Work per second of fn over indices with two workers against one, started pools taking
    turns (`timing.take_turns`): the median of one round's ratio."""

    def rate(pool) -> float:
        return _rate(lambda: sum(weight(r) for r in pool.imap(fn, indices)))

    with (
        started_pool(plain, fn, indices, 1) as one,
        started_pool(plain, fn, indices, 2) as two,
    ):
        rates = timing.take_turns({"one": lambda: rate(one), "two": lambda: rate(two)}, repeats)
    return timing.median_ratio(rates["two"], rates["one"])


def run(plain: dict, repeats: int = 3) -> dict[str, Any]:
    spec = plain["collect"]
    plain = {
        **plain,
        "collect": {
            **spec,
            "perception": {**spec["perception"], "images": 10**9},
        },
    }
    units.init_worker(plain)
    policy = plain["collect"]["policy"]
    flights = units.EpisodeSet("policy", policy["radius_noise"], policy["height_noise"])
    units.policy_episode((flights, 10**6))  # numba compilation outside the timings
    drawn_fps = raw_camera_rate(plain, 400, vehicle_drawn=True)
    # in turn with the bare camera (each round sets its scene up again: a shard rebuilds it)
    camera_rounds = timing.take_turns(
        {
            "raw": lambda: _rate(raw_camera(plain, 400)),
            "raw_shard_views": lambda: _rate(raw_camera_on_shard(0)),
            "perception": lambda: _rate(lambda: len(units.perception_shard(0)["images"])),
        },
        repeats,
    )
    perception_fps = statistics.median(camera_rounds["perception"])
    raw_fps = statistics.median(camera_rounds["raw"])
    hz = plain["sim"]["policy_hz"]
    policy_sim = _median_rate(
        lambda: len(units.policy_episode((flights, 0))["arrays"]["images"]) / hz, repeats
    )
    physics_sim = raw_physics_rate(1200)
    physics_unbound = unbound_physics_rate(1200)
    shards = list(range(8))
    episodes = [(flights, i) for i in range(6)]
    perception_scaling = scaling(
        plain, units.perception_shard, shards, lambda r: len(r["images"]), repeats
    )
    policy_scaling = scaling(
        plain, units.policy_episode, episodes, lambda r: len(r["arrays"]["images"]) / hz, repeats
    )
    return {
        "raw_camera_fps": raw_fps,
        "raw_camera_fps_vehicle_drawn": drawn_fps,
        "render_hidden_vs_drawn_vehicle": raw_fps / drawn_fps,
        "perception_fps_one_worker": perception_fps,
        "raw_camera_fps_shard_views": statistics.median(camera_rounds["raw_shard_views"]),
        "perception_vs_raw_camera": timing.median_ratio(
            camera_rounds["perception"], camera_rounds["raw_shard_views"]
        ),
        "perception_vs_raw_camera_random_views": timing.median_ratio(
            camera_rounds["perception"], camera_rounds["raw"]
        ),
        "policy_sim_s_per_wall_s": policy_sim,
        "pyflyt_sim_s_per_wall_s": physics_sim,
        "policy_vs_pyflyt": policy_sim / physics_sim,
        "pyflyt_bound_vs_unbound_calls": physics_sim / physics_unbound,
        "perception_two_vs_one_workers": perception_scaling,
        "policy_two_vs_one_workers": policy_scaling,
    }
