"""Fly a TorchRL policy on seeded tracks, one or a fleet in lockstep, and summarise the flights."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDict

from pipeline.sim.env import DroneRacingEnv, RacingFleet, ending_from_code
from pipeline.sim.world import Ending


@dataclass(frozen=True)
class Flight:
    track_seed: int
    episode_seed: int
    gates_passed: int
    ending: Ending | None  # None: the rollout stopped before any race rule ended it
    sim_time_s: float
    lap_time_s: float | None  # mean time of the completed laps, None before one lap
    command_change: float  # mean |command_t - command_t-1|, summed over components
    positions: np.ndarray = field(repr=False)
    commands: np.ndarray = field(repr=False)

    @property
    def crashed(self) -> bool:
        return self.ending in (Ending.CRASH, Ending.LEFT_ARENA)

    @property
    def ending_name(self) -> str:
        return "unfinished" if self.ending is None else self.ending.value

    def summary(self) -> dict:
        return {
            "track_seed": self.track_seed,
            "gates_passed": self.gates_passed,
            "crashed": self.crashed,
            "ending": self.ending_name,
            "lap_time_s": None if self.lap_time_s is None else round(self.lap_time_s, 2),
            "sim_time_s": round(self.sim_time_s, 2),
        }


def fly(
    env: DroneRacingEnv, policy, track_seed: int, episode_seed: int, return_rollout: bool = False
):
    """Fly `policy` until the episode ends; the Flight (and the rollout tensordict if asked)."""
    start = env.reset(
        TensorDict(
            {"track_seed": torch.tensor(track_seed), "episode_seed": torch.tensor(episode_seed)}, []
        )
    )
    with torch.no_grad():
        td = env.rollout(
            max_steps(env.cfg), policy, tensordict=start, auto_reset=False, break_when_any_done=True
        )
    flight = flight_of(start, td, len(env.track.gates), track_seed, episode_seed)
    return (flight, td) if return_rollout else flight


def fly_fleet(
    fleet: RacingFleet, policy, seeds: Sequence[tuple[int, int]]
) -> list[tuple[Flight, TensorDict]]:
    """Fly `policy` on every row of `fleet` at once, row k on track and episode seeds
    `seeds[k]`, until every flight has ended; per row its Flight and its own rollout."""
    if len(seeds) != fleet.batch_size[0]:
        raise ValueError(
            f"a fleet of {fleet.batch_size[0]} flies as many flights, got {len(seeds)}"
        )
    track_seeds, episode_seeds = (torch.tensor(column) for column in zip(*seeds))
    start = fleet.reset(
        TensorDict({"track_seed": track_seeds, "episode_seed": episode_seeds}, fleet.batch_size)
    )
    with torch.no_grad():
        td = fleet.rollout(
            max_steps(fleet.cfg),
            policy,
            tensordict=start,
            auto_reset=False,
            break_when_all_done=True,
        )
    done = td["next", "done"].squeeze(-1)  # (K, T); a row's steps after its end repeat it
    out = []
    for k, (env, (track_seed, episode_seed)) in enumerate(zip(fleet.envs, seeds)):
        ended = done[k].nonzero()
        steps = int(ended[0]) + 1 if len(ended) else done.shape[1]
        row = td[k, :steps]
        out.append((flight_of(start[k], row, len(env.track.gates), track_seed, episode_seed), row))
    return out


def max_steps(cfg) -> int:
    """Policy steps of the time limit, and the one that ends it."""
    return int(cfg["sim"]["time_limit_s"] * cfg["sim"]["policy_hz"]) + 1


def flight_of(
    start: TensorDict, td: TensorDict, gates_per_lap: int, track_seed: int, episode_seed: int
) -> Flight:
    """The Flight summarised from a rollout `td` (T steps) that started at `start`."""
    nxt = td["next"]
    gates = nxt["gates_passed"].squeeze(-1).numpy()
    times = nxt["sim_time"].squeeze(-1).numpy()
    ending = ending_from_code(int(nxt["ending"][-1].item()))
    laps_done = int(gates[-1]) // gates_per_lap
    lap_time = None
    if laps_done:
        lap_end = int(np.argmax(gates >= laps_done * gates_per_lap))
        lap_time = float(times[lap_end]) / laps_done
    commands = td["action"].numpy()
    change = (
        float(np.abs(np.diff(commands, axis=0)).sum(axis=1).mean()) if len(commands) > 1 else 0.0
    )
    positions = np.concatenate(
        [start["vehicle_state"][None, :3].numpy(), nxt["vehicle_state"][:, :3].numpy()]
    )
    return Flight(
        track_seed=track_seed,
        episode_seed=episode_seed,
        gates_passed=int(gates[-1]),
        ending=ending,
        sim_time_s=float(times[-1]),
        lap_time_s=lap_time,
        command_change=change,
        positions=positions,
        commands=commands,
    )
