"""Closed-loop flights as work units: which flight (a job), and the worker that flies them.

A job is (model, policy seed, level, track, trial). Tracks and episode seeds depend on (level,
track, trial) only, so every model (and every training seed of it) flies the same tracks with
the same motor noise; the expert flies each once. A worker holds TorchRL environments and the
trained networks, built from the payloads its stage hands it; torch runs single-threaded in it
so two workers fill two cores without oversubscription. It flies `eval.fleet` jobs of one
model, seed and level at a time in lockstep (`RacingFleet`), one policy call for all of them.

Apart from `pipeline.closed_loop` (which runs, summarises and logs the flights) so that a
worker process imports neither MLflow nor the plotting and statistics it never uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.payloads import build_head, cmvae_from_payload
from pipeline.models.predictive import (
    STD_KEYS,
    ModelSpec,
    as_tensordict_policy,
    policy_for,
    uncertainty_score,
)
from pipeline.seeding import derive_seed
from pipeline.sim.env import DroneRacingEnv, RacingFleet, expert_policy
from pipeline.sim.rollout import Flight, fly_fleet
from pipeline.sim.track import Track

EXPERT = "expert"


@dataclass(frozen=True)
class Flown:
    """Which flight: the model, its training seed, the track and trial (the seeds it carries)."""

    model: str
    seed: int  # index of the training seed of the model's networks (0 for the expert)
    level: int
    radius_noise: float
    height_noise: float
    track: int
    trial: int
    track_seed: int
    episode_seed: int


@dataclass(frozen=True)
class Job(Flown):
    record: bool = False  # also return the visited frames, labelled by the expert (DAgger)


def make_jobs(
    models: Sequence[str],
    levels: Sequence[Sequence[float]],
    tracks: int,
    trials: int,
    seed: int,
    policy_seeds: int = 1,
) -> list[Job]:
    jobs = []
    for level, (rn, hn) in enumerate(levels):
        for k in range(tracks):
            for t in range(trials):
                for model in models:
                    for s in range(1 if model == EXPERT else policy_seeds):
                        jobs.append(
                            Job(
                                model,
                                s,
                                level,
                                float(rn),
                                float(hn),
                                k,
                                t,
                                derive_seed(seed, "track", level, k),
                                derive_seed(seed, "episode", level, k, t),
                            )
                        )
    return jobs


_WORKER: dict[str, Any] = {}


def init_worker(
    plain: dict,
    encoder_payload: dict | None,
    heads: dict[tuple[str, tuple[str, ...], int], dict],
    specs: dict[str, ModelSpec],
) -> None:
    _WORKER["threads"] = torch.get_num_threads()  # an inline pool gives them back at its end
    torch.set_num_threads(1)
    _WORKER["plain"] = plain
    _WORKER["envs"] = [DroneRacingEnv(plain)]  # grown to the largest fleet flown
    policies: dict[tuple[str, int], Any] = {(EXPERT, 0): expert_policy()}
    if encoder_payload is not None:
        encoder = cmvae_from_payload(encoder_payload)
        norm = RangeNormaliser.from_cfg(plain["normalisation"]["commands"])
        gate_ranges = RangeNormaliser.from_cfg(plain["normalisation"]["gate_pose"])
        _WORKER["commands"] = norm
        nets = {key: build_head(payload) for key, payload in heads.items()}
        seeds = sorted({index for *_, index in heads})
        for name, spec in specs.items():
            for index in seeds:
                key = (spec.head, spec.inputs, index)
                # A BC flies on the latent it trained on, whatever this run's policy.bc_latent.
                trained = {k: v for k, v in heads[key]["policy"].items() if k == "bc_latent"}
                test_time = {**plain["policy"], **trained}
                policy = policy_for(
                    encoder,
                    nets[key],
                    spec,
                    norm,
                    test_time,
                    gate_ranges=gate_ranges,
                    validation=heads[key].get("validation_inputs"),
                )
                policies[(name, index)] = (policy, as_tensordict_policy(policy))
    _WORKER["policies"] = policies


def close_worker() -> None:
    """Closes this process's worlds, forgets its models and gives back torch's threads (the
    inline pool's end: a stage that flies inline and then trains, such as dagger or study
    with one worker, must not train on one thread)."""
    for env in _WORKER.get("envs", []):
        env.close()
    if "threads" in _WORKER:
        torch.set_num_threads(_WORKER["threads"])
    _WORKER.clear()


@dataclass(frozen=True)
class FlightResult:
    """One flown job: the flight, its uncertainty (mean stds; per-step series for learned
    models) and where it ended relative to the gate it was flying to."""

    job: Job
    flight: Flight
    stds: dict[str, float]
    series: dict[str, np.ndarray] | None  # time, gates, one score per STD_KEYS (learned only)
    end_offset: np.ndarray  # (along the gate normal, lateral, vertical) m
    frames: dict[str, np.ndarray] | None = None  # the visited states, when job.record
    node: str = ""  # where it flew (pipeline.executor.node_name)


def end_offset(track: Track, flight: Flight) -> np.ndarray:
    """Where the flight ended relative to the gate it was flying to: (along its normal,
    lateral, vertical) in metres; negative along = short of the gate plane."""
    return track.gate(flight.gates_passed).local(flight.positions[-1])


def fleet_of(size: int) -> RacingFleet:
    """A fleet of this worker's first `size` environments (more are built when needed)."""
    envs: list[DroneRacingEnv] = _WORKER["envs"]
    while len(envs) < size:
        envs.append(DroneRacingEnv(_WORKER["plain"]))
    return RacingFleet(envs[:size])


