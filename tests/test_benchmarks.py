"""The benchmarks run on the real config: `make bench` is not in CI (it takes half an hour),
so the cheap parts a config change can break are run here at tiny sizes."""

import time
from types import SimpleNamespace

import numpy as np
import pytest
from omegaconf import OmegaConf

from benchmarks import collect_speed, policy_speed, run, timing, training_speed
from pipeline.config import as_dict, load_config
from pipeline.data import units
from pipeline.models.vae_module import CMVAEModule


@pytest.mark.parametrize("decode_attitude", [False, True])
def test_the_training_benchmark_batches_fit_the_configured_cm_vae(decode_attitude):
    cfg = load_config([f"vae.decode_attitude={str(decode_attitude).lower()}"])
    module = CMVAEModule(
        OmegaConf.to_container(cfg.vae), OmegaConf.to_container(cfg.normalisation.gate_pose)
    )
    images_per_s, waited = training_speed.plain_loop(module, training_speed._batches(1, 4), False)
    assert images_per_s > 0 and 0 <= waited < 1


def test_the_plain_loop_and_lightning_take_turns_on_the_same_module(monkeypatch):
    """The Lightning-overhead rows time the two loops round by round (the machine drifts
    between them otherwise), and the plain loop's data waits come back with its rates."""
    cfg = load_config([])
    module = CMVAEModule(
        OmegaConf.to_container(cfg.vae), OmegaConf.to_container(cfg.normalisation.gate_pose)
    )
    order = []
    for name in ("plain_loop", "lightning_fit"):
        inner = getattr(training_speed, name)
        monkeypatch.setattr(
            training_speed,
            name,
            lambda *args, inner=inner, name=name: order.append(name) or inner(*args),
        )
    rates, waits = training_speed.plain_and_lightning_in_turns(
        module, training_speed._batches(1, 4), False, repeats=2
    )
    assert order == ["plain_loop", "lightning_fit"] * 2
    assert len(rates["plain"]) == len(rates["lightning"]) == len(waits) == 2
    assert min(rates["plain"] + rates["lightning"]) > 0 and all(0 <= w < 1 for w in waits)


def test_a_batch_without_attitude_is_a_one_line_error():
    cfg = load_config(["vae.decode_attitude=true"])
    module = CMVAEModule(
        OmegaConf.to_container(cfg.vae), OmegaConf.to_container(cfg.normalisation.gate_pose)
    )
    images, gates, _ = next(iter(training_speed._batches(1, 4)))
    with pytest.raises(ValueError, match="needs batches of"):
        module.training_step((images, gates), 0)


def test_goal_rows_mark_missed_and_met_goals_both_ways():
    assert run.goal_row("flights_two_vs_one_workers", 1.94)["goal"] == ">= 1.7 ok"
    assert run.goal_row("flights_two_vs_one_workers", 1.40)["goal"] == ">= 1.7 MISSED"
    assert run.goal_row("ui5_vs_ui1", 1.3)["goal"] == "<= 1.2 MISSED"
    assert run.goal_row("ui5_vs_ui1", 1.1)["goal"] == "<= 1.2 ok"
    assert run.goal_row("wall_s_executor", 200.0)["goal"] == ""


def test_variants_take_turns_and_ratios_pair_their_own_round():
    calls: list[str] = []

    def measure(name: str, values: list[float]):
        def call() -> float:
            calls.append(name)
            return values[calls.count(name) - 1]

        return call

    # b is twice as fast as a in every round while the machine slows down 10x between rounds
    rounds = timing.take_turns(
        {"a": measure("a", [1.0, 10.0, 100.0]), "b": measure("b", [2.0, 20.0, 200.0])}, 3
    )
    assert calls == ["a", "b"] * 3
    assert rounds == {"a": [1.0, 10.0, 100.0], "b": [2.0, 20.0, 200.0]}
    assert timing.median_ratio(rounds["b"], rounds["a"]) == 2.0
    with pytest.raises(ValueError):
        timing.median_ratio([1.0], [1.0, 2.0])


def test_time_calls_counts_the_time_inside_a_method_and_then_restores_it():
    class Part:
        def work(self, seconds: float) -> str:
            time.sleep(seconds)
            return "done"

    part = Part()
    with policy_speed.time_calls({"work": (part, "work")}) as spent:
        assert part.work(0.02) == "done" and part.work(0.01) == "done"
    inside = spent["work"]
    assert 0.03 <= inside < 0.5
    assert "work" not in vars(part) and part.work(0.02) == "done"
    assert spent["work"] == inside  # calls after the block are not counted


def test_recorded_setpoints_keep_every_setpoint_and_still_pass_it_on():
    class Aviary:
        def __init__(self):
            self.applied: list[tuple[int, list[float]]] = []

        def set_setpoint(self, index: int, setpoint) -> None:
            self.applied.append((index, list(setpoint)))

    aviary = Aviary()
    env = SimpleNamespace(world=SimpleNamespace(aviary=aviary))
    with policy_speed.recorded_setpoints(env) as setpoints:
        aviary.set_setpoint(0, [1.0, 2.0, 3.0, 4.0])
        aviary.set_setpoint(0, [5.0, 6.0, 7.0, 8.0])
    aviary.set_setpoint(0, [0.0, 0.0, 0.0, 0.0])  # after the block: applied, not recorded
    assert [s.tolist() for s in setpoints] == [[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]]
    assert [a for _, a in aviary.applied] == [
        [1.0, 2.0, 3.0, 4.0],
        [5.0, 6.0, 7.0, 8.0],
        [0.0, 0.0, 0.0, 0.0],
    ]
    assert "set_setpoint" not in vars(aviary)


def test_calls_timed_in_turns_give_one_median_per_round_each():
    order: list[str] = []
    calls = {"a": lambda: order.append("a"), "b": lambda: order.append("b")}
    rounds = timing.median_seconds_in_turns(calls, repeats=3, rounds=2)
    assert {name: len(times) for name, times in rounds.items()} == {"a": 2, "b": 2}
    assert all(t >= 0 for times in rounds.values() for t in times)
    assert order == ["a"] * 13 + ["b"] * 13 + ["a"] * 13 + ["b"] * 13  # 10 warm-up + 3 each


def test_the_bare_camera_renders_the_perception_shards_own_views():
    """perception_vs_raw_camera compares a shard with bare renders of the same views."""
    plain = as_dict(load_config(["scale=smoke"]))
    units.init_worker(plain)
    try:
        shard = units.perception_shard(1)
        views = units.perception_views(1)
        assert np.array_equal(
            np.asarray([pose for *_, pose in views], np.float32), shard["gate_pose"]
        )
        assert collect_speed.raw_camera_on_shard(1)() == len(shard["images"]) == len(views)
    finally:
        units.close_worker()
