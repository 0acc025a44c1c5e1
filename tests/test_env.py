import functools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, check_env_specs

from pipeline.sim.env import DroneRacingEnv, RacingFleet, expert_policy
from pipeline.sim.rollout import fly, fly_fleet


@pytest.mark.slow
def test_check_env_specs(plain):
    env = DroneRacingEnv(plain, 1.0, 2.0)
    try:
        check_env_specs(env)
    finally:
        env.close()


def test_expert_policy_on_the_env_passes_every_gate(plain):
    env = DroneRacingEnv(plain, 1.5, 2.5, laps=1)
    try:
        flight = fly(env, expert_policy(), track_seed=5, episode_seed=5)
    finally:
        env.close()
    assert flight.gates_passed == 8 and flight.ending == "finished"
    assert flight.lap_time_s is not None and 8.0 < flight.lap_time_s < 30.0


def test_reset_with_seeds_is_reproducible(plain):
    env = DroneRacingEnv(plain)
    try:
        seeds = TensorDict({"track_seed": torch.tensor(3), "episode_seed": torch.tensor(4)}, [])
        a = env.rollout(20, expert_policy(), tensordict=env.reset(seeds.clone()), auto_reset=False)
        b = env.rollout(20, expert_policy(), tensordict=env.reset(seeds.clone()), auto_reset=False)
    finally:
        env.close()
    torch.testing.assert_close(a["next", "vehicle_state"], b["next", "vehicle_state"])
    assert torch.equal(a["next", "pixels"], b["next", "pixels"])


def test_a_fleet_flies_each_row_as_its_environment_flies_alone(plain):
    """Two one-lap expert flights in lockstep, of different lengths: each row (the one that
    ended first stayed frozen while the other flew on) is its flight alone, step for step."""
    envs = [DroneRacingEnv(plain, 1.5, 2.5, laps=1) for _ in range(2)]
    seeds = [(5, 5), (6, 7)]
    try:
        alone = [fly(envs[0], expert_policy(), *s, return_rollout=True) for s in seeds]
        fleet = RacingFleet(envs)
        check_env_specs(fleet)
        together = fly_fleet(fleet, expert_policy(), seeds)
    finally:
        for env in envs:
            env.close()
    assert len(alone[0][1]) != len(alone[1][1])  # one row waits for the other
    for (flight, td), (row_flight, row) in zip(alone, together):
        assert row_flight.gates_passed == flight.gates_passed == 8
        assert row.batch_size == td.batch_size
        assert np.array_equal(row_flight.positions, flight.positions)
        assert torch.equal(row["next", "pixels"], td["next", "pixels"])


@pytest.mark.slow
def test_parallel_env_runs(plain):
    env = ParallelEnv(2, functools.partial(DroneRacingEnv, plain, 1.0, 2.0))
    try:
        td = env.rollout(30, expert_policy(), break_when_any_done=False)
    finally:
        env.close()
    assert td.batch_size == torch.Size([2, 30])
    assert td["next", "pixels"].dtype == torch.uint8
    # Both workers fly forward along the track.
    travelled = (td["next", "vehicle_state"][:, -1, :3] - td["vehicle_state"][:, 0, :3]).norm(
        dim=-1
    )
    assert bool((travelled > 2.0).all())
