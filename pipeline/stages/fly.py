"""Fly a pilot on seeded tracks; one JSON line per track, then a summary line.

Usage: python -m pipeline.stages.fly fly.pilot=expert track.radius_noise=1.5 \
           track.height_noise=2.5 fly.tracks=10 [fly.plot=flights.png]
Track k uses seed fly.seed + k, so every pilot sees the same tracks.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig

from pipeline import cli
from pipeline.choices import Pilot
from pipeline.config import ConfigError, as_dict, load_config
from pipeline.seeding import derive_seed
from pipeline.sim.env import DroneRacingEnv, expert_policy
from pipeline.sim.factory import check_world
from pipeline.sim.plots import plot_flights
from pipeline.sim.rollout import Flight, fly

PILOTS: dict[str, Callable[[DictConfig], object]] = {Pilot.expert: lambda cfg: expert_policy()}


def main(overrides: list[str]) -> list[Flight]:
    """Fly `pilot` (see PILOTS) on `fly.tracks` seeded tracks at the configured noise level."""
    cfg = load_config(overrides)
    if cfg.fly.tracks < 1:
        raise ConfigError(f"fly.tracks must be at least 1, got {cfg.fly.tracks}")
    try:
        check_world(as_dict(cfg), [(cfg.track.radius_noise, cfg.track.height_noise)])
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    env = DroneRacingEnv(as_dict(cfg))
    policy = PILOTS[cfg.fly.pilot](cfg)
    flights, tracks = [], []
    try:
        for k in range(cfg.fly.tracks):
            track_seed = cfg.fly.seed + k
            flight = fly(env, policy, track_seed, derive_seed(track_seed, "episode"))
            flights.append(flight)
            tracks.append(env.track)
            print(json.dumps({"track": k, **flight.summary()}), flush=True)
    finally:
        env.close()
    total = env.laps * cfg.track.num_gates
    print(
        json.dumps(
            {
                "summary": True,
                "pilot": cfg.fly.pilot,
                "radius_noise": env.radius_noise,
                "height_noise": env.height_noise,
                "tracks": len(flights),
                "gates_max": total,
                "gates_mean": sum(f.gates_passed for f in flights) / len(flights),
                "finished": sum(f.gates_passed == total for f in flights),
                "crashes": sum(f.crashed for f in flights),
            }
        ),
        flush=True,
    )
    if cfg.fly.plot:
        noise = f"({env.radius_noise}, {env.height_noise})"
        title = f"{cfg.fly.pilot}, noise {noise}, track seed {cfg.fly.seed}"
        plot_flights(
            [(title, tracks[0], [(cfg.fly.pilot, flights[0].positions)])],
            cfg.track.gate.opening,
            Path(cfg.fly.plot),
        )
    return flights


if __name__ == "__main__":
    cli.run(main)
