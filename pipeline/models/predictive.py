"""Algorithm 1 as one batched call, usable directly as a TorchRL policy.

image -> q(z|x) -> N latent points -> all M members on all N*B latents in one call ->
mixture: mean, variance, and the variance split into aleatoric, epistemic and input-induced
parts. The BC baseline is the same pipe with one sample and a deterministic head.

Propagation of q(z|x) (`policy.propagation`): `mc`, the paper's N random samples; `unscented`,
the 2d+1 sigma points of the unscented transform (deterministic); `mean`, z = mu only.
Action rule (`policy.action`): `mean`, the mixture mean (the paper); `mode`, the densest mode
of the mixture per command component, so that a bimodal prediction does not average into a
command between two good ones. A cautious model (beyond the paper, `policy.caution`) then
slows its horizontal motion where the members disagree more than they do on the training
tracks, so that a climb the policy underestimates gets more time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from pipeline.choices import Action, Propagation, values
from pipeline.data.dataset import images_to_tensor
from pipeline.data.normalisation import RangeNormaliser
from pipeline.models.cmvae import CMVAE
from pipeline.models.inputs import policy_inputs, validate_inputs
from pipeline.models.mixture import (
    Predictive,
    component_weights,
    densest_mode,
    mixture_moments,
    sigma_points,
)
from pipeline.models.policies import PolicyEnsemble
from pipeline.sim.geometry import COMMAND_FIELDS

STD_KEYS = ("pred_std_total", "pred_std_aleatoric", "pred_std_epistemic", "pred_std_input")
PROPAGATIONS = values(Propagation)
ACTIONS = values(Action)
# What caution slows: the motion over the ground (forward, sideways and the turn rate together,
# so the path keeps its curvature); the climb rate stays as predicted.
SLOWED = tuple(COMMAND_FIELDS.index(f) for f in ("vx", "vy", "yaw_rate"))


LATENT = ("latent",)
ATTITUDE = ("latent", "attitude")  # the camera and the IMU's tilt


@dataclass(frozen=True)
class ModelSpec:
    """A named navigation model: which head on which inputs, how many samples and members."""

    name: str
    head: str  # "bc" or "ensemble"
    samples: int
    members: int
    inputs: tuple[str, ...] = LATENT  # policy.inputs of the trained head (pipeline.models.inputs)
    cautious: bool = False  # slows down where its members disagree (policy.caution)
    slow: bool = False  # slower everywhere by a constant (policy.caution.matched_speed)


def paper_models(members: int) -> dict[str, ModelSpec]:
    return {
        "BC": ModelSpec("BC", "bc", 1, 1),
        "BCE-UI1": ModelSpec("BCE-UI1", "ensemble", 1, members),
        "BCE-UI3": ModelSpec("BCE-UI3", "ensemble", 3, members),
        "BCE-UI5": ModelSpec("BCE-UI5", "ensemble", 5, members),
    }


def ladder_models(members: int) -> dict[str, ModelSpec]:
    """Where gates are lost: the same heads on privileged or extra inputs (beyond the paper)."""
    return {
        "BC-pose": ModelSpec("BC-pose", "bc", 1, 1, ("gate_pose",)),
        "BC-pose-vel": ModelSpec("BC-pose-vel", "bc", 1, 1, ("gate_pose", "velocity")),
        "BC-vel": ModelSpec("BC-vel", "bc", 1, 1, ("latent", "velocity")),
        "BCE-UI5-vel": ModelSpec("BCE-UI5-vel", "ensemble", 5, members, ("latent", "velocity")),
        "BC-pose-att": ModelSpec("BC-pose-att", "bc", 1, 1, ("gate_pose", "attitude")),
    }


def attitude_models(members: int) -> dict[str, ModelSpec]:
    """The paper's models with the drone's roll and pitch (its IMU) beside z (beyond the paper)."""
    return {
        f"{spec.name}-att": replace(spec, name=f"{spec.name}-att", inputs=ATTITUDE)
        for spec in paper_models(members).values()
    }


def caution_models(members: int) -> dict[str, ModelSpec]:
    """Algorithm 1 that uses its uncertainty: BCE-UI5 slowed where its members disagree (beyond
    the paper, which flies the mixture mean whatever the spread), and its control, BCE-UI5
    slowed by a constant to the same mean speed: what the uncertainty adds to flying slower."""
    return {
        "BCE-UI5-cautious": ModelSpec("BCE-UI5-cautious", "ensemble", 5, members, cautious=True),
        # its control: as slow on average, but everywhere alike
        "BCE-UI5-slow": ModelSpec("BCE-UI5-slow", "ensemble", 5, members, slow=True),
    }


STUDY_KINDS = ("ranking", "attitude", "ladder", "caution")


def study_kinds(models: set[str]) -> set[str]:
    """The kinds of a study that flew `models` (`make study`; `make attitude`; `make ladder`;
    `make cautious`): one study can be several. A Table 1 (ranking, attitude) compares its
    ensembles with its BC, so a study is one only if it flew that BC and at least one of those
    ensembles: BCE-UI5 flown alone (the variance-fit studies of docs/studies.md) is no Table 1.
    A study that flew any ladder (cautious) model is a ladder (cautious) study, and a study of
    the cautious model is of that kind alone: it flies BC and BCE-UI5 as its references."""
    if models & set(caution_models(1)):
        return {"caution"}
    tables = {"ranking": paper_models(1), "attitude": attitude_models(1)}
    kinds = {
        kind
        for kind, specs in tables.items()
        if {"bc", "ensemble"} <= {spec.head for spec in specs.values() if spec.name in models}
    }
    return (kinds | {"ladder"}) if models & set(ladder_models(1)) else kinds


def named_models(members: int) -> dict[str, ModelSpec]:
    """Every learned model eval.models may name, except the generic BCE."""
    return {
        **paper_models(members),
        **ladder_models(members),
        **attitude_models(members),
        **caution_models(members),
    }


def disagreement(epistemic: torch.Tensor) -> torch.Tensor:
    """(..., K) epistemic variance in normalised units -> the frame's disagreement score: the
    members' std averaged over command components (`uncertainty_score` of the epistemic std,
    from the variance in normalised units)."""
    return epistemic.clamp_min(0).sqrt().mean(dim=-1)


class PredictivePolicy(nn.Module):
    """pixels (B, 3, H, W) uint8 -> command (B, 4) in physical units, and predictive stds.

    `caution` (quantile, floor) with `calibration`, the (mu, logvar) of the ensemble's
    validation frames: the horizontal command is scaled by min(1, max(floor, q / e)), e the
    frame's disagreement, q its quantile over those frames under this model's own N and M.
    `ground_speed` scales the same components by a constant (the cautious model's control).
    """

    def __init__(
        self,
        encoder: CMVAE,
        head: nn.Module,
        samples: int,
        members: int,
        commands: RangeNormaliser,
        seed: int = 0,
        propagation: str = "mc",
        action: str = "mean",
        unscented: tuple[float, float, float] = (1.0, 2.0, 0.0),
        inputs: tuple[str, ...] = LATENT,
        gate_ranges: RangeNormaliser | None = None,
        caution: tuple[float, float] | None = None,
        calibration: tuple[torch.Tensor, torch.Tensor] | None = None,
        ground_speed: float = 1.0,
    ):
        super().__init__()
        if samples < 1:
            raise ValueError(f"samples must be at least 1, got {samples}")
        if isinstance(head, PolicyEnsemble) and not 1 <= members <= head.members:
            raise ValueError(f"members must be in 1..{head.members}, got {members}")
        if propagation not in PROPAGATIONS:
            raise ValueError(
                f"unknown policy.propagation {propagation!r}; accepted: {PROPAGATIONS}"
            )
        if action not in ACTIONS:
            raise ValueError(f"unknown policy.action {action!r}; accepted: {ACTIONS}")
        self.encoder, self.head = encoder.eval(), head.eval()
        self.samples, self.members = samples, members
        self.propagation, self.action, self.unscented = propagation, action, tuple(unscented)
        self.commands = commands
        self.inputs, self.gate_ranges = validate_inputs(inputs), gate_ranges
        if self.inputs != LATENT and gate_ranges is None:
            raise ValueError("policies on more than the latent need the gate_pose ranges")
        self.caution_reference: float | None = None
        self.caution_floor, self.ground_speed = 1.0, ground_speed
        if caution is not None:
            if not isinstance(head, PolicyEnsemble) or calibration is None:
                raise ValueError("caution needs an ensemble and its validation frames")
            quantile, self.caution_floor = caution
            self.reseed(seed)
            self.caution_reference = self.disagreement_quantile(*calibration, quantile)
        self.reseed(seed)

    @torch.no_grad()
    def disagreement_quantile(self, mu: torch.Tensor, logvar: torch.Tensor, q: float) -> float:
        """The q-quantile of the disagreement over frames given as q(z|x), propagated as in
        flight (the same N points, the same M members)."""
        mean, var, wm, wc = self.components_at(mu, logvar)
        return float(torch.quantile(disagreement(mixture_moments(mean, var, wm, wc).epistemic), q))

    @property
    def slows(self) -> bool:
        """Whether the command is scaled at all (a cautious model or its control): the paper's
        models never multiply, so their flights stay those of the runs before caution existed."""
        return self.caution_reference is not None or self.ground_speed != 1.0

    def caution_scale(self, epistemic: torch.Tensor) -> torch.Tensor:
        """(B, K) factors on the physical command: min(1, max(floor, q / e)) times the constant
        ground_speed on SLOWED, 1 on the climb rate."""
        scale = torch.ones_like(epistemic)
        slow = torch.full_like(epistemic[..., :1], self.ground_speed)
        if self.caution_reference is not None:
            ratio = self.caution_reference / disagreement(epistemic).clamp_min(1e-12)
            slow = slow * ratio.clamp(self.caution_floor, 1.0).unsqueeze(-1)
        scale[..., list(SLOWED)] = slow
        return scale

    def reseed(self, seed: int | Sequence[int]) -> None:
        """One seed: one stream for every batch. Several: one stream per batch row (the
        flights of a fleet), so that a flight draws the same samples whichever rows fly
        beside it."""
        seeds = list(seed) if isinstance(seed, Sequence) else [seed]
        self.generators = [torch.Generator().manual_seed(s) for s in seeds]

    def latent_samples(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """(N, B, d) draws from q(z|x)."""
        if len(self.generators) == 1:
            noise = torch.randn((self.samples, *mu.shape), generator=self.generators[0])
        elif len(self.generators) == mu.shape[0]:
            rows = [
                torch.randn((self.samples, *mu.shape[1:]), generator=g) for g in self.generators
            ]
            noise = torch.stack(rows, dim=1)
        else:
            raise ValueError(
                f"{len(self.generators)} sample streams for a batch of {mu.shape[0]}: reseed "
                "with one seed, or one per row"
            )
        return mu + noise * (0.5 * logvar).exp()

    def latent_points(self, mu: torch.Tensor, logvar: torch.Tensor):
        """(points (N, B, d), mean weights, covariance weights) of the propagation method."""
        if self.propagation == "mean":
            return mu.unsqueeze(0), None, None
        if self.propagation == "unscented":
            return sigma_points(mu, logvar, *self.unscented)
        return self.latent_samples(mu, logvar), None, None

    def components(self, pixels: torch.Tensor, gate_pose=None, state=None):
        """Component means and variances (N, M, B, K), normalised units, and point weights."""
        return self.components_at(*self.posterior(pixels, gate_pose, state))

    def posterior(self, pixels: torch.Tensor, gate_pose=None, state=None):
        """(mu, logvar) of the head's input: q(z|x), beside the exact extra inputs if any."""
        mu = logvar = None
        if "latent" in self.inputs:
            x = images_to_tensor(pixels.movedim(-3, -1) if pixels.dtype == torch.uint8 else pixels)
            mu, logvar = self.encoder.encode(x)
        if self.inputs != LATENT:
            assert self.gate_ranges is not None, "policy inputs beyond the latent need gate_ranges"
            mu, logvar = policy_inputs(
                self.inputs, mu, logvar, gate_pose, state, self.gate_ranges, self.commands
            )
        assert mu is not None and logvar is not None
        return mu, logvar

    def components_at(self, mu: torch.Tensor, logvar: torch.Tensor):
        """`components` from the head's input distribution (B, d)."""
        z, wm, wc = self.latent_points(mu, logvar)
        n, b, d = z.shape
        if isinstance(self.head, PolicyEnsemble):
            mean, var = self.head(z.reshape(n * b, d), self.members)  # (M, N*B, K)
            mean = mean.reshape(self.members, n, b, -1).transpose(0, 1)
            var = var.reshape(self.members, n, b, -1).transpose(0, 1)
        else:
            mean = self.head(z.reshape(n * b, d)).reshape(n, 1, b, -1)
            var = torch.zeros_like(mean)
        return mean, var, wm, wc

    def choose(
        self, pixels: torch.Tensor, gate_pose=None, state=None
    ) -> tuple[torch.Tensor, Predictive]:
        """(normalised command under the action rule, mixture) for a batch or one image."""
        single = pixels.dim() == 3
        if single:
            pixels = pixels.unsqueeze(0)
            gate_pose = None if gate_pose is None else gate_pose.unsqueeze(0)
            state = None if state is None else state.unsqueeze(0)
        mean, var, wm, wc = self.components(pixels, gate_pose, state)
        out = mixture_moments(mean, var, wm, wc)
        command = out.mean
        if self.action == "mode" and bool((var > 0).all()):
            command = densest_mode(mean, var, component_weights(wm, mean.shape[1]))
        if single:
            command = command.squeeze(0)
            out = Predictive(*(t.squeeze(0) for t in vars(out).values()))
        return command, out

    def predict(self, pixels: torch.Tensor) -> Predictive:
        """The mixture in normalised command units."""
        return self.choose(pixels)[1]

    @torch.no_grad()
    def forward(self, pixels: torch.Tensor, gate_pose=None, vehicle_state=None):
        command, out = self.choose(pixels, gate_pose, vehicle_state)
        action = self.commands.denormalise(command)
        if self.slows:
            action = action * self.caution_scale(out.epistemic)
        scale = self.commands.scale()
        parts = (out.variance, out.aleatoric, out.epistemic, out.input)
        return (action, *(v.clamp_min(0).sqrt() * scale for v in parts))


def uncertainty_score(std: torch.Tensor, commands: RangeNormaliser) -> torch.Tensor:
    """One number per frame from a (..., K) std in physical units: the mean over command
    components in normalised units, so that m/s and rad/s weigh alike (OoD and failure score).
    """
    return (std / commands.scale().to(std)).mean(dim=-1)


def policy_for(
    encoder: CMVAE,
    head: nn.Module,
    spec: ModelSpec,
    commands: RangeNormaliser,
    test_time: Mapping[str, Any],
    propagation: str | None = None,
    gate_ranges: RangeNormaliser | None = None,
    validation: Mapping[str, torch.Tensor] | None = None,
) -> PredictivePolicy:
    """The policy of a named model under the test-time settings (`policy` in conf/).

    `propagation` overrides policy.propagation; the BC baseline takes z from one sample, or
    z = mu with `policy.bc_latent=mean` (as it trained), and acts on its output. A cautious
    model needs `validation`, its ensemble payload's validation inputs (train-ensemble).
    """
    ensemble = spec.head == "ensemble"
    # Registered policies logged before policy.bc_latent existed fly their BC on one sample.
    bc_propagation = "mean" if test_time.get("bc_latent", "sample") == "mean" else "mc"
    return PredictivePolicy(
        encoder,
        head,
        spec.samples,
        spec.members,
        commands,
        propagation=(propagation or test_time["propagation"]) if ensemble else bc_propagation,
        action=test_time["action"] if ensemble else "mean",
        unscented=tuple(test_time["unscented"][k] for k in ("alpha", "beta", "kappa")),
        inputs=spec.inputs,
        gate_ranges=gate_ranges,
        caution=(
            (test_time["caution"]["quantile"], test_time["caution"]["floor"])
            if spec.cautious
            else None
        ),
        calibration=None if validation is None else (validation["mu"], validation["logvar"]),
        ground_speed=test_time["caution"]["matched_speed"] if spec.slow else 1.0,
    )


def as_tensordict_policy(policy: PredictivePolicy) -> TensorDictModule:
    in_keys = ["pixels"] if policy.inputs == LATENT else ["pixels", "gate_pose", "vehicle_state"]
    return TensorDictModule(policy, in_keys=in_keys, out_keys=["action", *STD_KEYS])
