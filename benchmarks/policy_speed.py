"""Policy latency per control step (encoder included, one thread) and closed-loop speed."""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModule

from benchmarks.timing import median_ratio, median_seconds_in_turns, take_turns
from pipeline import closed_loop, flight_worker
from pipeline.config import as_dict
from pipeline.data.normalisation import RangeNormaliser
from pipeline.errors import StageInputError
from pipeline.models.cmvae import CMVAE
from pipeline.models.mixture import mixture_moments
from pipeline.models.payloads import build_head, cmvae_from_payload
from pipeline.models.policies import PolicyEnsemble, bc_mlp
from pipeline.models.predictive import (
    LATENT,
    STD_KEYS,
    ModelSpec,
    PredictivePolicy,
    policy_for,
)
from pipeline.sim.env import DroneRacingEnv, RacingFleet
from pipeline.sim.rollout import fly, fly_fleet


def naive_head(head: PolicyEnsemble, z: torch.Tensor, members: int):
    """Algorithm 1's double loop as written: one member on one latent sample at a time."""
    mu_pi, var_pi = [], []
    for n in range(z.shape[0]):
        row_mu, row_var = [], []
        for i in range(members):
            x = z[n]
            for layer in head.hidden:
                x = torch.relu(x @ layer.weight[i] + layer.bias[i])
            mean, raw = (x @ head.head.weight[i] + head.head.bias[i]).split(head.outputs, dim=-1)
            row_mu.append(mean)
            row_var.append(torch.nn.functional.softplus(raw) + head.var_floor)
        mu_pi.append(torch.stack(row_mu))
        var_pi.append(torch.stack(row_var))
    return mixture_moments(torch.stack(mu_pi), torch.stack(var_pi))


def pool_variants(encoder: CMVAE) -> dict[str, float]:
    """The encoder on one frame and on a fleet's eight, with its channels-last max-pool and with
    the stock `nn.MaxPool2d` (identical values), taking turns. Each call puts its pool in place
    first (a module assignment, microseconds against the encoder's hundreds)."""
    images = {b: torch.rand(b, 3, 64, 64) * 2 - 1 for b in (1, 8)}
    ours, stock = encoder.encoder.features[1], torch.nn.MaxPool2d(2)
    features = encoder.encoder.features

    def encode_with(pool: torch.nn.Module, batch: int) -> Callable[[], object]:
        def call() -> object:
            features[1] = pool
            return encoder.encode(images[batch])

        return call

    try:
        rounds = median_seconds_in_turns(
            {
                f"{name}_b{b}": encode_with(pool, b)
                for b in images
                for name, pool in (("ours", ours), ("stock", stock))
            }
        )
    finally:
        features[1] = ours
    out = {}
    for b in images:
        mine, theirs = rounds[f"ours_b{b}"], rounds[f"stock_b{b}"]
        out[f"encoder_b{b}_us"] = 1e6 * statistics.median(mine)
        out[f"encoder_b{b}_stock_pool_us"] = 1e6 * statistics.median(theirs)
        out[f"encoder_b{b}_stock_pool_vs_channels_last"] = median_ratio(theirs, mine)
    return out


