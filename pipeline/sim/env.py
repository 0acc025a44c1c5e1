"""TorchRL environment over the racing world.

Observations: `pixels` (uint8, 3x64x64), `gate_pose` (next gate: r, theta, psi, phi),
`vehicle_state` (position, roll/pitch/yaw, world velocity, body rates), `expert_action` (what
the privileged expert would command here: the label, and the expert pilot as a plain policy),
`gates_passed`, `sim_time` and `ending` (0 while flying, else 1 + index in `ENDINGS`).
Action: (vx, vy, vz, yaw_rate), bounded by `sim.command`. Reward: gates passed in the step.
`terminated` on finishing, a crash, leaving the arena or missing a gate; `truncated` at the
time limit.

A reset draws a track: pass `track_seed` (and `episode_seed`, for the motor noise) in the reset
tensordict for seeded evaluation; otherwise both come from the environment's own generator.

`RacingFleet` flies several such environments in lockstep as one of batch size [K], so that
one policy call serves K flights.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pipeline.sim.factory import build_expert, build_track, build_world
from pipeline.sim.track import validate_noise
from pipeline.sim.world import ENDINGS, Ending, VehicleState


class DroneRacingEnv(EnvBase):
    def __init__(
        self,
        cfg: Mapping[str, Any],
        radius_noise: float | None = None,
        height_noise: float | None = None,
        laps: int | None = None,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        track = cfg["track"]
        self.cfg = cfg
        self.radius_noise = float(track["radius_noise"] if radius_noise is None else radius_noise)
        self.height_noise = float(track["height_noise"] if height_noise is None else height_noise)
        validate_noise(self.radius_noise, self.height_noise)
        self.laps = int(track["laps"] if laps is None else laps)
        self.world = build_world(cfg)
        self.expert = build_expert(cfg)
        self._make_specs()
        self._set_seed(seed)

    def _make_specs(self) -> None:
        camera = self.cfg["sim"]["camera"]
        low = torch.tensor(self.cfg["sim"]["command"]["low"], dtype=torch.float32)
        high = torch.tensor(self.cfg["sim"]["command"]["high"], dtype=torch.float32)
        self.observation_spec = Composite(
            pixels=Bounded(
                low=0, high=255, shape=(3, camera["height"], camera["width"]), dtype=torch.uint8
            ),
            gate_pose=Unbounded(shape=(4,), dtype=torch.float32),
            vehicle_state=Unbounded(shape=(12,), dtype=torch.float32),
            expert_action=Bounded(low=low, high=high, shape=(4,), dtype=torch.float32),
            gates_passed=Unbounded(shape=(1,), dtype=torch.int64),
            sim_time=Unbounded(shape=(1,), dtype=torch.float32),
            ending=Categorical(len(ENDINGS) + 1, shape=(1,), dtype=torch.int64),
        )
        self.action_spec = Bounded(low=low, high=high, shape=(4,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )

    def _set_seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def _observe(
        self, state: VehicleState, ending: Ending | None = None
    ) -> dict[str, torch.Tensor]:
        image = self.world.render(state)
        return {
            "pixels": torch.from_numpy(image).permute(2, 0, 1).contiguous(),
            "gate_pose": torch.tensor(self.world.next_gate_pose(state), dtype=torch.float32),
            "vehicle_state": torch.tensor(state.as_vector(), dtype=torch.float32),
            "expert_action": torch.tensor(self.expert.command(state), dtype=torch.float32),
            "gates_passed": torch.tensor([self.world.gates_passed], dtype=torch.int64),
            "sim_time": torch.tensor([self.world.time], dtype=torch.float32),
            "ending": torch.tensor([ending_code(ending)], dtype=torch.int64),
        }

    def _seed_from(self, tensordict: TensorDictBase | None, key: str) -> int:
        if tensordict is not None and key in tensordict.keys(include_nested=False):
            return int(tensordict[key].item())
        return int(self.rng.integers(2**31))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seeds = (self._seed_from(tensordict, key) for key in ("track_seed", "episode_seed"))
        return TensorDict(self.reset_entries(*seeds), batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].detach().cpu().numpy()
        return TensorDict(self.step_entries(action), batch_size=self.batch_size)

    def reset_entries(self, track_seed: int, episode_seed: int) -> dict[str, torch.Tensor]:
        """A reset's observation and flags, as tensors (a fleet stacks those of its rows)."""
        self.track = build_track(self.cfg, self.radius_noise, self.height_noise, track_seed)
        state = self.world.reset(self.track, self.laps, seed=episode_seed)
        self.expert.reset(self.track, state.position)
        flags = torch.zeros(1, dtype=torch.bool)
        return {
            **self._observe(state),
            "done": flags,
            "terminated": flags.clone(),
            "truncated": flags.clone(),
        }

    def step_entries(self, action: np.ndarray) -> dict[str, torch.Tensor]:
        """One policy step of `action`: the next observation, reward and flags, as tensors."""
        result = self.world.step(action.astype(np.float64))
        state = self.world.state()
        terminated = torch.tensor([result.terminated])
        truncated = torch.tensor([result.truncated])
        return {
            **self._observe(state, result.ending),
            "reward": torch.tensor([float(result.gates_passed)], dtype=torch.float32),
            "done": terminated | truncated,
            "terminated": terminated,
            "truncated": truncated,
        }

    def close(self, *, raise_if_closed: bool = True) -> None:
        if hasattr(self, "world"):
            self.world.close()
            del self.world
        super().close(raise_if_closed=raise_if_closed)


