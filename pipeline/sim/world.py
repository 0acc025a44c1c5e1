"""The racing world: one PyFlyt QuadX, a track of gates, the camera and the race rules."""

from __future__ import annotations

import enum
import functools
import inspect
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient
from PyFlyt.core import Aviary

from pipeline.sim.camera import Camera, CameraConfig
from pipeline.sim.geometry import heading_to_body, relative_gate_pose, rotation_matrix
from pipeline.sim.quiet import quiet_stdout
from pipeline.sim.rules import GateJudge, Outcome
from pipeline.sim.track import Track

FLIGHT_MODE_BODY_VELOCITY = 5  # PyFlyt setpoint (u, v, yaw_rate, vz)
CONTROLLER_LOOPS = ("ang_vel", "ang_pos", "lin_vel")  # the PID loops flight mode 5 cascades
GAIN_TERMS = ("kp", "ki", "kd", "lim")


def controller_attributes(gains: Mapping[str, Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """PyFlyt QuadX attribute names (`Kp_lin_vel`, `lim_ang_pos`, ...) of gain overrides.

    `gains` mirrors the `control_params` of PyFlyt's cf2x.yaml: {loop: {term: [values]}}.
    """
    out = {}
    for loop, terms in gains.items():
        if loop not in CONTROLLER_LOOPS:
            raise ValueError(f"unknown sim.controller loop {loop!r}; accepted: {CONTROLLER_LOOPS}")
        for term, values in terms.items():
            if term not in GAIN_TERMS:
                raise ValueError(
                    f"unknown sim.controller.{loop} term {term!r}; accepted: {GAIN_TERMS}"
                )
            name = f"lim_{loop}" if term == "lim" else f"K{term[1]}_{loop}"
            out[name] = np.asarray(values, dtype=np.float64)
    return out


def bind_pybullet_calls(client: BulletClient) -> None:
    """Bind every pybullet function to `client` once, and copy pybullet's integer constants.

    pybullet_utils' BulletClient (PyFlyt's Aviary is one) resolves each attribute through
    `__getattr__`: a module lookup, `inspect.isbuiltin` and, for a function, a new
    `functools.partial`, for the ~225 pybullet calls PyFlyt and the camera make per policy step
    and the ~80 constants (`LINK_FRAME` for every motor force) PyFlyt reads. An attribute in the
    instance is found before `__getattr__` is tried, so binding the same partials and values
    once leaves every call the same and skips that work (`make bench`:
    `pyflyt_bound_vs_unbound_calls`). `disconnect` stays unbound: BulletClient marks the
    client closed when it is looked up.
    """
    for name in dir(pybullet):
        if name == "disconnect" or name.startswith("_") or hasattr(type(client), name):
            continue
        attribute = getattr(pybullet, name)
        if inspect.isbuiltin(attribute):
            setattr(client, name, functools.partial(attribute, physicsClientId=client._client))
        elif isinstance(attribute, int):
            setattr(client, name, attribute)


@dataclass(frozen=True)
class GateStyle:
    opening: float
    bar: float
    color: tuple[float, float, float, float]


@dataclass(frozen=True)
class SimConfig:
    physics_hz: int
    control_hz: int
    policy_hz: int
    start_speed: float
    camera: CameraConfig
    command_low: np.ndarray
    command_high: np.ndarray
    arena_half_width: float
    max_height: float
    time_limit_s: float
    gate_timeout_s: float
    miss_radius: float
    controller: dict[str, np.ndarray]  # PyFlyt gain overrides by attribute name; {} = stock

    @classmethod
    def from_cfg(cls, sim: Mapping[str, Any]) -> SimConfig:
        if sim["control_hz"] % sim["policy_hz"] != 0:
            raise ValueError(
                f"sim.policy_hz ({sim['policy_hz']}) must divide sim.control_hz "
                f"({sim['control_hz']})"
            )
        return cls(
            physics_hz=int(sim["physics_hz"]),
            control_hz=int(sim["control_hz"]),
            policy_hz=int(sim["policy_hz"]),
            start_speed=float(sim["start_speed"]),
            camera=CameraConfig(**sim["camera"]),
            command_low=np.asarray(sim["command"]["low"], dtype=np.float64),
            command_high=np.asarray(sim["command"]["high"], dtype=np.float64),
            arena_half_width=float(sim["arena"]["half_width"]),
            max_height=float(sim["arena"]["max_height"]),
            time_limit_s=float(sim["time_limit_s"]),
            gate_timeout_s=float(sim["gate_timeout_s"]),
            miss_radius=float(sim["miss_radius"]),
            controller=controller_attributes(sim["controller"] or {}),
        )


class Ending(enum.StrEnum):
    FINISHED = "finished"
    CRASH = "crash"
    LEFT_ARENA = "left_arena"
    MISSED = "missed_gate"
    GATE_TIMEOUT = "gate_timeout"
    TIME_LIMIT = "time_limit"


ENDINGS = tuple(Ending)


@dataclass(frozen=True)
class VehicleState:
    position: np.ndarray  # world, m
    rpy: np.ndarray  # roll, pitch, yaw, rad
    velocity: np.ndarray  # world, m/s
    body_rates: np.ndarray  # body angular velocity, rad/s

    def as_vector(self) -> np.ndarray:
        return np.concatenate([self.position, self.rpy, self.velocity, self.body_rates])


@dataclass(frozen=True)
class StepResult:
    gates_passed: int  # during this step
    ending: Ending | None
    outcome: Outcome | None  # the rule decision that ended the episode, if any

    @property
    def terminated(self) -> bool:
        return self.ending is not None and self.ending is not Ending.TIME_LIMIT

    @property
    def truncated(self) -> bool:
        return self.ending is Ending.TIME_LIMIT


class RacingWorld:
    """A pybullet world holding one quadrotor and a gate track.

    Commands are (vx, vy, vz, yaw_rate) in the heading frame, held for one policy period
    (control_hz / policy_hz control steps); each control step re-expresses the command in the
    tilted body frame for PyFlyt's mode-5 controller and applies the race rules.
    """

    def __init__(self, sim: SimConfig, gate_style: GateStyle, seed: int = 0):
        self.sim = sim
        self.gate_style = gate_style
        self.camera = Camera(sim.camera)
        self.control_steps_per_policy_step = sim.control_hz // sim.policy_hz
        with quiet_stdout():
            self.aviary = Aviary(
                start_pos=np.array([[0.0, 0.0, 1.0]]),
                start_orn=np.zeros((1, 3)),
                drone_type="quadx",
                drone_options=dict(control_hz=sim.control_hz),
                physics_hz=sim.physics_hz,
                np_random=np.random.default_rng(seed),
            )
        bind_pybullet_calls(self.aviary)
        self.track: Track | None = None
        self.gate_ids: list[int] = []
        self.total_gates = 0

    # ----------------------------------------------------------------- setup
    def _add_gate(self, centre: np.ndarray, yaw: float) -> int:
        style, client = self.gate_style, self.aviary
        half_outer = 0.5 * style.opening + style.bar
        offset = 0.5 * (style.opening + style.bar)
        bars = [  # (half extents, position) in the gate frame: x normal, y lateral, z up
            ([0.5 * style.bar, half_outer, 0.5 * style.bar], [0.0, 0.0, offset]),
            ([0.5 * style.bar, half_outer, 0.5 * style.bar], [0.0, 0.0, -offset]),
            ([0.5 * style.bar, 0.5 * style.bar, 0.5 * style.opening], [0.0, offset, 0.0]),
            ([0.5 * style.bar, 0.5 * style.bar, 0.5 * style.opening], [0.0, -offset, 0.0]),
        ]
        extents, positions = [b[0] for b in bars], [b[1] for b in bars]
        collision = client.createCollisionShapeArray(
            shapeTypes=[client.GEOM_BOX] * 4, halfExtents=extents, collisionFramePositions=positions
        )
        visual = client.createVisualShapeArray(
            shapeTypes=[client.GEOM_BOX] * 4,
            halfExtents=extents,
            visualFramePositions=positions,
            rgbaColors=[list(style.color)] * 4,
        )
        return client.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=centre.tolist(),
            baseOrientation=client.getQuaternionFromEuler([0.0, 0.0, yaw]),
        )

    def reset(self, track: Track, laps: int, seed: int) -> VehicleState:
        """Rebuild the world for `track`; `seed` drives the motor noise of this episode."""
        if laps < 1:
            raise ValueError(f"laps must be at least 1, got {laps}")
        self.track, self.total_gates = track, laps * len(track.gates)
        av = self.aviary
        av.np_random = np.random.default_rng(seed)
        av.start_pos = track.start_position[None, :].copy()
        av.start_orn = np.array([[0.0, 0.0, track.start_yaw]])
        with quiet_stdout():
            av.reset()
        drone = av.drones[0]
        for name, value in self.sim.controller.items():  # before set_mode builds the PIDs
            if getattr(drone, name).shape != value.shape:
                raise ValueError(
                    f"sim.controller: {name} takes {getattr(drone, name).shape[0]} values, "
                    f"got {value.tolist()}"
                )
            setattr(drone, name, value)
        av.set_mode(FLIGHT_MODE_BODY_VELOCITY)
        self.hide_vehicle()
        self.gate_ids = [self._add_gate(g.centre, g.yaw) for g in track.gates]
        av.register_all_new_bodies()
        heading = np.array([math.cos(track.start_yaw), math.sin(track.start_yaw), 0.0])
        av.resetBaseVelocity(drone.Id, (self.sim.start_speed * heading).tolist(), [0.0, 0.0, 0.0])
        drone.update_state()
        self.judge = GateJudge(track, self.gate_style.opening, self.sim.miss_radius)
        self.time = 0.0
        self.last_pass_time = 0.0
        return self.state()

    # ----------------------------------------------------------------- reading
    def state(self) -> VehicleState:
        s = self.aviary.state(0)
        rpy = s[1].copy()
        return VehicleState(
            position=s[3].copy(),
            rpy=rpy,
            velocity=rotation_matrix(*rpy) @ s[2],
            body_rates=s[0].copy(),
        )

    @property
    def gates_passed(self) -> int:
        return self.judge.passed

    def next_gate_pose(self, state: VehicleState | None = None) -> np.ndarray:
        state = state or self.state()
        gate = self.judge.next_gate
        return relative_gate_pose(state.position, state.rpy, gate.centre, gate.yaw)

    def render(self, state: VehicleState | None = None) -> np.ndarray:
        state = state or self.state()
        return self.camera.capture(self.aviary, state.position, state.rpy)

    def hide_vehicle(self) -> None:
        """Leave the drone's own mesh out of camera images (done by every reset).

        The camera is fixed ahead of the airframe, whose one visual mesh (no moving parts) is
        behind it in every attitude: no frame changes (tests/test_world.py draws it along an
        expert flight). TinyRenderer still transforms that mesh's triangles for every image,
        about 70% of a 64x64 render; a fully transparent shape is skipped (`make bench`:
        `render_hidden_vs_drawn_vehicle`).
        """
        self.set_vehicle_alpha(0.0)

    def set_vehicle_alpha(self, alpha: float) -> None:
        """The opacity of the drone's mesh: 0 hides it (every reset), 1 draws it."""
        drone_id = self.aviary.drones[0].Id
        for shape in self.aviary.getVisualShapeData(drone_id):
            link, colour = shape[1], shape[7]
            self.aviary.changeVisualShape(drone_id, link, rgbaColor=[*colour[:3], alpha])

    def park_vehicle(self) -> None:
        """Move the drone below the ground plane, out of every camera's view (perception data)."""
        drone = self.aviary.drones[0]
        self.aviary.resetBasePositionAndOrientation(drone.Id, [0.0, 0.0, -5.0], [0, 0, 0, 1])

    def render_from(self, position: np.ndarray, rpy: np.ndarray) -> np.ndarray:
        """Render from an arbitrary pose (perception data: no flight needed)."""
        return self.camera.capture(self.aviary, position, rpy)

    # ----------------------------------------------------------------- flying
    def step(self, command: np.ndarray) -> StepResult:
        if self.track is None:
            raise RuntimeError("RacingWorld.reset(track, ...) must be called before step()")
        sim, av = self.sim, self.aviary
        command = np.clip(np.asarray(command, dtype=np.float64), sim.command_low, sim.command_high)
        drone_id = av.drones[0].Id
        passed_before = self.judge.passed
        for _ in range(self.control_steps_per_policy_step):
            before = av.state(0)
            u, v, vz = heading_to_body(command[:3], before[1][0], before[1][1])
            av.set_setpoint(0, np.array([u, v, command[3], vz]))
            av.step()
            self.time += 1.0 / sim.control_hz
            position = av.state(0)[3]
            ending, outcome = self._judge(before[3], position, drone_id)
            if ending is not None:
                return StepResult(self.judge.passed - passed_before, ending, outcome)
        return StepResult(self.judge.passed - passed_before, None, None)

    def _judge(
        self, start: np.ndarray, end: np.ndarray, drone_id: int
    ) -> tuple[Ending | None, Outcome | None]:
        sim = self.sim
        outcome = self.judge.judge(start, end)
        if outcome is Outcome.PASSED:
            self.last_pass_time = self.time
            if self.judge.passed >= self.total_gates:
                return Ending.FINISHED, outcome
        elif outcome is not None:
            return Ending.MISSED, outcome
        if self.aviary.contact_array[drone_id].any():
            return Ending.CRASH, None
        if (
            abs(end[0]) > sim.arena_half_width
            or abs(end[1]) > sim.arena_half_width
            or not 0.0 < end[2] < sim.max_height
        ):
            return Ending.LEFT_ARENA, None
        if self.time - self.last_pass_time > sim.gate_timeout_s:
            return Ending.GATE_TIMEOUT, None
        if self.time >= sim.time_limit_s:
            return Ending.TIME_LIMIT, None
        return None, None

    def close(self) -> None:
        self.aviary.disconnect()