def latency(plain: dict) -> dict[str, float]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        encoder = CMVAE(10, "light", "unconstrained").eval()
        ensemble = PolicyEnsemble(5, 10, [256, 16], 4, 1e-4).eval()
        bc = bc_mlp(10, [256, 16], 4).eval()
        norm = RangeNormaliser.from_cfg(plain["normalisation"]["commands"])
        pixels = torch.randint(0, 255, (3, 64, 64), dtype=torch.uint8)
        policies = {
            "bc": PredictivePolicy(encoder, bc, 1, 1, norm),
            **{
                f"bce_ui{n}": PredictivePolicy(encoder, ensemble, n, 5, norm) for n in (1, 3, 5, 32)
            },
            "unscented": PredictivePolicy(encoder, ensemble, 1, 5, norm, propagation="unscented"),
            "bce_ui5_mode": PredictivePolicy(encoder, ensemble, 5, 5, norm, action="mode"),
        }
        with torch.no_grad():
            x = pixels.permute(1, 2, 0).unsqueeze(0).float() / 127.5 - 1
            mu, logvar = encoder.encode(x.permute(0, 3, 1, 2))
            z = policies["bce_ui5"].latent_samples(mu, logvar)[:, 0]  # (5, d)
            calls: dict[str, Callable[[], object]] = {
                **{name: (lambda p=policy: p(pixels)) for name, policy in policies.items()},
                "encoder": lambda: encoder.encode(x.permute(0, 3, 1, 2)),
                "head_batched": lambda: mixture_moments(
                    *(t.reshape(5, 5, 1, 4).transpose(0, 1) for t in ensemble(z, 5))
                ),
                "head_naive": lambda: naive_head(ensemble, z, 5),
            }
            rounds = median_seconds_in_turns(calls)  # ratios below pair their own round
            out = {
                **{
                    f"latency_{name}_us": 1e6 * statistics.median(rounds[name]) for name in policies
                },
                "encoder_us": 1e6 * statistics.median(rounds["encoder"]),
                "head_batched_ui5_us": 1e6 * statistics.median(rounds["head_batched"]),
                "head_naive_loop_ui5_us": 1e6 * statistics.median(rounds["head_naive"]),
            }
            out["latency_naive_ui5_us"] = out["encoder_us"] + out["head_naive_loop_ui5_us"]
            out.update(pool_variants(encoder))
        out["ui5_vs_ui1"] = median_ratio(rounds["bce_ui5"], rounds["bce_ui1"])
        out["unscented_vs_mc_n5"] = median_ratio(rounds["unscented"], rounds["bce_ui5"])
        out["unscented_vs_mc_n32"] = median_ratio(rounds["unscented"], rounds["bce_ui32"])
        out["head_naive_vs_batched_ui5"] = median_ratio(
            rounds["head_naive"], rounds["head_batched"]
        )
        return out
    finally:
        torch.set_num_threads(threads)


class PayAndFollowExpert(torch.nn.Module):
    """Computes BCE-UI5 on every frame (its full cost) but flies the expert's command, so the
    closed-loop timing covers a whole race instead of the first crash."""

    def __init__(self, policy: PredictivePolicy):
        super().__init__()
        self.policy = policy

    def forward(self, pixels, expert_action):
        self.policy(pixels)
        return expert_action


@contextmanager
def shadowed(targets: dict[str, tuple[object, str]], wrap: Callable[[str, Callable], Callable]):
    """While inside, each named method (object, method name) is replaced by `wrap(name, it)`:
    an instance attribute shadows the class's method and is deleted on the way out."""
    for name, (owner, method) in targets.items():
        setattr(owner, method, wrap(name, getattr(owner, method)))
    try:
        yield
    finally:
        for owner, method in targets.values():
            delattr(owner, method)


@contextmanager
def recorded_setpoints(env: DroneRacingEnv) -> Iterator[list[np.ndarray]]:
    """Every setpoint the world hands PyFlyt while inside, so its physics can be replayed."""
    setpoints: list[np.ndarray] = []

    def recording(_: str, inner: Callable) -> Callable:
        def record(index: int, setpoint: np.ndarray) -> None:
            setpoints.append(np.array(setpoint))
            inner(index, setpoint)

        return record

    with shadowed({"setpoint": (env.world.aviary, "set_setpoint")}, recording):
        yield setpoints


@contextmanager
def time_calls(targets: dict[str, tuple[object, str]]) -> Iterator[dict[str, float]]:
    """Seconds spent inside each named method (object, method name) while inside: where a
    flown flight's time goes, beside what each part costs alone."""
    spent: dict[str, float] = defaultdict(float)

    def timed(name: str, inner: Callable) -> Callable:
        def call(*args, **kwargs):
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start

        return call

    with shadowed(targets, timed):
        yield spent