class RacingFleet(EnvBase):
    """K racing environments stepped in lockstep as one TorchRL environment of batch size [K].

    Why: a policy call costs about as much as PyFlyt's physics per step, and most of it is
    per call, not per frame (the encoder on 8 frames takes 0.33 ms a frame against 0.8 ms
    alone, `make bench`'s `encoder_b8_us`); one call for K flights takes the policy, and
    TorchRL's own step, off each flight's critical path. Every row keeps its own world,
    track and seeds, so a row flies exactly what its environment flies alone under the same
    commands. A row that has ended stays
    frozen while the others fly on (TorchRL's partial steps: the `_step` mask that
    `rollout(break_when_all_done=True)` writes), so its world is not stepped past its end.
    The fleet borrows its environments: closing it leaves them open for the next fleet.
    """

    def __init__(self, envs: Sequence[DroneRacingEnv]):
        if not envs:
            raise ValueError("a fleet needs at least one environment")
        super().__init__(device=envs[0].device, batch_size=torch.Size([len(envs)]))
        self.envs = list(envs)
        first = self.envs[0]
        self.cfg = first.cfg
        self.observation_spec = first.observation_spec.expand(self.batch_size)
        self.action_spec = first.action_spec.expand(*self.batch_size, *first.action_spec.shape)
        self.reward_spec = first.reward_spec.expand(*self.batch_size, *first.reward_spec.shape)
        self.done_spec = first.done_spec.expand(self.batch_size)
        self._last: list[dict[str, torch.Tensor]] = []  # each row's latest entries

    def set_noise(self, radius_noise: float, height_noise: float) -> None:
        """The noise level of every row's next track."""
        validate_noise(radius_noise, height_noise)
        for env in self.envs:
            env.radius_noise, env.height_noise = radius_noise, height_noise

    def _set_seed(self, seed: int | None) -> None:
        for k, env in enumerate(self.envs):
            env._set_seed(None if seed is None else seed + k)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._last = []
        for k, env in enumerate(self.envs):
            row = None if tensordict is None else tensordict[k]
            seeds = (env._seed_from(row, key) for key in ("track_seed", "episode_seed"))
            self._last.append(env.reset_entries(*seeds))
        return self._stacked()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        stepping = tensordict.get("_step", None)
        actions = tensordict["action"].detach().cpu().numpy()
        for k, env in enumerate(self.envs):
            if stepping is None or bool(stepping[k]):
                self._last[k] = env.step_entries(actions[k])
        return self._stacked()

    def _stacked(self) -> TensorDict:
        """The rows' latest entries, stacked key by key (cheaper than stacking tensordicts)."""
        keys = self._last[0].keys()
        entries = {key: torch.stack([row[key] for row in self._last]) for key in keys}
        return TensorDict(entries, batch_size=self.batch_size)

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.envs = []
        super().close(raise_if_closed=raise_if_closed)


def ending_code(ending: Ending | None) -> int:
    return 0 if ending is None else 1 + ENDINGS.index(ending)


def ending_from_code(code: int) -> Ending | None:
    return None if code == 0 else ENDINGS[code - 1]


def expert_policy() -> TensorDictModule:
    """The privileged expert as a TorchRL policy: it acts on the env's `expert_action`."""
    return TensorDictModule(torch.nn.Identity(), in_keys=["expert_action"], out_keys=["action"])
