"""Real pybullet + PyFlyt flights (no mocks)."""

import dataclasses

import numpy as np
import pytest

from pipeline.sim.factory import build_expert, build_track, build_world
from pipeline.sim.world import Ending


@pytest.fixture(scope="module")
def world():
    from pipeline.config import as_dict, load_config

    plain = as_dict(load_config(["scale=smoke"]))
    w = build_world(plain)
    yield w, plain
    w.close()


def fly_constant(world, command, steps):
    result = None
    for _ in range(steps):
        result = world.step(np.asarray(command, dtype=float))
        if result.ending is not None:
            break
    return result


def test_straight_through_the_centre_passes(world):
    w, plain = world
    track = build_track(plain, 0.0, 0.0, seed=0)
    w.reset(track, laps=1, seed=0)
    result = fly_constant(w, [3.0, 0.0, 0.0, 0.0], 45)  # 1.5 s: the first gate is 3 m ahead
    assert w.gates_passed == 1
    assert result.ending is None


def test_flying_into_the_frame_is_a_crash(world):
    w, plain = world
    track = build_track(plain, 0.0, 0.0, seed=0)
    gate = track.gates[0]
    bar_offset = 0.5 * (plain["track"]["gate"]["opening"] + plain["track"]["gate"]["bar"])
    track = dataclasses.replace(
        track, start_position=track.start_position + bar_offset * gate.lateral
    )
    w.reset(track, laps=1, seed=0)
    result = fly_constant(w, [3.0, 0.0, 0.0, 0.0], 60)
    assert result.ending is Ending.CRASH
    assert w.gates_passed == 0


def test_diving_into_the_ground_is_a_crash(world):
    w, plain = world
    w.reset(build_track(plain, 0.0, 0.0, seed=0), laps=1, seed=0)
    result = fly_constant(w, [0.0, 0.0, -3.0, 0.0], 150)
    assert result.ending in (Ending.CRASH, Ending.LEFT_ARENA)


def test_expert_flies_a_hard_noisy_track(world):
    w, plain = world
    expert = build_expert(plain)
    track = build_track(plain, 1.5, 2.5, seed=11)
    state = w.reset(track, laps=1, seed=11)
    expert.reset(track, state.position)
    result = None
    for _ in range(30 * 40):
        result = w.step(expert.command(w.state()))
        if result.ending is not None:
            break
    assert result.ending is Ending.FINISHED
    assert w.gates_passed == len(track.gates)


EXPERT_FLIGHT = """
import sys
import numpy as np
{before}
from pipeline.config import as_dict, load_config
from pipeline.sim.factory import build_expert, build_track, build_world
import PyFlyt.core.abstractions.pid as pid

plain = as_dict(load_config(["scale=smoke"]))
world, expert = build_world(plain), build_expert(plain)
track = build_track(plain, 1.5, 2.5, seed=11)
state = world.reset(track, laps=1, seed=11)
expert.reset(track, state.position)
states = []
for _ in range(30 * 40):
    result = world.step(expert.command(world.state()))
    states.append(world.state().as_vector())
    if result.ending is not None:
        break
np.save(sys.argv[1], np.array(states))
print("jitclass" if hasattr(pid.PID, "class_type") else "plain")
"""


