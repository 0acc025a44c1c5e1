import math

import numpy as np
import pytest

from pipeline.sim.track import make_track


def test_noise_free_track_is_a_circle_facing_along_it():
    track = make_track(8, 8.0, 2.0, 0.0, 0.0, seed=0)
    assert len(track.gates) == 8
    for k, gate in enumerate(track.gates):
        angle = 2 * math.pi * k / 8
        np.testing.assert_allclose(
            gate.centre, [8 * math.cos(angle), 8 * math.sin(angle), 2.0], atol=1e-12
        )
        # The normal is the counter-clockwise tangent: perpendicular to the radius.
        assert gate.normal @ gate.centre == pytest.approx(0.0, abs=1e-9)
        assert np.cross(gate.centre, gate.normal)[2] > 0


@pytest.mark.parametrize("rn,hn", [(1.0, 2.0), (1.5, 2.5)])
def test_noise_bounds(rn, hn):
    for seed in range(50):
        track = make_track(8, 8.0, 2.0, rn, hn, seed=seed)
        radii = np.array([np.hypot(*g.centre[:2]) for g in track.gates])
        heights = np.array([g.centre[2] for g in track.gates])
        assert np.all(np.abs(radii - 8.0) <= rn + 1e-9)
        assert np.all((heights >= 2.0) & (heights <= 2.0 + hn))


def test_same_seed_same_track_other_seed_other_track():
    a = make_track(8, 8.0, 2.0, 1.5, 2.5, seed=7)
    b = make_track(8, 8.0, 2.0, 1.5, 2.5, seed=7)
    c = make_track(8, 8.0, 2.0, 1.5, 2.5, seed=8)
    for ga, gb in zip(a.gates, b.gates):
        np.testing.assert_array_equal(ga.centre, gb.centre)
    assert any(not np.array_equal(ga.centre, gc.centre) for ga, gc in zip(a.gates, c.gates))


def test_start_lines_up_with_first_gate():
    track = make_track(8, 8.0, 2.0, 1.5, 2.5, seed=3)
    local = track.gates[0].local(track.start_position)
    assert local[0] < -1.0 and abs(local[1]) < 1e-9 and abs(local[2]) < 1e-9


def test_distance_to_every_plane_matches_each_gates_local_frame():
    track = make_track(8, 8.0, 2.0, 1.5, 2.5, seed=3)
    rng = np.random.default_rng(0)
    for point in rng.uniform(-12.0, 12.0, (20, 3)):
        expected = [gate.local(point)[0] for gate in track.gates]
        np.testing.assert_allclose(track.along(point), expected, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(radius_noise=-1.0), "non-negative"),
        (dict(height_noise=-0.1), "non-negative"),
        (dict(num_gates=0), "at least 2 gates"),
        (dict(radius=0.0), "positive"),
    ],
)
def test_invalid_tracks_are_refused(kwargs, match):
    args = dict(num_gates=8, radius=8.0, height=2.0, radius_noise=0.0, height_noise=0.0, seed=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        make_track(**args)
