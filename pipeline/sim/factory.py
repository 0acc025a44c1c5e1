"""Build the world, tracks and expert from the composed config (plain dicts travel to workers)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pipeline.sim.expert import ExpertConfig, ExpertPilot
from pipeline.sim.track import Track, make_track
from pipeline.sim.world import GateStyle, RacingWorld, SimConfig


def build_world(cfg: Mapping[str, Any], seed: int = 0) -> RacingWorld:
    gate = cfg["track"]["gate"]
    if gate["opening"] <= 0 or gate["bar"] <= 0:
        raise ValueError(f"track.gate.opening and .bar must be positive, got {dict(gate)}")
    style = GateStyle(float(gate["opening"]), float(gate["bar"]), tuple(gate["color"]))
    return RacingWorld(SimConfig.from_cfg(cfg["sim"]), style, seed=seed)


def build_expert(cfg: Mapping[str, Any]) -> ExpertPilot:
    command = cfg["sim"]["command"]
    return ExpertPilot(
        ExpertConfig(**cfg["expert"]), np.asarray(command["low"]), np.asarray(command["high"])
    )


def build_track(
    cfg: Mapping[str, Any], radius_noise: float, height_noise: float, seed: int
) -> Track:
    track = cfg["track"]
    return make_track(
        num_gates=int(track["num_gates"]),
        radius=float(track["radius"]),
        height=float(track["height"]),
        radius_noise=float(radius_noise),
        height_noise=float(height_noise),
        seed=seed,
    )


def check_world(cfg: Mapping[str, Any], levels: list[tuple[float, float]]) -> None:
    """Every world setting a flight needs, checked without building the world: ValueError
    naming the setting (stages turn it into a one-line ConfigError before any work)."""
    SimConfig.from_cfg(cfg["sim"])
    build_expert(cfg)
    gate = cfg["track"]["gate"]
    if gate["opening"] <= 0 or gate["bar"] <= 0:
        raise ValueError(f"track.gate.opening and .bar must be positive, got {dict(gate)}")
    if int(cfg["track"]["laps"]) < 1:
        raise ValueError(f"track.laps must be at least 1, got {cfg['track']['laps']}")
    for radius_noise, height_noise in levels:
        build_track(cfg, radius_noise, height_noise, seed=0)