@pytest.mark.slow
def test_pyflyt_without_numba_flies_the_compiled_trajectory_bit_for_bit(tmp_path):
    """pipeline.sim imports PyFlyt with numba's JIT off; a process that imported PyFlyt first
    gets its compiled controllers. Both fly the same expert flight to the last bit (every
    state of every control step), and each really ran the variant it claims."""
    import subprocess
    import sys

    kinds = {}
    for name, before in (("compiled", "import PyFlyt.core"), ("plain", "")):
        script = EXPERT_FLIGHT.format(before=before)
        out = subprocess.run(
            [sys.executable, "-c", script, str(tmp_path / f"{name}.npy")],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        kinds[name] = out[-1]
    assert kinds == {"compiled": "jitclass", "plain": "plain"}
    compiled, plain = np.load(tmp_path / "compiled.npy"), np.load(tmp_path / "plain.npy")
    assert len(compiled) > 100 and np.array_equal(compiled, plain)


def test_camera_sees_the_gate_colour(world):
    w, plain = world
    w.reset(build_track(plain, 0.0, 0.0, seed=0), laps=1, seed=0)
    image = w.render()
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    r, g, b = (image[..., k].astype(int) for k in range(3))
    gate_pixels = (r > 150) & (g < 120) & (b < 60)  # orange frame
    assert gate_pixels.sum() > 20


def test_tuned_velocity_loop_follows_a_step_faster_than_pyflyt_stock():
    """The world's controller gains (sim.controller) against PyFlyt's own cf2x gains."""
    from pipeline.config import as_dict, load_config
    from pipeline.sim.response import STEPS, step_response

    _, before, after = STEPS[1]  # lateral 0 -> 2 m/s
    rise = {}
    for name, overrides in (("tuned", []), ("stock", ["sim.controller=null"])):
        w = build_world(as_dict(load_config(["scale=smoke", *overrides])))
        rise[name] = step_response(w, before, after)
        w.close()
    assert rise["tuned"][0] < 0.45 < 0.6 < rise["stock"][0]
    assert rise["tuned"][2] < rise["stock"][2]  # less overshoot too


def test_unknown_controller_loop_is_an_error():
    from pipeline.config import as_dict, load_config
    from pipeline.sim.world import SimConfig

    sim = as_dict(load_config(["scale=smoke"]))["sim"]
    sim["controller"] = {"lin_pos": {"kp": [1.0, 1.0]}}
    with pytest.raises(ValueError, match="unknown sim.controller loop"):
        SimConfig.from_cfg(sim)


def test_pybullet_calls_are_bound_to_each_worlds_own_client(world):
    """bind_pybullet_calls: the same pybullet functions, each world's client id, found in the
    instance (no per-call lookup); two worlds in one process keep their own scenes."""
    import pybullet

    world, cfg = world
    other = build_world(cfg)  # a second client, no track yet
    try:
        for w in (world, other):
            bound = vars(w.aviary)["getNumBodies"]
            assert bound.func is pybullet.getNumBodies
            assert bound.keywords == {"physicsClientId": w.aviary._client}
        assert "disconnect" not in vars(world.aviary)  # BulletClient marks itself closed there
        world.reset(build_track(cfg, 0.0, 0.0, seed=0), laps=1, seed=0)
        counts = [w.aviary.getNumBodies() for w in (world, other)]
        assert counts[0] > counts[1]  # the gates are in the first world only
        clients = [w.aviary._client for w in (world, other)]
        assert counts == [pybullet.getNumBodies(physicsClientId=c) for c in clients]
    finally:
        other.close()


def test_the_hidden_vehicle_was_never_in_view(world):
    """RacingWorld.hide_vehicle: after a reset the drone's mesh is transparent, and drawing it
    (read back as opaque) changes no frame of an expert flight on the hardest level."""
    world, cfg = world
    expert = build_expert(cfg)
    track = build_track(cfg, 1.5, 2.5, seed=4)
    state = world.reset(track, laps=1, seed=4)
    expert.reset(track, state.position)

    def alphas() -> list[float]:
        return [shape[7][3] for shape in world.aviary.getVisualShapeData(world.aviary.drones[0].Id)]

    assert alphas() and set(alphas()) == {0.0}
    world.set_vehicle_alpha(1.0)
    assert set(alphas()) == {1.0}
    world.set_vehicle_alpha(0.0)
    frames = 0
    for _ in range(600):
        hidden = world.render(state)
        world.set_vehicle_alpha(1.0)
        drawn = world.render(state)
        world.set_vehicle_alpha(0.0)
        assert np.array_equal(hidden, drawn)
        frames += 1
        result = world.step(expert.command(state))
        state = world.state()
        if result.ending is not None:
            break
    assert result.ending is Ending.FINISHED and frames > 300


def test_gate_frame_in_picture_agrees_with_the_rendered_segmentation(world):
    """`gate_frame_in_picture`, computed from the labels alone, against the pixels pybullet's
    segmentation mask gives the next gate, on random poses from 0.1 to 2 m before it: none of
    the frame in the picture means no pixel of it, a partly drawn frame reaches the border, and
    a wholly drawn one (nearly always) does not."""
    import math

    import pybullet as p

    from pipeline.sim.geometry import gate_frame_in_picture, relative_gate_pose

    w, plain = world
    w.reset(build_track(plain, 0.0, 0.0, seed=0), laps=1, seed=0)
    gate, camera = w.judge.next_gate, w.camera.cfg
    gate_id = w.gate_ids[next(i for i, g in enumerate(w.track.gates) if g is gate)]
    normal = np.array([math.cos(gate.yaw), math.sin(gate.yaw), 0.0])
    lateral = np.array([-normal[1], normal[0], 0.0])
    rng = np.random.default_rng(0)
    fractions, pixels, at_border = [], [], []
    for i in range(120):
        ahead = rng.uniform(0.1, 0.7) if i % 2 else rng.uniform(0.7, 3.0)  # half of them close
        position = (
            gate.centre
            - ahead * normal
            + min(ahead, 1.0) * rng.uniform(-0.9, 0.9) * lateral
            + [0.0, 0.0, min(ahead, 1.0) * rng.uniform(-0.7, 0.7)]
        )
        rpy = np.array([*rng.uniform(-0.3, 0.3, 2), gate.yaw + rng.uniform(-0.7, 0.7)])
        pose = relative_gate_pose(position, rpy, gate.centre, gate.yaw)
        fractions.append(
            gate_frame_in_picture(
                pose,
                rpy[:2],
                plain["track"]["gate"]["opening"],
                plain["track"]["gate"]["bar"],
                math.radians(camera.fov_deg),
                camera.width / camera.height,
                camera.forward_offset,
            )[0]
        )
        *_, segmentation = w.aviary.getCameraImage(
            width=camera.width,
            height=camera.height,
            viewMatrix=w.camera.view_matrix(position, rpy),
            projectionMatrix=w.camera.projection,
            renderer=p.ER_TINY_RENDERER,
        )
        mine = np.asarray(segmentation).reshape(camera.height, camera.width) == gate_id
        pixels.append(mine.sum())
        at_border.append(mine[[0, -1]].any() or mine[:, [0, -1]].any())
    f, n, border = np.array(fractions), np.array(pixels), np.array(at_border)
    none, part, whole = f == 0, (f > 0) & (f < 1), f == 1
    assert none.sum() >= 5 and part.sum() >= 20 and whole.sum() >= 20
    assert (n[none] == 0).mean() >= 0.9
    assert (n[f >= 0.05] > 0).all()
    assert border[part & (n > 0)].all()
    assert (~border[whole]).mean() >= 0.9
