"""Policy inputs (`policy.inputs`): feature layout and frames against independent references."""

import math

import numpy as np
import pytest
import torch

from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.inputs import (
    EXACT_LOGVAR,
    heading_velocity,
    input_size,
    policy_inputs,
    validate_inputs,
)
from pipeline.sim.geometry import world_to_heading


def test_heading_velocity_matches_the_geometry_module():
    rng = np.random.default_rng(0)
    states = rng.normal(size=(20, 12))
    states[:, 5] = rng.uniform(-math.pi, math.pi, 20)
    got = heading_velocity(torch.tensor(states)).numpy()
    expected = [world_to_heading(s[6:9], s[5]) for s in states]
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_features_are_concatenated_in_canonical_order_with_exact_variance():
    gate_norm = RangeNormaliser([0.1, -0.7, 0.9, -1.6], [20.0, 0.7, 2.2, 1.6])
    commands = RangeNormaliser([-1.0, -3.0, -3.0, -1.0], [7.0, 3.0, 3.0, 1.0])
    mu, logvar = torch.randn(5, 10), torch.randn(5, 10)
    pose = torch.tensor([[5.0, 0.1, 1.5, 0.2]]).repeat(5, 1)
    state = torch.zeros(5, 12)
    state[:, 6] = 3.0  # flying east at 3 m/s with yaw 0: vx = 3 in the heading frame
    means, logvars = policy_inputs(
        ["velocity", "latent", "gate_pose"], mu, logvar, pose, state, gate_norm, commands
    )
    assert means.shape == (5, input_size(["latent", "gate_pose", "velocity"], 10)) == (5, 17)
    torch.testing.assert_close(means[:, :10], mu)
    torch.testing.assert_close(logvars[:, :10], logvar)
    torch.testing.assert_close(means[:, 10:14], gate_norm.normalise(pose))
    assert means[0, 14].item() == pytest.approx(2 * (3.0 + 1.0) / 8.0 - 1.0)
    assert bool((logvars[:, 10:] == EXACT_LOGVAR).all())


@pytest.mark.parametrize("inputs", [[], ["latent", "latent"], ["pixels"]])
def test_bad_inputs_are_refused(inputs):
    with pytest.raises(ValueError, match="policy.inputs"):
        validate_inputs(inputs)


def test_attitude_is_roll_and_pitch_in_units_of_a_right_angle():
    gate_norm = RangeNormaliser([0.1, -0.7, 0.9, -1.6], [20.0, 0.7, 2.2, 1.6])
    commands = RangeNormaliser([-1.0, -3.0, -3.0, -1.0], [7.0, 3.0, 3.0, 1.0])
    state = torch.zeros(3, 12)
    state[:, 3:6] = torch.tensor([[0.1, -0.2, 3.0], [math.pi / 2, 0.0, -1.0], [0.0, 0.3, 0.0]])
    mu, logvar = torch.randn(3, 10), torch.randn(3, 10)
    means, logvars = policy_inputs(
        ["attitude", "latent"], mu, logvar, None, state, gate_norm, commands
    )
    assert means.shape == (3, input_size(["latent", "attitude"], 10)) == (3, 12)
    expected = torch.tensor([[0.1, -0.2], [math.pi / 2, 0.0], [0.0, 0.3]]) / (math.pi / 2)
    torch.testing.assert_close(means[:, 10:], expected)  # yaw is left out
    assert bool((logvars[:, 10:] == EXACT_LOGVAR).all())