def parts_alone_s(
    env: DroneRacingEnv, policy: PredictivePolicy, td, setpoints, episode_seed: int
) -> dict[str, float]:
    """Seconds each part of a flown flight costs alone, on that flight's own work: PyFlyt
    replaying its setpoints from the same start and motor noise (the same trajectory), the
    camera rendering the states it rendered, the policy on the frames it saw."""
    world, aviary = env.world, env.world.aviary
    world.reset(env.track, env.laps, seed=episode_seed)
    start = time.perf_counter()
    for setpoint in setpoints:
        aviary.set_setpoint(0, setpoint)
        aviary.step()
    physics = time.perf_counter() - start
    end = td["next", "vehicle_state"][-1, :3].numpy()
    if not np.allclose(world.state().position, end, atol=1e-3):
        raise RuntimeError("the replayed setpoints did not fly the same trajectory")
    states = torch.cat([td["vehicle_state"], td["next", "vehicle_state"][-1:]]).numpy()
    start = time.perf_counter()
    for state in states:
        world.render_from(state[:3], state[3:6])
    render = time.perf_counter() - start
    start = time.perf_counter()
    for frame in td["pixels"]:
        policy(frame)
    return {"physics": physics, "render": render, "policy": time.perf_counter() - start}


# The timed flights: alone in turn, then all at once as one fleet. Eight, because the encoder
# amortises its per-call cost from about four frames a call on (0.33 ms a frame at 8, 0.8 alone).
SEEDS = tuple(range(1, 9))


def closed_loop_speed(
    plain: dict, world_rate: float, camera_fps: float, policy_s: float, rounds: int = 3
) -> dict[str, float]:
    """Simulated seconds per wall second of BCE-UI5 flights, against PyFlyt alone and against
    the bound from their parts: physics, rendering and policy calls measured alone on the
    same flights' own work (`parts_alone_s`) in the same rounds as the flights (the machine's
    speed drifts between rounds), so that the ratio is what the loop around them
    costs (TorchRL's rollout, the race rules, the expert's label, state reads). Beside it
    the generic bound from `world_rate`, `camera_fps` and `policy_s` (PyFlyt hovering, random
    views, a random image), which no loop reaches.

    The same flights flown as one `RacingFleet` (one policy call per step for all): the
    policy flies the expert's commands, so each row flies exactly its lone flight and the
    fleet's speed-up over flying them in turn (timed in the same rounds) and its ratio to
    the same parts bound compare like with like. A fleet beats the bound when one policy
    call for all its frames costs less than one per frame."""
    hz = plain["sim"]["policy_hz"]
    generic_bound = 1.0 / (1.0 / world_rate + hz / camera_fps + hz * policy_s)
    torch.set_num_threads(1)
    envs = [DroneRacingEnv(plain, laps=1) for _ in SEEDS]
    env, fleet = envs[0], RacingFleet(envs)
    norm = RangeNormaliser.from_cfg(plain["normalisation"]["commands"])
    policy = PredictivePolicy(
        CMVAE(10, "light", "unconstrained"), PolicyEnsemble(5, 10, [256, 16], 4, 1e-4), 5, 5, norm
    )
    module = TensorDictModule(
        PayAndFollowExpert(policy), in_keys=["pixels", "expert_action"], out_keys=["action"]
    )
    fly(env, module, 0, 0)  # first calls (numba, torch) outside the timing
    steps = sim_s = 0.0
    with torch.no_grad():
        work = []  # per flight: its seed, rollout and setpoints, replayed by `parts`
        for seed in SEEDS:
            with recorded_setpoints(env) as setpoints:  # an untimed flight, as the timed ones
                flight, td = fly(env, module, seed, seed, return_rollout=True)
            work.append((seed, td, setpoints))
            steps, sim_s = steps + len(td), sim_s + flight.sim_time_s
        parts: dict[str, list[float]] = defaultdict(list)  # per round, summed over flights

        def parts_bound() -> float:
            spent: dict[str, float] = defaultdict(float)
            for seed, td, setpoints in work:
                for name, seconds in parts_alone_s(env, policy, td, setpoints, seed).items():
                    spent[name] += seconds
            for name, seconds in spent.items():
                parts[name].append(seconds)
            return sum(spent.values())

        def alone() -> float:
            start = time.perf_counter()
            flown = sum(fly(env, module, seed, seed).sim_time_s for seed in SEEDS)
            assert flown == sim_s, "the timed flights differ from the measured ones"
            return time.perf_counter() - start

        def together() -> float:
            start = time.perf_counter()
            flown = sum(f.sim_time_s for f, _ in fly_fleet(fleet, module, [(s, s) for s in SEEDS]))
            assert flown == sim_s, "the fleet's rows differ from the lone flights"
            return time.perf_counter() - start

        walls = take_turns({"parts": parts_bound, "alone": alone, "fleet": together}, rounds)
        inside_parts = {
            "physics": (env.world.aviary, "step"),
            "render": (env.world.camera, "capture"),
            "policy": (policy, "forward"),
        }
        with time_calls(inside_parts) as inside:  # the lone flights once more, profiled
            profiled = alone()
    fleet.close()
    for each in envs:
        each.close()
    wall = statistics.median(walls["alone"])
    return {
        "closed_loop_sim_s_per_wall_s": sim_s / wall,
        "closed_loop_vs_pyflyt": sim_s / wall / world_rate,
        "closed_loop_vs_parts_bound": median_ratio(walls["parts"], walls["alone"]),
        "closed_loop_ms_per_step": 1e3 * wall / steps,
        **{
            f"{name}_ms_per_step": 1e3 * statistics.median(seconds) / steps
            for name, seconds in parts.items()
        },
        **{f"{name}_in_loop_ms_per_step": 1e3 * inside[name] / steps for name in inside_parts},
        "loop_rest_ms_per_step": 1e3 * (profiled - sum(inside.values())) / steps,
        "closed_loop_generic_parts_bound_sim_s_per_wall_s": generic_bound,
        "closed_loop_vs_generic_parts_bound": sim_s / wall / generic_bound,
        "fleet_sim_s_per_wall_s": sim_s / statistics.median(walls["fleet"]),
        "fleet_vs_alone": median_ratio(walls["alone"], walls["fleet"]),
        "fleet_vs_parts_bound": median_ratio(walls["parts"], walls["fleet"]),
    }


