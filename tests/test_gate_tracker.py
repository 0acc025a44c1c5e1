"""The gate held across frames (`pipeline.models.gate_tracker`) against flights whose true
next-gate poses are known from the geometry alone."""

import numpy as np
import pytest

from pipeline.config import load_config, to_python
from pipeline.models.gate_tracker import GateTracker
from pipeline.sim.geometry import gate_from_relative_pose, relative_gate_pose

GATES_X = (5.0, 11.0, 17.0)  # three gates facing +x, 1 m apart in y and z from the line flown
RATE_HZ, SPEED = 30.0, 4.0


def straight_flight(yaw_wobble: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states, next-gate labels, the pose of the gate after it) along x at 4 m/s, 30 Hz, with
    a small roll, pitch and yaw so that the frames are not trivially aligned."""
    x = np.arange(0.5, GATES_X[-1] - 0.05, SPEED / RATE_HZ)
    t = np.arange(len(x))
    position = np.stack([x, 0.2 * np.sin(0.05 * t), 1.0 + 0.1 * np.cos(0.07 * t)], axis=1)
    rpy = np.stack(
        [0.05 * np.sin(0.1 * t), -0.1 + 0.02 * t / len(t), yaw_wobble * np.sin(0.03 * t)], 1
    )
    states = np.concatenate([position, rpy, np.zeros((len(x), 6))], axis=1)
    centres = [np.array([g, 0.3 * k - 0.3, 1.0 + 0.2 * k]) for k, g in enumerate(GATES_X)]
    nxt = np.searchsorted(np.array(GATES_X), x, side="right")  # the first gate ahead
    labels = np.array(
        [relative_gate_pose(p, a, centres[n], 0.0) for p, a, n in zip(position, rpy, nxt)]
    )
    after = np.array(
        [
            relative_gate_pose(p, a, centres[min(n + 1, 2)], 0.0)
            for p, a, n in zip(position, rpy, nxt)
        ]
    )
    return states, labels, after


def tracker() -> GateTracker:
    return GateTracker(**to_python(load_config(["scale=smoke"]).vae.tracker))


def test_exact_estimates_come_back_unchanged():
    states, labels, _ = straight_flight()
    np.testing.assert_allclose(tracker().track(labels, states), labels, atol=1e-9)


def test_the_gate_after_it_read_in_the_last_metre_is_replaced_by_the_held_gate():
    """Within 0.6 m of a gate the picture shows the gate after it (docs/studies.md): the
    tracker reports the gate it held until `release_m` before the plane."""
    states, labels, after = straight_flight()
    gate_tracker = tracker()
    to_plane = np.array([min(g - x for g in GATES_X if g > x) for x in states[:, 0]])
    misread = (to_plane < 0.6) & (states[:, 0] < GATES_X[1])  # the last gate has none after it
    estimates = np.where(misread[:, None], after, labels)
    out = gate_tracker.track(estimates, states)
    held = misread & (to_plane > gate_tracker.release_m + 0.02)
    assert held.sum() >= 4  # two frames before each of the first two gates at least
    assert np.abs(estimates[held, 0] - labels[held, 0]).min() > 5.0  # the misread is large
    np.testing.assert_allclose(out[held], labels[held], atol=1e-9)
    np.testing.assert_allclose(out[~misread], labels[~misread], atol=1e-9)


def test_noisy_estimates_are_averaged_where_the_tracker_takes_over():
    """With noise on every frame, the frames within `take_over_m` of a gate get the mean of the
    gate's earlier estimates: nearer the truth than the frames' own."""
    states, labels, _ = straight_flight()
    rng = np.random.default_rng(0)
    noisy = labels + rng.normal(0.0, [0.15, 0.03, 0.03, 0.05], labels.shape)
    out = tracker().track(noisy, states)
    near = (labels[:, 0] < 1.0) & (labels[:, 0] > 0.3)
    assert (
        np.abs(out[near, 0] - labels[near, 0]).mean()
        < 0.5 * np.abs(noisy[near, 0] - labels[near, 0]).mean()
    )


def test_flights_are_tracked_apart_in_any_row_order():
    states, labels, after = straight_flight()
    estimates = np.where((labels[:, 0] < 0.7)[:, None], after, labels)
    gate_tracker = tracker()
    one = gate_tracker.track(estimates, states)
    rows = np.random.default_rng(1).permutation(2 * len(states))
    both = (np.concatenate([estimates, estimates]), np.concatenate([states, states]))
    episodes = np.repeat([7, 3], len(states))
    steps = np.tile(np.arange(len(states)), 2)
    out = gate_tracker.track_flights(both[0][rows], both[1][rows], episodes[rows], steps[rows])
    np.testing.assert_allclose(out, np.concatenate([one, one])[rows], atol=1e-12)


@pytest.mark.parametrize("distance", [0.0, -0.5])
def test_an_estimate_at_or_behind_the_camera_places_no_gate(distance):
    states, labels, _ = straight_flight()
    estimates = labels.copy()
    frame = int(np.flatnonzero(labels[:, 0] < 0.9)[0])  # inside take_over_m of the first gate
    estimates[frame, 0] = distance
    out = tracker().track(estimates, states)
    np.testing.assert_allclose(out, labels, atol=1e-9)


def test_the_held_gate_is_the_mean_of_its_earlier_estimates():
    """Where the tracker first takes over, it reports the gate at the mean of the earlier
    estimates' world positions and headings (numpy's mean as the reference)."""
    states, labels, _ = straight_flight()
    rng = np.random.default_rng(2)
    noisy = labels + labels[:, :1] * rng.normal(0.0, [0.02, 0.004, 0.004, 0.004], labels.shape)
    gate_tracker = tracker()
    first = int(np.flatnonzero(labels[:, 0] < gate_tracker.take_over_m)[0])
    seen = [gate_from_relative_pose(s[:3], s[3:6], e) for s, e in zip(states[:first], noisy)]
    centre = np.mean([position for position, _ in seen], axis=0)
    heading = np.mean([[np.cos(yaw), np.sin(yaw)] for _, yaw in seen], axis=0)
    expected = relative_gate_pose(
        states[first, :3], states[first, 3:6], centre, np.arctan2(heading[1], heading[0])
    )
    np.testing.assert_allclose(gate_tracker.track(noisy, states)[first], expected, atol=1e-9)
