"""Work units of `make collect`: perception shards and expert policy episodes.

Every unit is seeded from (collect.seed, kind, index) alone and returns its arrays, so the
dataset is the same whatever the number of worker processes. Each worker process keeps one
pybullet world and rebuilds its track per unit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.seeding import derive_seed, rng_for
from pipeline.sim.factory import build_expert, build_track, build_world
from pipeline.sim.geometry import gate_in_view, relative_gate_pose
from pipeline.sim.world import RacingWorld

_WORKER: dict[str, Any] = {}


def init_worker(cfg: Mapping[str, Any]) -> None:
    """Pool initializer: one world (and expert) per process."""
    _WORKER["cfg"] = cfg
    _WORKER["world"] = build_world(cfg)
    _WORKER["expert"] = build_expert(cfg)


def close_worker() -> None:
    """Closes this process's world (the inline pool's end)."""
    if "world" in _WORKER:
        _WORKER["world"].close()
    _WORKER.clear()


def _world() -> RacingWorld:
    if "world" not in _WORKER:
        raise RuntimeError("init_worker(cfg) must run in this process first")
    return _WORKER["world"]


# ---------------------------------------------------------------------------- perception
def sample_perception_pose(
    rng: np.random.Generator, gate, spec: Mapping[str, Any], fov_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A camera pose in front of `gate` with the gate in view, or None if the draw is rejected.

    Distance, bearing from the gate's axis, height and tilt are drawn uniformly; the yaw points
    roughly at the gate, within the in-view cone. Returns (position, rpy, gate pose).
    """
    distance = rng.uniform(*spec["distance"])
    bearing = math.radians(rng.uniform(-spec["bearing_deg"], spec["bearing_deg"]))
    height = rng.uniform(*spec["height"])
    position = (
        gate.centre
        - distance * math.cos(bearing) * gate.normal
        + distance * math.sin(bearing) * gate.lateral
        + np.array([0.0, 0.0, height])
    )
    if position[2] < 0.2:
        return None
    to_gate = gate.centre - position
    half_view = 0.5 * fov_rad * spec["in_view"]
    tilt = math.radians(spec["roll_pitch_deg"])
    rpy = np.array(
        [
            rng.uniform(-tilt, tilt),
            rng.uniform(-tilt, tilt),
            math.atan2(to_gate[1], to_gate[0]) + rng.uniform(-half_view, half_view),
        ]
    )
    pose = relative_gate_pose(position, rpy, gate.centre, gate.yaw)
    if not gate_in_view(pose, fov_rad, spec["in_view"]) or abs(pose[3]) > 0.5 * math.pi:
        return None
    return position, rpy, pose


