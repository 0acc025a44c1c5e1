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
"""

from __future__ import annotations

from collections.abc import Mapping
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
        track_seed = self._seed_from(tensordict, "track_seed")
        episode_seed = self._seed_from(tensordict, "episode_seed")
        self.track = build_track(self.cfg, self.radius_noise, self.height_noise, track_seed)
        state = self.world.reset(self.track, self.laps, seed=episode_seed)
        self.expert.reset(self.track, state.position)
        flags = torch.zeros(1, dtype=torch.bool)
        return TensorDict(
            {
                **self._observe(state),
                "done": flags,
                "terminated": flags.clone(),
                "truncated": flags.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"].detach().cpu().numpy().astype(np.float64)
        result = self.world.step(action)
        state = self.world.state()
        terminated = torch.tensor([result.terminated])
        truncated = torch.tensor([result.truncated])
        return TensorDict(
            {
                **self._observe(state, result.ending),
                "reward": torch.tensor([float(result.gates_passed)], dtype=torch.float32),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        if hasattr(self, "world"):
            self.world.close()
            del self.world
        super().close(raise_if_closed=raise_if_closed)


def ending_code(ending: Ending | None) -> int:
    return 0 if ending is None else 1 + ENDINGS.index(ending)


def ending_from_code(code: int) -> Ending | None:
    return None if code == 0 else ENDINGS[code - 1]


def expert_policy() -> TensorDictModule:
    """The privileged expert as a TorchRL policy: it acts on the env's `expert_action`."""
    return TensorDictModule(torch.nn.Identity(), in_keys=["expert_action"], out_keys=["action"])