# propagation variants of the real-time question: name -> (policy.propagation, N)
REALTIME_VARIANTS = {"mc_n5": ("mc", 5), "mc_n32": ("mc", 32), "unscented": ("unscented", 1)}


def gates_per_policy_ms(cfg: DictConfig) -> dict[str, float]:
    """The trained ensemble flies the first nominal evaluation track under each propagation;
    gates traversed per millisecond of policy time (encoder included, one thread).

    Needs `make train-ensemble` at this scale; without trained models it returns nothing.
    """
    try:
        specs = {"BCE": ModelSpec("BCE", "ensemble", 1, cfg.eval.members)}
        encoder_payload, heads, _ = closed_loop.load_trained(cfg, specs)
    except StageInputError as error:
        print(f"gates per policy ms: skipped ({error})")
        return {}
    plain = as_dict(cfg)
    torch.set_num_threads(1)
    encoder = cmvae_from_payload(encoder_payload)
    head = build_head(heads[("ensemble", LATENT, 0)])
    norm = RangeNormaliser.from_cfg(plain["normalisation"]["commands"])
    job = flight_worker.make_jobs(["BCE"], [cfg.eval.levels[0]], 1, 1, cfg.eval.seed)[0]
    env = DroneRacingEnv(plain)
    env.radius_noise, env.height_noise = job.radius_noise, job.height_noise
    out = {}
    for name, (propagation, samples) in REALTIME_VARIANTS.items():
        spec = ModelSpec("BCE", "ensemble", samples, cfg.eval.members)
        policy = policy_for(encoder, head, spec, norm, plain["policy"], propagation)
        policy.reseed(job.episode_seed)
        module = TensorDictModule(policy, in_keys=["pixels"], out_keys=["action", *STD_KEYS])
        with time_calls({"policy": (policy, "forward")}) as spent:
            flight = fly(env, module, job.track_seed, job.episode_seed)
        steps = round(flight.sim_time_s * plain["sim"]["policy_hz"])
        out[f"flight_gates_{name}"] = flight.gates_passed
        out[f"flight_policy_ms_per_step_{name}"] = 1e3 * spent["policy"] / max(steps, 1)
        out[f"gates_per_policy_ms_{name}"] = flight.gates_passed / (1e3 * spent["policy"])
    env.close()
    return out