def perception_views(index: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Shard `index`'s camera poses (position, rpy, gate pose), one per image, drawn on its
    own noisy track, which this process's world is reset to.

    Why apart from the rendering: the draws depend on the shard's seed alone, so `make bench`
    can render the very same views with a bare `getCameraImage` beside the whole shard."""
    cfg, world = _WORKER["cfg"], _world()
    spec = cfg["collect"]["perception"]
    seed = cfg["collect"]["seed"]
    rng = rng_for(seed, "perception", index)
    track = build_track(
        cfg,
        spec["radius_noise"],
        spec["height_noise"],
        derive_seed(seed, "perception-track", index),
    )
    world.reset(track, laps=1, seed=derive_seed(seed, "perception-world", index))
    world.park_vehicle()
    fov = math.radians(cfg["sim"]["camera"]["fov_deg"])
    count = min(spec["shard_size"], spec["images"] - index * spec["shard_size"])
    views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    while len(views) < count:
        gate = track.gates[int(rng.integers(len(track.gates)))]
        sample = sample_perception_pose(rng, gate, spec, fov)
        if sample is not None:
            views.append(sample)
    return views


def perception_shard(index: int) -> dict[str, np.ndarray]:
    """`shard_size` images around the gates of one freshly drawn noisy track."""
    world = _world()
    views = perception_views(index)
    return {
        "images": np.stack([world.render_from(position, rpy) for position, rpy, _ in views]),
        "gate_pose": np.asarray([pose for _, _, pose in views], dtype=np.float32),
        "attitude": np.asarray([rpy[:2] for _, rpy, _ in views], dtype=np.float32),
        "episode": np.full(len(views), index, dtype=np.int32),
    }


# ---------------------------------------------------------------------------- policy
@dataclass
class Perturbation:
    """Ornstein-Uhlenbeck noise, switched on and off in random bursts (a two-state chain)."""

    sigma: np.ndarray
    tau_s: float
    on_fraction: float
    burst_s: float
    dt: float
    rng: np.random.Generator

    def __post_init__(self) -> None:
        self.value = np.zeros_like(self.sigma)
        self.on = bool(self.rng.random() < self.on_fraction)

    def sample(self) -> np.ndarray:
        decay = math.exp(-self.dt / self.tau_s)
        self.value = decay * self.value + self.sigma * math.sqrt(
            1 - decay**2
        ) * self.rng.standard_normal(self.sigma.shape)
        if self.on_fraction <= 0.0:
            return np.zeros_like(self.value)
        off_burst = self.burst_s * (1.0 - self.on_fraction) / self.on_fraction
        switch = self.dt / (self.burst_s if self.on else max(off_burst, 1e-9))
        if self.rng.random() < switch:
            self.on = not self.on
        return self.value if self.on else np.zeros_like(self.value)


@dataclass(frozen=True)
class EpisodeSet:
    """A set of expert episodes: its seed stream and the noise of the tracks it flies on.

    The policy set is ("policy", collect.policy noise); each labelled held-out set is
    (heldout name, its level). Every set perturbs the executed command the same way.
    """

    stream: str
    radius_noise: float
    height_noise: float


def policy_episode(task: tuple[EpisodeSet, int]) -> dict[str, Any]:
    """One expert flight on a fresh noisy track, with perturbed executed commands.

    Each frame is labelled with what the expert would command in that state; the command
    actually flown adds the perturbation, so the data covers off-nominal states too.
    """
    episodes, index = task
    cfg, world, expert = _WORKER["cfg"], _world(), _WORKER["expert"]
    spec = cfg["collect"]["policy"]
    seed = cfg["collect"]["seed"]
    stream = episodes.stream
    track = build_track(
        cfg,
        episodes.radius_noise,
        episodes.height_noise,
        derive_seed(seed, f"{stream}-track", index),
    )
    state = world.reset(track, laps=spec["laps"], seed=derive_seed(seed, f"{stream}-world", index))
    expert.reset(track, state.position)
    noise = spec["perturbation"]
    perturbation = Perturbation(
        sigma=np.asarray(noise["sigma"], dtype=np.float64),
        tau_s=noise["tau_s"],
        on_fraction=noise["on_fraction"],
        burst_s=noise["burst_s"],
        dt=1.0 / cfg["sim"]["policy_hz"],
        rng=rng_for(seed, f"{stream}-noise", index),
    )
    columns: dict[str, list] = {
        k: [] for k in ("images", "gate_pose", "commands", "executed", "state")
    }
    while True:
        label = expert.command(state)
        executed = np.clip(
            label + perturbation.sample(), world.sim.command_low, world.sim.command_high
        )
        columns["images"].append(world.render(state))
        columns["gate_pose"].append(world.next_gate_pose(state))
        columns["commands"].append(label)
        columns["executed"].append(executed)
        columns["state"].append(state.as_vector())
        result = world.step(executed)
        state = world.state()
        if result.ending is not None:
            break
    n = len(columns["images"])
    arrays = {
        "images": np.stack(columns["images"]),
        **{
            k: np.asarray(columns[k], dtype=np.float32)
            for k in ("gate_pose", "commands", "executed", "state")
        },
        "episode": np.full(n, index, dtype=np.int32),
        "step": np.arange(n, dtype=np.int32),
    }
    return {
        "arrays": arrays,
        "gates_passed": world.gates_passed,
        "gates_total": world.total_gates,
        "ending": result.ending.value,
    }