def run_fleet(jobs: Sequence[Job]) -> list[FlightResult]:
    """Fly jobs of one model, training seed and level together, one policy call per step for
    all of them (`fleets`)."""
    first = jobs[0]
    fleet = fleet_of(len(jobs))
    fleet.set_noise(first.radius_noise, first.height_noise)
    entry = _WORKER["policies"][(first.model, first.seed)]
    if first.model == EXPERT:
        policy = entry
    else:
        entry[0].reseed([job.episode_seed for job in jobs])
        policy = entry[1]
    flown = fly_fleet(fleet, policy, [(job.track_seed, job.episode_seed) for job in jobs])
    results = []
    for job, env, (flight, td) in zip(jobs, fleet.envs, flown):
        learned = STD_KEYS[0] in td.keys(include_nested=False)
        stds = {key: float(td[key].mean()) if learned else 0.0 for key in STD_KEYS}
        series = None
        if learned:  # per step: time, gates so far, and the uncertainty score of each std part
            commands = _WORKER["commands"]
            series = {
                "time": td["next", "sim_time"].squeeze(-1).numpy(),
                "gates": td["next", "gates_passed"].squeeze(-1).numpy(),
                **{key: uncertainty_score(td[key], commands).numpy() for key in STD_KEYS},
            }
        frames = visited_frames(env, td) if job.record else None
        offset = end_offset(env.track, flight)
        results.append(FlightResult(job, flight, stds, series, offset, frames))
    return results


def fleets(jobs: Sequence[Job], size: int) -> list[tuple[Job, ...]]:
    """The jobs in groups of at most `size` that can fly in one fleet (the same model,
    training seed and level), in the order their first job comes; size 1 keeps job order.
    The grouping depends on the jobs and `size` only, so results do not depend on workers."""
    groups: list[list[Job]] = []
    open_group: dict[tuple[str, int, int], list[Job]] = {}
    for job in jobs:
        key = (job.model, job.seed, job.level)
        group = open_group.get(key)
        if group is None or len(group) == size:
            group = open_group[key] = []
            groups.append(group)
        group.append(job)
    return [tuple(group) for group in groups]


def visited_frames(env: DroneRacingEnv, td) -> dict[str, np.ndarray]:
    """Every state a flight visited, in the policy schema: the camera frame, the next-gate
    pose, the expert's command there (the label) and the command actually flown."""
    sim = env.cfg["sim"]["command"]
    executed = np.clip(td["action"].numpy(), sim["low"], sim["high"])
    n = len(executed)
    return {
        "images": td["pixels"].permute(0, 2, 3, 1).numpy(),
        "gate_pose": td["gate_pose"].numpy(),
        "commands": td["expert_action"].numpy(),
        "executed": executed.astype(np.float32),
        "state": td["vehicle_state"].numpy(),
        "episode": np.zeros(n, dtype=np.int32),  # set by the caller
        "step": np.arange(n, dtype=np.int32),
    }
